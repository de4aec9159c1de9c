// The pick page: tools that turn clicks and strokes into job areas, the list of areas with
// their path and process settings, re-planning on every change, and Save.
// Areas are job-file mappings (docs/jobs.md): what this page holds is what Save writes.
import {decode} from './viewer.js';
import {api, colourBar, colourRange, layerToggle} from './main.js';

const LINE_MODES = ['edges', 'polyline'];
const HINTS = {
  orbit: 'Drag to rotate, wheel to zoom, right-drag to pan. Pick a tool to add an area.',
  face: 'Click a face of the part: top, front, back, left or right (as seen from the robot base).',
  planar: 'Click the part: the flat region around the click (normals within 15°, 2 mm of its plane).',
  smooth: 'Click the part: the smooth region around the click, up to its sharp edges (curved faces).',
  lasso: 'Drag a loop around the area (the surface facing you inside it). Orbit to rotate.',
  paint: 'Drag over the part to paint the area with the brush. Orbit to rotate.',
  color: 'Click a colour spot: every spot of that colour (CIELAB ΔE ≤ 20).',
  edge: 'Click on or near an edge (orange): the tool follows that edge.',
  polyline: 'Click points on the surface; double-click or Enter to finish, Escape to cancel.',
};
const DRAG_TOOLS = ['lasso', 'paint'];

export async function startPick(viewer, info, status) {
  const S = {areas: info.areas.map(withDefaults(info.areas[0])), tool: 'orbit', seq: 0, plan: null,
    polyline: [], planCount: 0, saved: null, busy: false};
  window.cadlessPick = {state: S, screenOf: (p) => viewer.screenOf(p), viewer};
  for (const id of ['pick-tools', 'pick-areas', 'pick-save']) document.getElementById(id).hidden = false;
  document.getElementById('save-note').textContent = `writes ${info.job_path} and re-plans ${info.run} ` +
    '(trajectory.json, program.script, config.yaml, metrics.json, report.html)';

  const scene = await api('/api/scene');
  viewer.setModel(scene.model);
  viewer.setPoints('workpiece', scene.workpiece, {size: 2, colour: 0x3b7dd8});
  viewer.fit(scene.workpiece_box);
  layerToggle(viewer, 'model', 'model (fused mesh)');
  layerToggle(viewer, 'workpiece', 'workpiece points', false);
  layerToggle(viewer, 'contact', 'tool path in contact');
  layerToggle(viewer, 'travel', 'free travel, approach, retract');
  api('/api/edges').then((e) => {
    viewer.setLines('edges', e.edges_mm.map(decode), 0xff8c00);
    layerToggle(viewer, 'edges', 'detected edges', false);
  });

  const plan = async () => {
    const seq = ++S.seq;
    if (!S.areas.length) {
      S.plan = null; S.pending = false; viewer.setPath(null); showResult(null); return;
    }
    setStatus('planning…');
    const res = await api('/api/plan', {areas: S.areas});
    if (seq !== S.seq) return;  // a newer change is on its way
    S.plan = res; S.planCount += 1; S.pending = false;
    showResult(res);
  };
  let timer = null;
  // S.pending: a change whose plan has not come back yet (the test waits on it).
  const schedule = () => { S.pending = true; clearTimeout(timer); timer = setTimeout(() => plan().catch(fail), 120); };
  const fail = (e) => { S.pending = false; setStatus(`error: ${e.message || e}`, true); status.errors.push(String(e)); };

  const colourBy = document.getElementById('colour-by');
  colourBy.addEventListener('change', () => showResult(S.plan));

  function showResult(res) {
    const warn = document.getElementById('warnings');
    warn.innerHTML = '';
    document.getElementById('save').disabled = !(res && res.ok);
    const table = document.getElementById('summary');
    table.innerHTML = '';
    if (!res) { setStatus('no area: pick a tool and click the part'); viewer.setPath(null); return; }
    if (!res.ok) {
      viewer.setPath(null);
      const li = document.createElement('li');
      li.className = 'error'; li.textContent = res.error; warn.appendChild(li);
      setStatus('not planned: fix the area or its settings', true);
      return;
    }
    (res.warnings || []).forEach((w) => { const li = document.createElement('li'); li.textContent = w; warn.appendChild(li); });
    const s = res.summary, kind = colourBy.value;
    const range = kind === 'force' ? s.force_n : s.speed_mm_s;
    const [lo, hi] = colourRange(range);
    viewer.setPath(res.trajectory, kind, [lo, hi]);
    colourBar(kind, [lo, hi]);
    const rows = [['segments', s.segments], ['waypoints (in contact)', `${s.waypoints} (${s.contact_waypoints})`],
      ['length in contact', `${s.contact_length_mm.toFixed(0)} mm`],
      ['contact force', `${s.force_n[0]}–${s.force_n[1]} N`], ['contact speed', `${s.speed_mm_s[0]}–${s.speed_mm_s[1]} mm/s`],
      ['estimated program time', `${s.estimated_time_s} s`], ['planning time', `${res.time_s.toFixed(2)} s`]];
    s.per_segment.forEach((g) => rows.push([`segment ${g.segment}: ${g.label}`,
      `${g.contact_waypoints} wp, ${g.length_mm.toFixed(0)} mm, ${g.force_n} N, ${g.speed_mm_s} mm/s`]));
    rows.forEach(([k, v]) => { const tr = table.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v; });
    setStatus(`planned ${s.segments} segment(s) in ${res.time_s.toFixed(2)} s`);
  }

  // ------------------------------------------------------------------ the list of areas
  const list = document.getElementById('areas');
  function renderAreas() {
    list.innerHTML = '';
    S.areas.forEach((a, i) => list.appendChild(areaCard(a, i)));
    drawOverlays();
  }

  function areaCard(a, i) {
    const li = document.createElement('li');
    li.dataset.testid = `area-${i}`;
    const line = LINE_MODES.includes(a.mode);
    li.innerHTML = `<div class="head"><span class="name"></span>
      <button data-act="up" title="earlier">↑</button><button data-act="down" title="later">↓</button>
      <button data-act="del" title="remove">✕</button></div><div class="what"></div>
      <div class="fields">
        <label>pattern ${line ? '<span class="note">follows the line</span>'
          : '<select data-k="path.pattern"><option>zigzag</option><option>spot</option></select>'}</label>
        ${line ? '<span></span>' : '<label>stepover <input type="number" step="0.5" min="0.5" data-k="path.stepover_mm"> mm</label>'}
        <label>spacing <input type="number" step="0.5" min="0.2" data-k="path.point_spacing_mm"> mm</label>
        <label>speed <input type="number" step="1" min="1" max="${info.limits.max_speed_mm_s}" data-k="process.speed_mm_s"> mm/s</label>
        <label>force <input type="number" step="0.5" min="0.5" max="${info.limits.max_force_n}" data-k="process.force_n"> N</label>
      </div>`;
    li.querySelector('.name').textContent = `${a.label || a.mode}`;
    li.querySelector('.what').textContent = describe(a);
    li.querySelectorAll('[data-k]').forEach((el) => {
      const [sec, key] = el.dataset.k.split('.');
      el.value = a[sec][key] ?? '';
      el.addEventListener('change', () => {
        const v = el.tagName === 'SELECT' ? el.value : parseFloat(el.value);
        if (el.tagName !== 'SELECT' && !isFinite(v)) return;
        a[sec] = {...a[sec], [key]: v};
        schedule();
      });
    });
    li.querySelector('[data-act=up]').addEventListener('click', () => move(i, -1));
    li.querySelector('[data-act=down]').addEventListener('click', () => move(i, 1));
    li.querySelector('[data-act=del]').addEventListener('click', () => { S.areas.splice(i, 1); renderAreas(); schedule(); });
    return li;
  }

  function move(i, d) {
    const j = i + d;
    if (j < 0 || j >= S.areas.length) return;
    [S.areas[i], S.areas[j]] = [S.areas[j], S.areas[i]];
    renderAreas(); schedule();
  }

  function addArea(a) {
    S.areas.push(withDefaults(S.areas[S.areas.length - 1] || info.areas[0])(a));
    renderAreas(); schedule();
  }

  function drawOverlays() {
    const marks = [], lines = [];
    S.areas.forEach((a) => {
      if (a.seed_mm) marks.push(a.seed_mm);
      if (a.near_mm) marks.push(a.near_mm);
      if (a.paint_mm) marks.push(...a.paint_mm);
      if (a.points_mm) lines.push((a.mode === 'polygon' ? [...a.points_mm, a.points_mm[0]] : a.points_mm).flat());
    });
    marks.push(...S.polyline);
    if (S.polyline.length > 1) lines.push(S.polyline.flat());
    viewer.setMarkers('marks', marks, 0xd62728);
    viewer.setLines('drawn', lines, 0xd62728);
  }

  // ----------------------------------------------------------------------------- tools
  const tools = document.querySelectorAll('[data-tool]');
  function setTool(t) {
    S.tool = t;
    tools.forEach((b) => b.classList.toggle('active', b.dataset.tool === t));
    document.getElementById('hint').textContent = HINTS[t];
    viewer.controls.enabled = !DRAG_TOOLS.includes(t);
    viewer.show('edges', t === 'edge' || (document.querySelector('input[data-layer=edges]') || {}).checked);
    document.getElementById('tool-options').hidden = t !== 'paint';
    if (t !== 'polyline') { S.polyline = []; drawOverlays(); }
  }
  tools.forEach((b) => b.addEventListener('click', () => setTool(b.dataset.tool)));
  setTool('orbit');

  async function hitsOf(screenPoints) {
    const rays = screenPoints.map(([x, y]) => { const r = viewer.ray(x, y); return [...r.origin, ...r.direction]; });
    return (await api('/api/pick', {rays})).hits;
  }

  async function onClick(x, y) {
    if (['orbit', ...DRAG_TOOLS].includes(S.tool)) return;
    const [hit] = await hitsOf([[x, y]]);
    if (!hit || !hit.on_workpiece) { setStatus('that is not on the workpiece: click the part', true); return; }
    const p = hit.point_mm;
    if (S.tool === 'face') addArea({mode: 'face', face: hit.face, label: 'face'});
    else if (S.tool === 'planar' || S.tool === 'smooth') {
      addArea({mode: 'region', seed_mm: p, grow: S.tool, label: `${S.tool === 'planar' ? 'flat' : 'smooth'} region`});
    } else if (S.tool === 'color') addArea({mode: 'color', rgb: hit.rgb, tolerance: 20, label: `colour ${hit.rgb.join(',')}`});
    else if (S.tool === 'edge') addArea({mode: 'edges', near_mm: p, label: 'edge'});
    else if (S.tool === 'polyline') { S.polyline.push(p); drawOverlays(); }
  }

  function finishPolyline() {
    if (S.polyline.length >= 2) addArea({mode: 'polyline', points_mm: S.polyline, label: 'polyline'});
    S.polyline = []; drawOverlays();
  }

  // Strokes (lasso, paint) on a 2-D overlay canvas; clicks otherwise.
  const draw = document.getElementById('draw'), ctx = draw.getContext('2d');
  let stroke = null, down = null;
  const canvas = viewer.canvas;
  canvas.addEventListener('pointerdown', (e) => {
    if (e.button !== 0) return;
    down = [e.clientX, e.clientY];
    if (DRAG_TOOLS.includes(S.tool)) {
      const r = canvas.getBoundingClientRect();
      draw.width = r.width; draw.height = r.height;
      stroke = [[e.clientX, e.clientY]];
      canvas.setPointerCapture(e.pointerId);
    }
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!stroke) return;
    stroke.push([e.clientX, e.clientY]);
    const r = canvas.getBoundingClientRect();
    ctx.clearRect(0, 0, draw.width, draw.height);
    ctx.strokeStyle = '#d62728'; ctx.lineWidth = S.tool === 'paint' ? 2 * brushPixels() : 2;
    ctx.lineCap = ctx.lineJoin = 'round'; ctx.globalAlpha = S.tool === 'paint' ? 0.35 : 1;
    ctx.beginPath();
    stroke.forEach(([x, y], i) => (i ? ctx.lineTo(x - r.left, y - r.top) : ctx.moveTo(x - r.left, y - r.top)));
    ctx.stroke();
  });
  canvas.addEventListener('pointerup', (e) => {
    if (e.button !== 0) return;
    const moved = down ? Math.hypot(e.clientX - down[0], e.clientY - down[1]) : 99;
    if (stroke) {
      const s = stroke; stroke = null;
      ctx.clearRect(0, 0, draw.width, draw.height);
      (S.tool === 'lasso' ? finishLasso(s) : finishPaint(s)).catch(fail);
    } else if (moved < 5) onClick(e.clientX, e.clientY).catch(fail);
    down = null;
  });
  canvas.addEventListener('dblclick', () => { if (S.tool === 'polyline') finishPolyline(); });
  window.addEventListener('keydown', (e) => {
    if (S.tool !== 'polyline') return;
    if (e.key === 'Enter') finishPolyline();
    if (e.key === 'Escape') { S.polyline = []; drawOverlays(); }
  });

  const brushMm = () => Math.max(1, parseFloat(document.getElementById('brush').value) || 5);
  const brushPixels = () => brushMm() / viewer.mmPerPixel();

  async function finishLasso(s) {
    const n = Math.min(64, s.length), pts = [];
    for (let i = 0; i < n; i++) pts.push(s[Math.floor((i * s.length) / n)]);
    if (pts.length < 3) return;
    const hits = await hitsOf(pts), on = hits.filter((h) => h);
    if (on.length < 1) { setStatus('draw the loop over the part', true); return; }
    const view = viewer.viewDirection();
    const c = [0, 1, 2].map((k) => on.reduce((acc, h) => acc + h.point_mm[k], 0) / on.length);
    const outline = pts.map((p, i) => {
      if (hits[i]) return hits[i].point_mm;
      const r = viewer.ray(p[0], p[1]);  // a miss: the plane through the hits, facing the view
      const t = [0, 1, 2].reduce((acc, k) => acc + (c[k] - r.origin[k]) * view[k], 0) /
        [0, 1, 2].reduce((acc, k) => acc + r.direction[k] * view[k], 0);
      return r.origin.map((o, k) => round2(o + t * r.direction[k]));
    });
    addArea({mode: 'polygon', points_mm: outline, normal: view.map((v) => round4(-v)), label: 'lasso'});
  }

  async function finishPaint(s) {
    const step = Math.max(2, 0.5 * brushPixels()), pts = [s[0]];
    s.forEach((p) => { const q = pts[pts.length - 1]; if (Math.hypot(p[0] - q[0], p[1] - q[1]) >= step) pts.push(p); });
    const hits = (await hitsOf(pts.slice(0, 2000))).filter((h) => h && h.on_workpiece);
    if (!hits.length) { setStatus('paint over the part', true); return; }
    addArea({mode: 'region', paint_mm: hits.map((h) => h.point_mm), radius_mm: brushMm(), label: 'painted'});
  }

  document.getElementById('save').addEventListener('click', async () => {
    const btn = document.getElementById('save');
    btn.disabled = true;
    try {
      const res = await api('/api/save', {areas: S.areas});
      S.saved = res;
      setStatus(`saved ${res.job_path}; re-planned ${info.run} (${res.info.segments} segment(s))`);
    } catch (e) { fail(e); } finally { btn.disabled = false; }
  });

  function setStatus(text, bad = false) {
    const el = document.getElementById('status');
    el.textContent = text; el.style.color = bad ? '#c00' : '';
  }

  renderAreas();
  await plan();
  status.ready = true;
  document.body.dataset.ready = '1';
}

function withDefaults(template) {
  const path = {...((template && template.path) || {pattern: 'zigzag', stepover_mm: 5, point_spacing_mm: 2})};
  const process = {...((template && template.process) || {speed_mm_s: 20, force_n: 10})};
  return (a) => ({...a, path: {...path, ...(a.path || {})}, process: {...process, ...(a.process || {})}});
}

function describe(a) {
  const mm = (p) => `[${p.map((v) => v.toFixed(1)).join(', ')}] mm`;
  switch (a.mode) {
    case 'face': return `face ${a.face}`;
    case 'center': return `centre of the top face, ${(a.size_mm || [60, 40]).join(' × ')} mm`;
    case 'edges': return a.near_mm ? `the edge near ${mm(a.near_mm)}` : 'every edge';
    case 'color': return `colour rgb(${(a.rgb || []).join(', ')}), ΔE ≤ ${a.tolerance ?? 20}`;
    case 'box': return `box ${mm(a.min_mm)} – ${mm(a.max_mm)}`;
    case 'polygon': return `outline of ${a.points_mm.length} points`;
    case 'polyline': return `polyline of ${a.points_mm.length} points`;
    case 'region': return a.seed_mm ? `${a.grow} region from ${mm(a.seed_mm)}`
      : `painted, ${a.paint_mm.length} brush spots of ${a.radius_mm} mm`;
    default: return a.mode;
  }
}

const round2 = (v) => Math.round(v * 100) / 100;
const round4 = (v) => Math.round(v * 10000) / 10000;
