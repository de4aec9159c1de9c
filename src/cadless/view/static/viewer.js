// The 3D view shared by the pick page and the live view: three.js (vendored), z up, base
// frame in millimetres. Layers are named; each set* call replaces its layer.
import * as THREE from './three.bundle.js';

export function decode(a) {
  // A typed array from the server ({dtype, shape, b64}; see cadless/view/payload.py).
  const bin = atob(a.b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const T = {f4: Float32Array, u1: Uint8Array, u4: Uint32Array, i1: Int8Array}[a.dtype];
  return new T(bytes.buffer);
}

// A perceptual ramp (viridis, 6 stops) for speed and force.
const RAMP = [[68, 1, 84], [65, 68, 135], [42, 120, 142], [34, 168, 132], [122, 209, 81], [253, 231, 37]];
export function ramp(t) {
  t = Math.min(1, Math.max(0, isFinite(t) ? t : 0)) * (RAMP.length - 1);
  const i = Math.min(RAMP.length - 2, Math.floor(t)), f = t - i, a = RAMP[i], b = RAMP[i + 1];
  return [0, 1, 2].map((k) => (a[k] + f * (b[k] - a[k])) / 255);
}
export function rampCss(n = 12) {
  const stops = [];
  for (let i = 0; i <= n; i++) {
    const c = ramp(i / n).map((v) => Math.round(v * 255));
    stops.push(`rgb(${c[0]},${c[1]},${c[2]}) ${(100 * i) / n}%`);
  }
  return `linear-gradient(to right, ${stops.join(', ')})`;
}

export const TRAVEL_COLOUR = 0x9a9a9a;
const CONTACT = 0;

export class Viewer {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(0xf4f5f7);
    container.appendChild(this.renderer.domElement);
    this.canvas = this.renderer.domElement;
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(35, 1, 1, 20000);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(0, 600, 600);
    this.controls = new THREE.OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener('change', () => this.render());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8a8a, 1.6));
    this.light = new THREE.DirectionalLight(0xffffff, 1.4);
    this.scene.add(this.light);
    this.layers = {};
    this.labels = [];
    this.overlay = document.createElement('div');
    this.overlay.className = 'labels';
    container.appendChild(this.overlay);
    this.axes();
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
  }

  resize() {
    const w = this.container.clientWidth || 800, h = this.container.clientHeight || 600;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => {
      this._pending = false;
      this.light.position.copy(this.camera.position);
      this.renderer.render(this.scene, this.camera);
      this.placeLabels();
      if (this.onRender) this.onRender();
    });
  }

  set(name, object) {
    if (this.layers[name]) {
      this.scene.remove(this.layers[name]);
      this.layers[name].traverse((o) => { if (o.geometry) o.geometry.dispose(); });
    }
    if (object) { this.scene.add(object); this.layers[name] = object; } else delete this.layers[name];
    this.render();
  }

  show(name, visible) {
    if (this.layers[name]) { this.layers[name].visible = visible; this.render(); }
  }

  axes() {
    // Base frame axes at the robot base (x red, y green, z blue), 100 mm long, labelled.
    const g = new THREE.Group();
    g.add(new THREE.AxesHelper(100));
    this.set('axes', g);
    this.label('axes', [105, 0, 0], 'x', 'axis');
    this.label('axes', [0, 105, 0], 'y', 'axis');
    this.label('axes', [0, 0, 105], 'z', 'axis');
    this.label('axes', [0, 0, -12], 'base', 'axis');
  }

  setModel(m, opacity = 1) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(decode(m.vertices_mm), 3));
    g.setAttribute('color', new THREE.BufferAttribute(decode(m.rgb), 3, true));
    g.setAttribute('normal', new THREE.BufferAttribute(decode(m.normals), 3, true));
    g.setIndex(new THREE.BufferAttribute(decode(m.triangles), 1));
    // Pushed back in depth a little so the tool path drawn on the surface stays visible.
    const mat = new THREE.MeshLambertMaterial({vertexColors: true, side: THREE.DoubleSide,
      transparent: opacity < 1, opacity, polygonOffset: true, polygonOffsetFactor: 2, polygonOffsetUnits: 2});
    this.set('model', new THREE.Mesh(g, mat));
    g.computeBoundingBox();
    return g.boundingBox;
  }

  setPoints(name, p, {size = 2, colour = null} = {}) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(decode(p.points_mm), 3));
    const opts = {size, sizeAttenuation: false};
    if (colour === null && p.rgb) {
      g.setAttribute('color', new THREE.BufferAttribute(decode(p.rgb), 3, true));
      opts.vertexColors = true;
    } else opts.color = colour === null ? 0x3b7dd8 : colour;
    this.set(name, new THREE.Points(g, new THREE.PointsMaterial(opts)));
  }

  setBox(name, box, colour = 0x2a9d4b) {
    const lo = box.min_mm, hi = box.max_mm, v = [];
    const c = [[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
      [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]];
    const e = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];
    e.forEach(([a, b]) => v.push(...c[a], ...c[b]));
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(v, 3));
    this.set(name, new THREE.LineSegments(g, new THREE.LineBasicMaterial({color: colour})));
  }

  setLines(name, lines, colour) {
    // Polylines (arrays of mm xyz) as one LineSegments layer.
    const v = [];
    lines.forEach((p) => { for (let i = 3; i < p.length; i += 3) v.push(p[i - 3], p[i - 2], p[i - 1], p[i], p[i + 1], p[i + 2]); });
    if (!v.length) return this.set(name, null);
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(v, 3));
    this.set(name, new THREE.LineSegments(g, new THREE.LineBasicMaterial({color: colour})));
  }

  setMarkers(name, points, colour, radius = 1.6) {
    const g = new THREE.Group();
    const geo = new THREE.SphereGeometry(radius, 12, 8), mat = new THREE.MeshBasicMaterial({color: colour});
    points.forEach((p) => { const m = new THREE.Mesh(geo, mat); m.position.set(p[0], p[1], p[2]); g.add(m); });
    this.set(name, g);
  }

  setPath(t, colourBy, range) {
    // Contact moves coloured by speed or force (the ramp over `range`), travel grey.
    this.clearLabels('path');
    if (!t) { this.set('contact', null); this.set('travel', null); return; }
    const p = decode(t.positions_mm), kind = decode(t.kind), seg = decode(t.segment);
    const val = decode(colourBy === 'force' ? t.force_n : t.speed_mm_s);
    const cv = [], cc = [], tv = [];
    for (let i = 1; i < kind.length; i++) {
      const a = [p[3 * i - 3], p[3 * i - 2], p[3 * i - 1]], b = [p[3 * i], p[3 * i + 1], p[3 * i + 2]];
      if (kind[i] === CONTACT && kind[i - 1] === CONTACT && seg[i] === seg[i - 1]) {
        cv.push(...a, ...b);
        const col = colourBy === 'segment' ? segmentColour(seg[i])
          : ramp((val[i] - range[0]) / Math.max(1e-9, range[1] - range[0]));
        cc.push(...col, ...col);
      } else tv.push(...a, ...b);
    }
    // WebGL draws lines 1 px wide: the waypoints are drawn as dots too, so the path reads on any surface.
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(cv, 3));
    g.setAttribute('color', new THREE.Float32BufferAttribute(cc, 3));
    const path = new THREE.Group();
    path.add(new THREE.LineSegments(g, new THREE.LineBasicMaterial({vertexColors: true})));
    path.add(new THREE.Points(g, new THREE.PointsMaterial({vertexColors: true, size: 3, sizeAttenuation: false})));
    this.set('contact', path);
    const h = new THREE.BufferGeometry();
    h.setAttribute('position', new THREE.Float32BufferAttribute(tv, 3));
    const travel = new THREE.LineSegments(h, new THREE.LineDashedMaterial({color: TRAVEL_COLOUR, dashSize: 4, gapSize: 3}));
    travel.computeLineDistances();
    this.set('travel', travel);
    const first = {};
    for (let i = 0; i < kind.length; i++) if (kind[i] === CONTACT && !(seg[i] in first)) first[seg[i]] = i;
    Object.keys(first).forEach((s) => {
      const i = first[s];
      this.label('path', [p[3 * i], p[3 * i + 1], p[3 * i + 2]], `${s}: ${t.labels[s] || ''}`, 'segment');
    });
  }

  label(group, p, text, cls) {
    const el = document.createElement('div');
    el.className = `label ${cls || ''}`;
    el.textContent = text;
    this.overlay.appendChild(el);
    this.labels.push({group, p: new THREE.Vector3(p[0], p[1], p[2]), el});
    this.render();
  }

  clearLabels(group) {
    this.labels = this.labels.filter((l) => { if (l.group !== group) return true; l.el.remove(); return false; });
  }

  placeLabels() {
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    this.labels.forEach((l) => {
      const v = l.p.clone().project(this.camera);
      const hidden = v.z > 1 || (this.layers[l.group === 'path' ? 'contact' : l.group] || {}).visible === false;
      l.el.style.display = hidden ? 'none' : '';
      l.el.style.transform = `translate(${((v.x + 1) / 2) * w}px, ${((1 - v.y) / 2) * h}px)`;
    });
  }

  fit(box, from = [0, 1, 0.9]) {
    // Look at a box (mm) from a direction (default: from the robot base side, above).
    const lo = new THREE.Vector3(...box.min_mm), hi = new THREE.Vector3(...box.max_mm);
    const c = lo.clone().add(hi).multiplyScalar(0.5), r = Math.max(20, hi.clone().sub(lo).length() / 2);
    const d = new THREE.Vector3(...from).normalize();
    const dist = (r / Math.sin((this.camera.fov * Math.PI) / 360)) * 1.15;
    this.camera.position.copy(c.clone().add(d.multiplyScalar(dist)));
    this.camera.near = Math.max(1, dist / 100);
    this.camera.far = dist * 100;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(c);
    this.controls.update();
    this.render();
  }

  ray(clientX, clientY) {
    // The view ray under a screen point: origin (mm) and unit direction, base frame.
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
    const rc = new THREE.Raycaster();
    rc.setFromCamera(ndc, this.camera);
    return {origin: rc.ray.origin.toArray(), direction: rc.ray.direction.toArray()};
  }

  screenOf(p) {
    // Client (page) coordinates of a base-frame point in mm.
    const r = this.canvas.getBoundingClientRect();
    const v = new THREE.Vector3(p[0], p[1], p[2]).project(this.camera);
    return {x: r.left + ((v.x + 1) / 2) * r.width, y: r.top + ((1 - v.y) / 2) * r.height, depth: v.z};
  }

  viewDirection() {
    const d = new THREE.Vector3();
    this.camera.getWorldDirection(d);
    return d.toArray();
  }

  mmPerPixel() {
    // Size of a pixel at the orbit target's distance, mm (for the scale bar).
    const dist = this.camera.position.distanceTo(this.controls.target);
    return (2 * dist * Math.tan((this.camera.fov * Math.PI) / 360)) / this.canvas.clientHeight;
  }
}

const SEGMENT_COLOURS = [[0.85, 0.37, 0.01], [0.46, 0.44, 0.7], [0.91, 0.16, 0.54], [0.4, 0.65, 0.12],
  [0.9, 0.67, 0.01], [0.65, 0.46, 0.11], [0.12, 0.47, 0.71]];
export function segmentColour(s) { return SEGMENT_COLOURS[s % SEGMENT_COLOURS.length]; }
