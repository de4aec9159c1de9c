// Entry of the viewer page: asks the server which session it serves (pick a finished run,
// or the live view of a running one) and starts it. window.cadlessView records readiness
// and script errors for the browser test.
import {Viewer, rampCss} from './viewer.js';

const status = {ready: false, errors: [], mode: null};
window.cadlessView = status;
window.addEventListener('error', (e) => status.errors.push(String(e.message)));
window.addEventListener('unhandledrejection', (e) => status.errors.push(String(e.reason)));

export async function api(path, body) {
  const opts = body === undefined ? {} : {method: 'POST', headers: {'Content-Type': 'application/json'},
    body: JSON.stringify(body)};
  const r = await fetch(path, opts);
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || `${path}: HTTP ${r.status}`);
  return data;
}

export function layerToggle(viewer, name, text, checked = true) {
  const box = document.getElementById('layers');
  if (box.querySelector(`input[data-layer="${name}"]`)) return;
  const l = document.createElement('label');
  l.innerHTML = `<input type="checkbox" data-layer="${name}" ${checked ? 'checked' : ''}> ${text}`;
  l.querySelector('input').addEventListener('change', (e) => viewer.show(name, e.target.checked));
  box.appendChild(l);
  viewer.show(name, checked);
}

export function colourRange(range) {
  // One value (every move at the job's speed or force): put it low on the ramp, a dark colour
  // that reads on the grey part and the wooden table.
  return range[0] === range[1] ? [range[0] - 1, range[0] + 4] : range;
}

export function colourBar(kind, range) {
  const bar = document.querySelector('#colour-bar .bar');
  const unit = {speed: 'mm/s', force: 'N', segment: ''}[kind];
  bar.style.background = kind === 'segment' ? 'repeating-linear-gradient(to right, #d95f02 0 14%, #7570b3 14% 28%, #e7298a 28% 42%, #66a61e 42% 56%)' : rampCss();
  document.getElementById('cb-lo').textContent = kind === 'segment' ? 'segment 0' : `${(+range[0]).toFixed(1)}`;
  document.getElementById('cb-hi').textContent = kind === 'segment' ? '…' : `${(+range[1]).toFixed(1)}`;
  document.getElementById('cb-unit').textContent = kind === 'segment' ? 'per segment' : `contact ${kind} (${unit})`;
}

function scaleBar(viewer) {
  // A bar of a round length (1-2-5 steps) about 100 px long at the orbit target's depth.
  const mm = viewer.mmPerPixel() * 100, p = Math.pow(10, Math.floor(Math.log10(mm)));
  const len = [1, 2, 5, 10].map((k) => k * p).filter((v) => v <= mm).pop() || p;
  const el = document.getElementById('scale');
  el.querySelector('.bar').style.width = `${len / viewer.mmPerPixel()}px`;
  el.querySelector('span').textContent = `${len >= 1 ? len.toFixed(0) : len} mm`;
}

async function start() {
  const viewer = new Viewer(document.getElementById('view'));
  viewer.onRender = () => scaleBar(viewer);
  status.viewer = viewer;
  const info = await api('/api/info');
  status.mode = info.mode;
  document.getElementById('run').textContent = info.run || '';
  if (info.mode === 'pick') {
    const {startPick} = await import('./pick.js');
    await startPick(viewer, info, status);
  } else {
    const {startLive} = await import('./live.js');
    await startLive(viewer, info, status);
  }
}

start().catch((e) => {
  status.errors.push(String(e));
  document.getElementById('status').textContent = `error: ${e.message || e}`;
});
