"""The report's interactive 3D view: a small canvas-2D point/line renderer, inlined.

No WebGL (headless and remote browsers often lack it) and no external library: points are
projected orthographically, depth-sorted and drawn as small squares; drag rotates, the
wheel zooms, checkboxes toggle layers. Layer kinds: ``points``, ``line`` (a polyline),
``segments`` (separate pairs of points, optionally dashed: free travel) and ``labels``
(text at points: segment names). Every view draws base-frame axes at the corner of its
data with their length in millimetres, and a scale bar (exact: the projection is
orthographic). ``window.cadlessReport`` records whether every view drew and any script
error, for the browser test.
"""

VIEWER_JS = r"""
(function () {
  'use strict';
  var status = {drawn: 0, errors: []};
  window.cadlessReport = status;
  window.addEventListener('error', function (e) { status.errors.push(String(e.message)); mark(); });
  function mark() {
    document.body.setAttribute('data-views-drawn', String(status.drawn));
    document.body.setAttribute('data-errors', String(status.errors.length));
  }
  function View(canvas, data) {
    this.c = canvas; this.ctx = canvas.getContext('2d'); this.layers = data.layers;
    this.yaw = -0.6; this.pitch = 0.9; this.zoom = 1.0;
    var lo = [1e9, 1e9, 1e9], hi = [-1e9, -1e9, -1e9];
    this.layers.forEach(function (l) {
      for (var i = 0; i < l.p.length; i += 3) for (var k = 0; k < 3; k++) {
        lo[k] = Math.min(lo[k], l.p[i + k]); hi[k] = Math.max(hi[k], l.p[i + k]);
      }
      l.visible = l.visible !== false;
    });
    this.centre = [0, 1, 2].map(function (k) { return (lo[k] + hi[k]) / 2; });
    this.lo = lo;
    this.radius = Math.max(1e-6, Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
    var self = this, drag = null;
    canvas.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY]; });
    window.addEventListener('mouseup', function () { drag = null; });
    window.addEventListener('mousemove', function (e) {
      if (!drag) return;
      self.yaw += (e.clientX - drag[0]) * 0.01; self.pitch += (e.clientY - drag[1]) * 0.01;
      self.pitch = Math.max(-1.55, Math.min(1.55, self.pitch)); drag = [e.clientX, e.clientY]; self.draw();
    });
    canvas.addEventListener('wheel', function (e) {
      e.preventDefault(); self.zoom *= e.deltaY < 0 ? 1.1 : 1 / 1.1; self.draw();
    }, {passive: false});
  }
  function nice(v) {  // the largest 1-2-5 step not above v
    var p = Math.pow(10, Math.floor(Math.log(v) / Math.LN10)), best = p;
    [1, 2, 5, 10].forEach(function (k) { if (k * p <= v) best = k * p; });
    return best;
  }
  View.prototype.axes = function (ctx, proj, s) {
    // Base-frame axes from the data's lower corner, a round length in mm, and a scale bar.
    var L = nice(this.radius * 0.6), o = this.lo, w = this.c.width, h = this.c.height;
    var axes = [['x', '#d62728', [L, 0, 0]], ['y', '#2ca02c', [0, L, 0]], ['z', '#1f5eea', [0, 0, L]]];
    var q0 = proj([o[0], o[1], o[2]], 0);
    ctx.font = '12px sans-serif'; ctx.lineWidth = 2;
    axes.forEach(function (a) {
      var q = proj([o[0] + a[2][0], o[1] + a[2][1], o[2] + a[2][2]], 0);
      ctx.strokeStyle = a[1]; ctx.beginPath(); ctx.moveTo(q0[0], q0[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
      ctx.fillStyle = a[1]; ctx.fillText(a[0], q[0] + 3, q[1] - 3);
    });
    ctx.fillStyle = '#333';
    ctx.fillText('axes ' + L + ' mm (base frame)', q0[0] + 4, q0[1] + 14);
    var bar = nice(120 / s), px = bar * s;
    ctx.strokeStyle = '#333'; ctx.lineWidth = 1; ctx.beginPath();
    ctx.moveTo(w - 16 - px, h - 22); ctx.lineTo(w - 16 - px, h - 16); ctx.lineTo(w - 16, h - 16); ctx.lineTo(w - 16, h - 22);
    ctx.stroke();
    ctx.textAlign = 'center'; ctx.fillText(bar + ' mm', w - 16 - px / 2, h - 26); ctx.textAlign = 'left';
  };
  View.prototype.draw = function () {
    var ctx = this.ctx, w = this.c.width, h = this.c.height;
    ctx.fillStyle = '#fbfbfb'; ctx.fillRect(0, 0, w, h);
    var cy = Math.cos(this.yaw), sy = Math.sin(this.yaw), cp = Math.cos(this.pitch), sp = Math.sin(this.pitch);
    var s = this.zoom * 0.45 * Math.min(w, h) / this.radius, c = this.centre;
    var items = [];
    function proj(p, i) {
      var x = p[i] - c[0], y = p[i + 1] - c[1], z = p[i + 2] - c[2];
      var xr = cy * x - sy * y, yr = sy * x + cy * y;       // yaw about base z
      var up = cp * z - sp * yr, depth = sp * z + cp * yr;  // pitch: look down at the part
      return [w / 2 + s * xr, h / 2 - s * up, depth];
    }
    this.layers.forEach(function (l) {
      if (!l.visible) return;
      if (l.kind === 'segments' || l.kind === 'labels') return;  // drawn on top, below
      if (l.kind === 'line') {
        ctx.strokeStyle = l.color; ctx.lineWidth = l.size || 2; ctx.beginPath();
        for (var i = 0; i < l.p.length; i += 3) {
          var q = proj(l.p, i);
          if (i === 0) ctx.moveTo(q[0], q[1]); else ctx.lineTo(q[0], q[1]);
        }
        ctx.stroke();
        return;
      }
      for (var j = 0, n = 0; j < l.p.length; j += 3, n++) {
        var r = proj(l.p, j);
        items.push([r[2], r[0], r[1], l.rgb ? 'rgb(' + l.rgb[3 * n] + ',' + l.rgb[3 * n + 1] + ',' + l.rgb[3 * n + 2] + ')'
                                            : l.color, l.size || 2]);
      }
    });
    items.sort(function (a, b) { return b[0] - a[0]; });
    for (var k = 0; k < items.length; k++) {
      var it = items[k]; ctx.fillStyle = it[3]; ctx.fillRect(it[1] - it[4] / 2, it[2] - it[4] / 2, it[4], it[4]);
    }
    // The line layers again on top, so the trajectory is never hidden by the points.
    this.layers.forEach(function (l) {
      if (!l.visible) return;
      if (l.kind === 'line') {
        ctx.strokeStyle = l.color; ctx.lineWidth = l.size || 2; ctx.setLineDash(l.dash || []); ctx.beginPath();
        for (var i = 0; i < l.p.length; i += 3) {
          var q = proj(l.p, i);
          if (i === 0) ctx.moveTo(q[0], q[1]); else ctx.lineTo(q[0], q[1]);
        }
        ctx.stroke();
      } else if (l.kind === 'segments') {
        ctx.strokeStyle = l.color; ctx.lineWidth = l.size || 1.5; ctx.setLineDash(l.dash || []); ctx.beginPath();
        for (var j = 0; j + 5 < l.p.length; j += 6) {
          var a = proj(l.p, j), b = proj(l.p, j + 3);
          ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
        }
        ctx.stroke();
      }
      ctx.setLineDash([]);
    });
    this.layers.forEach(function (l) {
      if (!l.visible || l.kind !== 'labels') return;
      ctx.font = '12px sans-serif';
      for (var k = 0, n = 0; k < l.p.length; k += 3, n++) {
        var q = proj(l.p, k), t = l.text[n], tw = ctx.measureText(t).width;
        ctx.fillStyle = 'rgba(255,255,255,0.85)'; ctx.fillRect(q[0] + 4, q[1] - 14, tw + 6, 16);
        ctx.strokeStyle = l.color; ctx.lineWidth = 1; ctx.strokeRect(q[0] + 4, q[1] - 14, tw + 6, 16);
        ctx.fillStyle = '#222'; ctx.fillText(t, q[0] + 7, q[1] - 2);
      }
    });
    this.axes(ctx, proj, s);
  };
  function init() {
    var nodes = document.querySelectorAll('canvas[data-view]');
    for (var i = 0; i < nodes.length; i++) {
      var canvas = nodes[i];
      var data = JSON.parse(document.getElementById(canvas.getAttribute('data-view')).textContent);
      var v = new View(canvas, data);
      var box = document.querySelectorAll('input[data-for="' + canvas.id + '"]');
      for (var b = 0; b < box.length; b++) (function (input, view) {
        input.addEventListener('change', function () {
          view.layers[Number(input.getAttribute('data-layer'))].visible = input.checked; view.draw();
        });
      })(box[b], v);
      v.draw();
      status.drawn += 1;
    }
    mark();
  }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', init); else init();
})();
"""
