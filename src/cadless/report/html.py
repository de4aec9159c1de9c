"""``report.html``: one self-contained page per run (contracts section 3).

Everything is inline (the viewer script, SVG figures, data as JSON); the page makes no
network request. Point sets are downsampled so the file stays a few MB.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import transform_points
from cadless.outdir import write_atomic
from cadless.report.clearance import clearance_section
from cadless.report.figures import colour_bar, error_colors, hex_colors, histogram_plot, line_plot
from cadless.report.gaps import gap_point_sets, gaps_section
from cadless.report.poses import poses_section
from cadless.report.program import program_section, tool_axis_parts
from cadless.report.viewer import VIEWER_JS
from cadless.spatial import KDTree
from cadless.trajectory import CONTACT, Trajectory, read_trajectory

log = logging.getLogger(__name__)

#: The papers' Table 1 (robot poses, 8 and 5 views; odometry, 100 images), for comparison.
PAPER_ROWS = (
    ("papers: odometry, 100 images", 13.25, 864.0, (0.0009, 3.16, 10.49)),
    ("papers: robot poses, 5 images", 10.12, 5.70, (0.0002, 2.44, 10.38)),
    ("papers: robot poses, 8 images", 14.15, 10.02, (0.0001, 2.58, 9.14)),
)


@dataclass(frozen=True)
class ReportConfig:
    """Sizes of what the page embeds.

    Attributes
    ----------
    max_model_points : int
        Mesh vertices shown in the 3D view.
    max_workpiece_points : int
    max_cad_points : int
        CAD samples in the colour map.
    colormap_max_m : float, metres
        Distance mapped to the top (red) of the colour map.
    """

    max_model_points: int = 25_000
    max_workpiece_points: int = 15_000
    max_cad_points: int = 20_000
    colormap_max_m: float = 0.003


def _subsample(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    return np.arange(n) if n <= k else np.sort(rng.choice(n, k, replace=False))


def _layer(name: str, points_m: np.ndarray, *, color: str = "#888", rgb: np.ndarray | None = None,
           kind: str = "points", size: float = 2, visible: bool = True) -> dict[str, Any]:
    d: dict[str, Any] = {"name": name, "kind": kind, "size": size, "visible": visible, "color": color,
                         "p": np.round(np.asarray(points_m) * 1000.0, 2).ravel().tolist()}
    if rgb is not None:
        d["rgb"] = np.asarray(rgb, dtype=np.uint8).ravel().tolist()
    return d


def _view(view_id: str, layers: list[dict[str, Any]], width: int = 900, height: int = 520) -> str:
    boxes = "".join(f'<label><input type="checkbox" data-for="{view_id}" data-layer="{i}"'
                    f'{" checked" if l["visible"] else ""}> {html.escape(l["name"])}</label> '
                    for i, l in enumerate(layers))
    data = json.dumps({"layers": layers}, separators=(",", ":")).replace("</", "<\\/")
    return (f'<div class="view"><canvas id="{view_id}" data-view="{view_id}-data" width="{width}" '
            f'height="{height}"></canvas><div class="layers">{boxes} <span class="hint">drag to rotate, '
            f'wheel to zoom</span></div><script type="application/json" id="{view_id}-data">{data}</script></div>')


def _mm(x: float | None, nd: int = 3) -> str:
    return "–" if x is None else f"{1000 * x:.{nd}f}"


def _table(header: list[str], rows: list[list[Any]]) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


CSS = """
body{font-family:sans-serif;margin:24px;max-width:1000px;color:#222}
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px;text-align:right}
th{background:#f2f2f2}td:first-child{text-align:left}canvas{border:1px solid #ccc;cursor:grab;display:block}
.layers{font-size:12px;margin:4px 0}.hint{color:#888}pre{background:#f6f6f6;padding:8px;font-size:11px;overflow:auto}
.note{color:#555;font-size:13px}.warn{color:#a40}
pre.config a{color:#1f4fa8;text-decoration:none}pre.config a:hover{text-decoration:underline}
table.keys td{text-align:left;font-size:12px}table.keys tr:target{background:#fff3c4}h3{font-size:14px}
"""


def _key_figures(metrics: dict[str, Any], acc: dict[str, Any] | None) -> list[str]:
    """The KPI table (the papers' Table 1 form), with only the figures that mean something here.

    No acquisition time without a robot (an imported dataset), no accuracy without a CAD or
    truth, no workpiece -> CAD accuracy where the reconstruction holds more than the CAD
    (a scene), and the papers' rows only beside a robot scan of a part on a table.
    """
    t = metrics.get("timings_s", {})
    robot = metrics.get("acquisition_time_s") is not None
    meaning = (acc or {}).get("meaningful", {"to_cad": True, "from_cad": True})
    to_cad = bool(acc) and meaning.get("to_cad", True)
    from_cad_only = bool(acc) and not to_cad
    header = [""] + (["acquisition time (s)"] if robot else []) + ["elaboration time (s)"]
    if to_cad or not acc:
        header += ["accuracy min (mm)", "accuracy mean (mm)", "accuracy max (mm)"]
    if from_cad_only:
        header += ["CAD → reconstruction median (mm)", "CAD covered within 2 mm (%)"]
    elab = t.get("total")
    row = ["this run"] + ([f"{metrics['acquisition_time_s']:.2f}"] if robot else []) \
        + [f"{elab:.2f}" if elab is not None else "–"]
    if to_cad:
        row += [_mm(acc["to_cad"]["min"], 4), _mm(acc["to_cad"]["mean"]), _mm(acc["to_cad"]["max"])]
    elif not acc:
        row += ["–", "–", "–"]
    if from_cad_only:
        fc = acc.get("from_cad", {})
        row += [_mm(fc.get("median"), 2), f"{100 * fc.get('coverage', float('nan')):.1f}"]
    rows = [row]
    table_scan = (metrics.get("extraction") or {}).get("mode", "table") == "table"
    if robot and table_scan and (to_cad or not acc):
        rows += [[name, f"{a:.2f}", f"{e:.2f}", f"{lo:g}", f"{me:g}", f"{hi:g}"]
                 for name, a, e, (lo, me, hi) in PAPER_ROWS]
    notes = []
    if robot:
        notes.append("Acquisition: estimated robot time of the scan.")
    else:
        notes.append("No acquisition time: the scan records no robot.")
    notes.append("Elaboration: the pipeline from loading to the written outputs.")
    if to_cad:
        notes.append(f"Accuracy: distance of every workpiece point to the true surface (alignment "
                     f"{html.escape(str(acc['alignment']))}).")
    elif acc:
        notes.append("Accuracy: CAD → reconstruction only (" + html.escape(str(meaning.get("why", ""))) + ").")
    else:
        notes.append("Accuracy: not evaluated (no CAD or ground truth; run <code>cadless evaluate</code>).")
    return ["<h2>Key figures</h2>", _table(header, rows), f"<p class='note'>{' '.join(notes)}</p>"]


def build_report(metrics: dict[str, Any], *, model_points: np.ndarray | None = None,
                 model_colors: np.ndarray | None = None, workpiece_points: np.ndarray | None = None,
                 trajectory_points: np.ndarray | None = None, trajectory: Any = None,
                 cad_samples: np.ndarray | None = None,
                 cad_sample_error_m: np.ndarray | None = None, evaluation: dict[str, Any] | None = None,
                 config_text: str = "", cfg: ReportConfig = ReportConfig(), rng: Any = 0,
                 gaps: dict[str, Any] | None = None) -> str:
    """The report page as a string.

    Parameters
    ----------
    metrics : dict
        ``metrics.json`` (timings, acquisition time, accuracy, and when evaluated
        ``trajectory_accuracy`` and ``force``).
    model_points, model_colors : (N, 3) float64 metres / RGB in [0, 1], optional
        The fused model (base frame).
    workpiece_points : (M, 3) float64, metres, optional
    trajectory_points : (K, 3) float64, metres, optional
        Waypoints in order (drawn as one line when ``trajectory`` is not given).
    trajectory : cadless.trajectory.Trajectory, optional
        The planned path: contact per segment, travel dashed, segment labels.
    cad_samples : (P, 3) float64, metres, optional
        CAD points for the colour map, with ``cad_sample_error_m`` (P,) metres (NaN: not
        covered by the reconstruction).
    evaluation : dict, optional
        Curves: ``touch`` (:func:`~cadless.evaluate.touch.touch_curves`), ``force``
        ({setpoint: :func:`~cadless.evaluate.force.force_curve`}).
    config_text : str
        ``config.yaml``.
    cfg : ReportConfig
    rng : numpy.random.Generator, int or None
        For the downsampling.
    gaps : dict, optional
        ``gaps.json``: its patches are layers of the 3D view, with a section of totals.

    Returns
    -------
    str
        HTML.
    """
    gen = np.random.default_rng(rng)
    ev = evaluation or {}
    acc = metrics.get("accuracy")
    ta, fo = metrics.get("trajectory_accuracy"), metrics.get("force")
    parts = _header(metrics)
    parts += _key_figures(metrics, acc)
    parts += poses_section(metrics)
    parts += _execution_figures(ta, fo)
    parts += _view_section(model_points, model_colors, workpiece_points, trajectory_points, trajectory, cfg, gen,
                           gaps, (metrics.get("planning") or {}).get("motion"))
    parts += gaps_section(metrics, gaps)
    parts += clearance_section((metrics.get("planning") or {}).get("motion"), ev.get("waypoints"))
    parts += program_section(metrics.get("planning"))   # issue 14: cycle time, dry run
    if acc:
        parts += _accuracy_section(acc, cad_samples, cad_sample_error_m, cfg, gen)
    if ta and ev.get("touch"):
        parts += _touch_section(ta, ev["touch"])
    if fo and ev.get("force"):
        parts += _force_section(fo, ev["force"])
    parts += _collision_section(metrics.get("execution"))
    parts += _tail(metrics.get("timings_s", {}), config_text)
    return "".join(parts)


def _header(metrics: dict[str, Any]) -> list[str]:
    """Title, what was scanned and when, and the run's warnings."""
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>cadless report</title>"
             f"<style>{CSS}</style></head><body>",
             "<h1>cadless report</h1>",
             f"<p class='note'>scan <code>{html.escape(str(metrics.get('scan', '?')))}</code>, "
             f"{metrics.get('frames', '?')} frames, {html.escape(str(metrics.get('pose_source', '?')))} poses, "
             f"cadless {html.escape(str(metrics.get('cadless', '')))}, written "
             f"{_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}</p>"]
    for w in metrics.get("warnings", []) or []:
        parts.append(f"<p class='warn'>warning: {html.escape(str(w))}</p>")
    return parts


def _execution_figures(ta: dict[str, Any] | None, fo: dict[str, Any] | None) -> list[str]:
    """The touch-stop and force figures in one table (empty before evaluation)."""
    if not (ta or fo):
        return []
    krows = []
    if ta:
        e = ta["abs_error_m"]
        krows.append(["trajectory height error, touch-stop (mm)", _mm(e["min"]), _mm(e["mean"]), _mm(e["max"])])
        if ta.get("tool_axis_error_m"):   # issue 14: along the tool axis
            t = ta["tool_axis_error_m"]
            krows.append(["trajectory error along tool z, touch-stop (mm)", _mm(t["min"]), _mm(t["mean"]),
                          _mm(t["max"])])
    for r in (fo or {}).get("runs", []):
        krows.append([f"contact force at {r['setpoint_n']:g} N: min / mean / max (N)", f"{r['min_n']:.2f}",
                      f"{r['mean_n']:.2f}", f"{r['max_n']:.2f}"])
    return [_table(["", "min", "mean", "max"], krows)]


def _view_section(model_points: np.ndarray | None, model_colors: np.ndarray | None,
                  workpiece_points: np.ndarray | None, trajectory_points: np.ndarray | None,
                  trajectory: Trajectory | None, cfg: ReportConfig, gen: np.random.Generator,
                  gaps: dict[str, Any] | None = None, motion: dict[str, Any] | None = None) -> list[str]:
    """The 3D view of model, workpiece, tool path, the closest approaches of the robot to the
    cell (``motion``: ``metrics.json`` ``planning.motion``) and what the scan missed (hidden at first)."""
    layers = []
    if model_points is not None and len(model_points):
        i = _subsample(len(model_points), cfg.max_model_points, gen)
        rgb = None if model_colors is None else np.clip(np.asarray(model_colors)[i] * 255, 0, 255)
        layers.append(_layer("model (fused mesh vertices)", model_points[i], rgb=rgb, size=2))
    if workpiece_points is not None and len(workpiece_points):
        i = _subsample(len(workpiece_points), cfg.max_workpiece_points, gen)
        layers.append(_layer("workpiece", workpiece_points[i], color="#3b7dd8", size=2, visible=model_points is None))
    if trajectory is not None and len(trajectory):
        layers += _path_layers(trajectory)
    elif trajectory_points is not None and len(trajectory_points):
        layers.append(_layer("trajectory", trajectory_points, color="#e02020", kind="line", size=2))
    layers += _closest_layers(motion)
    layers += [_layer(name, pts, color=c, size=3, visible=False) for name, pts, c in gap_point_sets(gaps)]
    if not layers:
        return []
    parts = ["<h2>Model, workpiece and trajectory</h2>", _view("view3d", layers)]
    if trajectory is not None:
        parts.append("<p class='note'>Red: the tool in contact (one polyline per segment, labelled "
                     "<i>segment: area</i>); grey dashed: free travel, approach and retract moves. Axes: the "
                     "robot base frame's directions at the corner of the data.</p>")
    return parts


def _accuracy_section(acc: dict[str, Any], cad_samples: np.ndarray | None, cad_sample_error_m: np.ndarray | None,
                      cfg: ReportConfig, gen: np.random.Generator) -> list[str]:
    """Model accuracy: the CAD colour map, the histogram, the distance tables, coverage, alignment."""
    parts = ["<h2>Model accuracy</h2>"]
    vmax = cfg.colormap_max_m
    if cad_samples is not None and cad_sample_error_m is not None and len(cad_samples):
        i = _subsample(len(cad_samples), cfg.max_cad_points, gen)
        err = np.asarray(cad_sample_error_m)[i]
        rgb = error_colors(np.nan_to_num(err, nan=0.0), vmax)
        rgb[~np.isfinite(err)] = (190, 190, 190)
        parts.append("<p class='note'>Each true-surface point coloured by the distance to the CAD of its nearest "
                     f"reconstructed point (blue 0 mm to red ≥ {vmax * 1e3:g} mm; grey: no reconstructed point "
                     "within 2 mm).</p>")
        parts.append(_view("viewcad", [_layer("CAD points, error colour", cad_samples[i], rgb=rgb, size=2)],
                           height=460))
        parts.append(colour_bar(vmax * 1e3, "distance of the nearest reconstructed point to the CAD (mm)",
                                missing="no reconstructed point within 2 mm"))
    to_cad_meaningful = acc.get("meaningful", {}).get("to_cad", True)
    h = acc.get("histogram")
    if h and to_cad_meaningful:
        edges = np.asarray(h["edges_m"]) * 1000
        centres = 0.5 * (edges[:-1] + edges[1:]) / 1000
        cols = hex_colors(error_colors(centres, vmax))
        parts.append(histogram_plot(edges.tolist(), h["counts"], "Distance of workpiece points to the true "
                                    "surface", "distance (mm)", colors=cols))
    if to_cad_meaningful:
        s = acc["to_cad"]
        parts.append(_table(["workpiece → CAD (mm)", "min", "mean", "median", "p95", "max"],
                            [["", _mm(s["min"], 4), _mm(s["mean"]), _mm(s["median"]), _mm(s["p95"]),
                              _mm(s["max"])]]))
    fc = acc.get("from_cad", {})
    if not to_cad_meaningful and "median" in fc:
        parts.append(_table(["CAD → reconstruction (mm)", "min", "mean", "median", "p95", "max"],
                            [["", _mm(fc["min"], 4), _mm(fc["mean"]), _mm(fc["median"]), _mm(fc["p95"]),
                              _mm(fc["max"])]]))
        parts.append(f"<p class='note'>Workpiece → CAD is not shown: "
                     f"{html.escape(str(acc['meaningful'].get('why', '')))}.</p>")
    if "coverage" in fc:
        over = html.escape(str(fc.get("coverage_over", "")))
        parts.append(f"<p class='note'>Coverage: {100 * fc['coverage']:.1f} % of the {over} "
                     f"within {fc.get('coverage_threshold_m', 0.002) * 1e3:g} mm of a reconstructed point.</p>")
    al = acc.get("alignment_info") or {}
    if acc.get("alignment") not in (None, "none"):
        parts.append(f"<p class='note'>Alignment {html.escape(str(acc['alignment']))}: "
                     f"{html.escape(json.dumps(al, default=str)[:400])}</p>")
    return parts


def _touch_section(ta: dict[str, Any], tc: dict[str, Any]) -> list[str]:
    """Trajectory accuracy: generated and touched heights along the path."""
    s_mm = [x * 1000 for x in tc["path_s_m"]]
    gen_z = [z * 1000 for z in tc["generated_z_m"]]
    tou_z = [None if z is None else z * 1000 for z in tc["touched_z_m"]]
    mg, mt = float(np.mean(gen_z)), float(np.nanmean([z for z in tou_z if z is not None]))
    return ["<h2>Trajectory accuracy (touch-stop)</h2>",
            "<p class='note'>At each contact waypoint the tool moves along tool z until it meets the true "
            "surface; error = generated minus touched height. Dashed: the means.</p>",
            line_plot([("generated (model)", s_mm, gen_z), ("touched (true surface)", s_mm, tou_z),
                       ("mean generated", [s_mm[0], s_mm[-1]], [mg, mg]),
                       ("mean touched", [s_mm[0], s_mm[-1]], [mt, mt])],
                      "Height along the path", "path (mm)", "height z (mm)",
                      dashed=("mean generated", "mean touched")),
            line_plot([("error", s_mm, [None if b is None else a - b for a, b in zip(gen_z, tou_z)])],
                      "Height error along the path", "path (mm)", "generated − touched (mm)"),
            _table(["|error| (mm)", "min", "mean", "max", "p95", "signed mean", "missed"],
                   [["", _mm(ta["abs_error_m"]["min"]), _mm(ta["abs_error_m"]["mean"]),
                     _mm(ta["abs_error_m"]["max"]), _mm(ta["abs_error_m"]["p95"]),
                     _mm(ta["signed_error_m"]["mean"]), ta["missed"]]])] + tool_axis_parts(ta, tc)


def _force_section(fo: dict[str, Any], fcur: dict[str, Any]) -> list[str]:
    """Contact force along the path, per setpoint, and its table."""
    parts = ["<h2>Contact force along the path (simulated force mode)</h2>",
             f"<p class='note'>{html.escape(fo.get('backend', ''))}: the UR5e built from its DH table follows the "
             "trajectory in force mode along tool z on the true workpiece (heightfield); force measured at the "
             f"flange. {html.escape(fo.get('definition', ''))}.</p>"]
    for key, c in fcur.items():
        parts.append(line_plot([("force", c["time_s"], c["force_n"]), ("setpoint", c["time_s"], c["setpoint_n"])],
                               f"Contact force, setpoint {key} N", "time in contact (s)", "force (N)",
                               height=220))
    parts.append(_table(["setpoint (N)", "mean (N)", "std (N)", "min (N)", "max (N)", "contact lost (% path)",
                         "contact lost (% time)", "real-time factor"],
                        [[f"{r['setpoint_n']:g}", f"{r['mean_n']:.2f}", f"{r['std_n']:.2f}", f"{r['min_n']:.2f}",
                          f"{r['max_n']:.2f}", f"{100 * r['contact_lost_path_fraction']:.2f}",
                          f"{100 * r['contact_lost_time_fraction']:.2f}",
                          f"{r.get('execution', {}).get('real_time_factor', float('nan')):.1f}x"]
                         for r in fo.get("runs", [])]))
    verdict = fo.get("verdict") or {}
    for line in verdict.get("problems", []):
        parts.append(f"<p class='warn'><b>FAILED:</b> {html.escape(line)}</p>")
    for line in verdict.get("notes", []):
        parts.append(f"<p class='note'>Noted (not the program's setpoint): {html.escape(line)}</p>")
    if verdict.get("ok"):
        own = verdict.get("band_setpoint_n")
        band = "its setpoint" if own is None else f"the program's setpoint ({own:g} N)"
        parts.append(f"<p class='note'>Verdict: every run stays within the force limit ({verdict.get('max_force_n')} N), "
                     f"and the run at {band} within +-50 % of it after touch-down.</p>")
    return parts


def _collision_section(ex: dict[str, Any] | None) -> list[str]:
    """The collisions of the simulated execution with the reconstructed scene (``metrics.json`` ``execution``)."""
    if not isinstance(ex, dict) or not isinstance(ex.get("collisions"), list):
        return []
    hits = ex["collisions"]
    parts = ["<h2>Collisions in the simulated execution</h2>",
             f"<p class='note'>{html.escape(str(ex.get('definition', '')))} {ex.get('collision_checks', 0)} checks "
             f"over {ex.get('sim_time_s', 0):.1f} s simulated at {ex.get('setpoint_n', 0):g} N.</p>"]
    if not hits:
        return parts + ["<p class='note'>Verdict: no collision.</p>"]
    parts.append(f"<p class='warn'><b>FAILED:</b> {len(hits)} collision(s).</p>")
    rows = [[f"{c['time_s']:.2f}-{c['end_s']:.2f}", c["body"], c["object"],
             f"{c['segment']} {c.get('label') or ''}", c["move"], c["waypoint"],
             f"{c['depth_m'] * 1e3:.1f}", ", ".join(f"{v * 1e3:.1f}" for v in c["position_m"])] for c in hits[:200]]
    return parts + [_table(["time (s)", "body", "object", "segment", "move", "waypoint", "depth (mm)",
                            "where (mm, base)"], rows)]


def _tail(timings: dict[str, float], config_text: str) -> list[str]:
    """Timings, the configuration, and the viewer's script."""
    parts: list[str] = []
    if timings:
        parts += ["<h2>Timings</h2>", _table(["stage", "seconds"], [[k, f"{v:.3f}"] for k, v in timings.items()])]
    if config_text:
        parts += ["<h2>Configuration</h2>", "<p class='note'>Each key links to its meaning below (the same "
                  "text as docs/config.md and docs/jobs.md of cadless).</p>", config_dump(config_text)]
    parts.append(f"<script>{VIEWER_JS}</script></body></html>")
    return parts


def _closest_layers(motion: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The TCP where the robot came closest to the cell, free moves and contact moves, labelled
    with the body, the object and the clearance (issue 14)."""
    pts, text = [], []
    for kind, label in (("free", "free moves"), ("contact", "contact passes")):
        c = (motion or {}).get(f"closest_{kind}")
        clear = (motion or {}).get(f"min_{kind}_clearance_m")
        if not isinstance(c, dict) or not isinstance(c.get("tcp_m"), list) or len(c["tcp_m"]) != 3:
            continue
        pts.append(np.asarray(c["tcp_m"], dtype=np.float64))
        gap = f" {1e3 * clear:.1f} mm" if isinstance(clear, (int, float)) else ""
        text.append(f"closest, {label}: {c.get('body', '?')} - {c.get('object', '?')}{gap}")
    if not pts:
        return []
    return [_layer("closest approach of the robot (TCP there)", np.array(pts), color="#c05000", size=7),
            {**_layer("closest approach: labels", np.array(pts), color="#c05000", kind="labels"), "text": text}]


def _path_layers(traj: Trajectory) -> list[dict[str, Any]]:
    """Contact polylines (one layer per segment), travel moves dashed, segment labels."""
    layers, travel, label_p, label_t = [], [], [], []
    p, kind, seg = traj.positions_m, traj.kind, traj.segment
    for k in range(1, len(p)):
        if not (kind[k] == CONTACT and kind[k - 1] == CONTACT and seg[k] == seg[k - 1]):
            travel += [p[k - 1], p[k]]
    contact = [(i, s) for i, s in enumerate(traj.split()) if s.contact.any()]
    for n, (i, s) in enumerate(contact):
        c = s.positions_m[s.contact]
        layers.append(_layer(f"segment {i}: {s.label or 'contact'}" if n < 12 else "", c, color="#e02020",
                             kind="line", size=2))
        label_p.append(c[0])
        label_t.append(f"{i}: {s.label}" if s.label else str(i))
    if len(contact) > 12:  # one checkbox for the rest
        rest = [ly for ly in layers[12:]]
        layers = layers[:12] + [{**rest[0], "name": f"segments 12-{len(contact) - 1}",
                                 "p": [v for ly in rest for v in ly["p"] + ly["p"][-3:]]}]
    if travel:
        layers.append({**_layer("free travel, approach, retract", np.array(travel), color="#8a8a8a", kind="segments",
                                size=1.5), "dash": [5, 4]})
    if label_p:
        layers.append({**_layer("segment labels", np.array(label_p), color="#e02020", kind="labels"),
                       "text": label_t})
    return layers


class KeyDocSection:
    """A section of config.yaml (``fusion``, ``extraction.plane``): its keys follow it."""

    def __init__(self, key: str):
        self.key, self.kind = key, "section"
        self.text = f"the options of {key} (the keys {key}.* below)"


def config_dump(config_text: str) -> str:
    """``config.yaml`` as preformatted text whose keys link to a glossary of their meaning."""
    from cadless.configdoc import docs_by_key  # start-up: the glossary imports every stage's options

    docs = docs_by_key()
    out, stack, used = [], [], []
    for line in config_text.splitlines():
        m = re.match(r"^(\s*)([A-Za-z_][\w]*):(.*)$", line)
        if not m:
            out.append(html.escape(line))
            continue
        indent = len(m.group(1))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, m.group(2)))
        key = ".".join(k for _, k in stack)
        doc = docs.get(key) or (docs.get(".".join(key.split(".")[:2])) if key.startswith("job.") else None)
        if doc is None and any(k.startswith(key + ".") for k in docs):  # a section: its first key's group
            doc = KeyDocSection(key)
        name = html.escape(m.group(2))
        if doc is None:
            out.append(html.escape(line))
            continue
        if doc.key not in used:
            used.append(doc.key)
        out.append(f"{m.group(1)}<a href='#cfg-{doc.key}' title='{html.escape(doc.text, quote=True)}'>{name}</a>:"
                   f"{html.escape(m.group(3))}")
    docs.update({k: KeyDocSection(k) for k in used if k not in docs})
    rows = "".join(f"<tr id='cfg-{html.escape(k)}'><td><code>{html.escape(k)}</code></td><td>"
                   f"{html.escape(docs[k].kind)}</td><td>{html.escape(docs[k].text)}</td></tr>" for k in used)
    return (f"<pre class='config'>{chr(10).join(out)}</pre><h3>Configuration keys</h3><table class='keys'>"
            f"<thead><tr><th>key</th><th>type, unit</th><th>meaning</th></tr></thead><tbody>{rows}</tbody></table>")


def write_report(out_dir: str | os.PathLike, target: str | os.PathLike | None = None, *,
                 truth_dir: str | os.PathLike | None = None, evaluation: dict[str, Any] | None = None,
                 cfg: ReportConfig = ReportConfig()) -> Path:
    """Write ``report.html`` from what a run folder holds.

    Parameters
    ----------
    out_dir : path
        The run folder (``metrics.json``, ``model.ply``, ``workpiece.ply``, and when
        present ``trajectory.json``, ``config.yaml``, ``evaluation.json``).
    target : path, optional
        Where to write (default ``out_dir/report.html``).
    truth_dir : path, optional
        The simulator's truth folder: enables the colour map on the true surface.
    evaluation : dict, optional
        Curves (default: ``out_dir/evaluation.json`` when it exists).
    cfg : ReportConfig

    Returns
    -------
    Path
        The written file.
    """
    from cadless import o3d_adapter  # start-up: Open3D, for the PLY files only

    out = Path(out_dir)
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").is_file() else {}
    model_p = model_c = wp = None
    if (out / "model.ply").is_file():
        m = o3d_adapter.read_mesh(out / "model.ply")
        model_p, model_c = m.vertices_m, m.colors
    if (out / "workpiece.ply").is_file():
        wp = o3d_adapter.read_points(out / "workpiece.ply").points_m
    traj = None
    if (out / "trajectory.json").is_file():
        try:
            traj = read_trajectory(out / "trajectory.json")
        except InputError as exc:  # a broken trajectory must not stop the report
            log.warning("report: trajectory not shown (%s)", exc)
    if evaluation is None and (out / "evaluation.json").is_file():
        evaluation = json.loads((out / "evaluation.json").read_text())
    if traj is not None:   # the per-waypoint clearance of the plan (issue 14), as the file holds it
        evaluation = {**(evaluation or {}), "waypoints": json.loads((out / "trajectory.json").read_text())["waypoints"]}
    cad_s = cad_e = None
    if truth_dir is not None and wp is not None and metrics.get("accuracy"):
        cad_s, cad_e = _cad_colour_map(wp, Path(truth_dir), metrics["accuracy"])
    cfg_text = (out / "config.yaml").read_text() if (out / "config.yaml").is_file() else ""
    gaps = None
    if (out / "gaps.json").is_file():
        try:
            gaps = json.loads((out / "gaps.json").read_text())
        except ValueError as exc:  # a damaged gaps.json must not stop the report
            log.warning("report: gaps not shown (%s)", exc)
    page = build_report(metrics, model_points=model_p, model_colors=model_c, workpiece_points=wp,
                        trajectory=traj, cad_samples=cad_s, cad_sample_error_m=cad_e,
                        evaluation=evaluation, config_text=cfg_text, cfg=cfg, gaps=gaps)
    path = Path(target) if target is not None else out / "report.html"
    write_atomic(path, page)
    log.info("report: %s (%.1f MB)", path, path.stat().st_size / 1e6)
    return path


def refresh_report(out_dir: str | os.PathLike) -> Path:
    """Rewrite ``report.html`` after the folder changed (``cadless plan``, ``cadless pick``).

    The error colour map is kept when the run was evaluated against the simulator's truth
    and that folder is still there (``metrics.json`` accuracy.cad.path).
    """
    out = Path(out_dir)
    truth = None
    try:
        cad = json.loads((out / "metrics.json").read_text()).get("accuracy", {}).get("cad", {})
        if isinstance(cad, dict) and cad.get("source") == "truth" and cad.get("path"):
            truth = Path(cad["path"]).parent if (Path(cad["path"]).parent / "truth.json").is_file() else None
    except (OSError, ValueError, AttributeError):
        truth = None
    return write_report(out, truth_dir=truth)


def _cad_colour_map(points_base: np.ndarray, truth_dir: Path,
                    accuracy: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Visible true-surface samples and the to-CAD error of their nearest reconstructed point."""
    from cadless.evaluate.distance import load_cad, read_truth, visible_surface_samples  # start-up: Open3D

    truth = read_truth(truth_dir)
    cad = load_cad(truth.stl_path)
    samples = visible_surface_samples(cad, truth.views, 0.001, (truth.table,), 0)
    aligned = transform_points(np.asarray(accuracy.get("recon2cad", np.eye(4).tolist())), points_base)
    to_cad = cad.distance(aligned)
    d, idx = KDTree.centred(aligned).query(samples)
    err = np.where(d <= 0.002, to_cad[idx], np.nan)
    return samples, err
