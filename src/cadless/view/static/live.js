// The live view of a running `cadless run --view`: polls /api/live for the pipeline's events
// and draws the frames' back-projected depth (the scan as it grows), the camera frustums, the
// working volume, then the fused model, the workpiece and the planned path.
import {api, colourBar, colourRange, layerToggle} from './main.js';

export async function startLive(viewer, info, status) {
  document.getElementById('mode-title').textContent = 'live';
  document.getElementById('live-box').hidden = false;
  document.getElementById('run').textContent = `${info.scan} → ${info.run}`;
  const stage = document.getElementById('live-stage'), img = document.getElementById('live-image');
  const L = {frames: 0, fused: 0, seq: 0, scanPoints: [], frustums: [], volume: null, moved: false, finished: null};
  window.cadlessLive = L;
  viewer.controls.addEventListener('start', () => { L.moved = true; });  // the user's view is kept
  const fitAll = () => {
    // While frames come in: the working volume and every camera so far.
    if (L.moved || !L.volume) return;
    const lo = [...L.volume.min_mm], hi = [...L.volume.max_mm];
    L.frustums.forEach((f) => { for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], f[k]); hi[k] = Math.max(hi[k], f[k]); } });
    viewer.fit({min_mm: lo, max_mm: hi});
  };
  const handlers = {
    scan: (e) => { L.frames = e.frames; stage.textContent = `scan: ${e.frames} frames; computing camera poses…`; },
    volume: (e) => {
      viewer.setBox('volume', e.box);
      layerToggle(viewer, 'volume', `working volume (${e.source})`);
      L.volume = e.box; fitAll();
    },
    frame: (e) => {
      L.fused = e.index + 1;
      stage.textContent = `fusing frame ${L.fused} of ${L.frames}`;
      viewer.setPoints(`scan${e.index}`, e.points, {size: 2});
      L.scanPoints.push(`scan${e.index}`);
      const f = e.frustum_mm, c = f[0];
      L.frustums.push([...c, ...f[1], ...c, ...f[2], ...c, ...f[3], ...c, ...f[4], ...f[1], ...f[2], ...f[3], ...f[4], ...f[1]]);
      viewer.setLines('cameras', L.frustums.map((fl) => fl), 0x1f5eea);
      layerToggle(viewer, 'cameras', 'camera poses');
      fitAll();
      if (e.image) { img.src = e.image; img.style.display = 'block'; }
    },
    model: (e) => {
      viewer.setModel(e.model);
      L.scanPoints.forEach((n) => viewer.show(n, false));
      layerToggle(viewer, 'model', 'model (fused mesh)');
      if (!L.moved && L.volume) viewer.fit(L.volume);
      stage.textContent = 'fused; extracting the workpiece…';
    },
    workpiece: (e) => {
      viewer.setPoints('workpiece', e.workpiece, {size: 2, colour: 0x3b7dd8});
      layerToggle(viewer, 'workpiece', 'workpiece points', false);
      stage.textContent = 'workpiece extracted; planning…';
    },
    trajectory: (e) => {
      if (!e.trajectory) { stage.textContent = 'planning failed (see the terminal)'; return; }
      L.path = e;
      drawPath();
      layerToggle(viewer, 'contact', 'tool path in contact');
      layerToggle(viewer, 'travel', 'free travel, approach, retract');
    },
    finished: (e) => {
      L.finished = e;
      stage.textContent = e.error ? `failed: ${e.error}` : `run written: ${e.out}`;
      document.getElementById('status').textContent = e.error ? '' : `open it with: cadless pick ${e.out}`;
    },
  };
  const colourBy = document.getElementById('colour-by');
  function drawPath() {
    if (!L.path) return;
    const kind = colourBy.value, s = L.path.summary;
    const range = colourRange(kind === 'force' ? s.force_n : s.speed_mm_s);
    viewer.setPath(L.path.trajectory, kind, range);
    colourBar(kind, range);
  }
  colourBy.addEventListener('change', drawPath);
  status.ready = true;
  document.body.dataset.ready = '1';
  for (;;) {
    const res = await api(`/api/live?since=${L.seq}`);
    res.events.forEach((e) => { (handlers[e.type] || (() => {}))(e); });
    L.seq = res.next;
    if (res.done && !res.events.length) break;
    if (!res.events.length) await new Promise((r) => setTimeout(r, 250));
  }
}
