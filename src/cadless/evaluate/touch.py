"""Trajectory accuracy by touch-stop, as the papers measured it, and along the tool axis.

For every contact waypoint the tool starts a little above it (against tool z) and moves
along tool z until it meets the true surface, where it stops (UR ``tool_contact``). The
touched point is exact here: a ray cast along tool z on the true mesh. The papers'
figure is the *height* error: generated minus touched height (base z), per waypoint,
and its min/mean/max of the absolute value; both height curves along the path are kept
for the plot.

On a side face the height error hides what matters (the error there is horizontal): the
error *along the tool axis* (how far the surface is from the waypoint along tool z, the
direction force mode pushes in) and the *tool angle* (between tool z and the true
surface normal at the touched point) are measured too, and they make the verdict
(:func:`touch_verdicts`): the tool-axis error within ``max_tool_axis_error_m`` and the
tool angle within ``max_tool_angle_rad`` at 95 % of the waypoints and within twice these
everywhere (a few outliers at a face's border do not fail a program; edge passes are not
judged by the angle: they hold the tool on the bisector of two faces by design).

The probe is a line; the tool is a flat pad (the job's ``tool.radius_mm``). Where the line
misses the face the pass lies on, at the face's border (a waypoint within the
reconstruction's error of a step's edge: the line runs down the riser to the lower face),
the pad still rests on the face: it stops at the first surface anywhere under its disc.
A waypoint beyond a verdict's limit is therefore judged again with the pad (rays from
its centre, two rings at half and full radius; the error and the angle at the first
contact), and it passes when the pad is within the limits (``pad_cleared``). The other
way round, a pad whose first contact lies off the plane of the probe's face by more than
the limit, more than the limit before the waypoint (a riser or a wall within the pad's
radius of the pass, which the line passes by; a concave surface the flat pad cannot
follow), is judged by the pad's error (``pad_blocked``). A pad tilted on the probe's face
touches it with its rim, on that plane: the angle verdict judges that. The figures stay
the probe's (the papers').
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import CadlessError, EmptyRegionError, InputError
from cadless.geometry import check_points, check_positive
from cadless.robot.cellmodel import ToolGeometry
from cadless.safeio import load_yaml
from cadless.trajectory import read_trajectory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TouchConfig:
    """Touch-stop settings.

    Attributes
    ----------
    start_offset_m : float, metres
        The probe starts this far before the waypoint (against tool z).
    max_travel_m : float, metres
        Longest move along tool z from the start; a waypoint whose surface is not found
        within it counts as a miss.
    max_tool_axis_error_m : float, metres
        Verdict: the largest error along the tool axis a program may have (3 mm: the
        papers' worst published trajectory error, on a cardboard box; the force loop
        absorbs the error, but a larger one means the model is not the part).
    max_tool_angle_rad : float, radians
        Verdict: the largest angle between tool z and the true surface normal (10 deg: a
        flat pad of 20 mm radius then lifts its rim 3.5 mm and presses on its edge, and
        17 % of the force pushes sideways).
    pad_radius_m : float, metres
        Radius of the tool's pad (the job's ``tool.radius_mm``; default the default tool's),
        for judging again the waypoints beyond a limit; 0: the probe only.
    """

    start_offset_m: float = 0.02
    max_travel_m: float = 0.06
    max_tool_axis_error_m: float = 0.003
    max_tool_angle_rad: float = math.radians(10.0)
    pad_radius_m: float = ToolGeometry.radius_m


@dataclass(frozen=True, eq=False)
class TouchResult:
    """Per-waypoint touch-stop result (contact waypoints only).

    Attributes
    ----------
    index : (K,) int64
        Waypoint index in the trajectory.
    generated_base_m : (K, 3) float64, metres, base frame
        The waypoints.
    touched_base_m : (K, 3) float64, metres, base frame
        Where the probe met the true surface (NaN for a miss).
    hit : (K,) bool
    height_error_m : (K,) float64, metres
        Generated minus touched height (base z); NaN for a miss. Positive: the trajectory
        lies above the true surface.
    along_tool_error_m : (K,) float64, metres
        Signed distance from the waypoint to the touched point along tool z (positive:
        the surface is further along tool z, i.e. the waypoint is short of it).
    path_s_m : (K,) float64, metres
        Distance along the path of each waypoint.
    tool_angle_rad : (K,) float64, radians
        Angle between tool z and the true surface normal at the touched point (0: the tool
        square to the surface); NaN for a miss.
    pad_along_tool_error_m, pad_tool_angle_rad : (K,) float64, optional
        The same two for the tool's pad (:attr:`TouchConfig.pad_radius_m`): at its first
        contact with the surface anywhere under its disc; None without a pad.
    pad_off_face_m : (K,) float64, metres, optional
        Distance of the pad's first contact from the plane of the face the probe met (0 on
        that face, a tilted pad's rim included; a riser under the disc lies off it).
    """

    index: np.ndarray
    generated_base_m: np.ndarray
    touched_base_m: np.ndarray
    hit: np.ndarray
    height_error_m: np.ndarray
    along_tool_error_m: np.ndarray
    path_s_m: np.ndarray
    tool_angle_rad: np.ndarray | None = None
    pad_along_tool_error_m: np.ndarray | None = None
    pad_tool_angle_rad: np.ndarray | None = None
    pad_off_face_m: np.ndarray | None = None


def touch_stop(positions_base: np.ndarray, tool_z_base: np.ndarray, vertices_base: np.ndarray,
               triangles: np.ndarray, cfg: TouchConfig = TouchConfig()) -> TouchResult:
    """Touch-stop every waypoint on the true surface.

    Parameters
    ----------
    positions_base : (K, 3) float64, metres, base frame
        Contact waypoints.
    tool_z_base : (K, 3) float64, base frame
        Tool z (into the surface) at each waypoint; normalised here.
    vertices_base : (V, 3) float64, metres, base frame
        The true surface (e.g. ``truth/workpiece.stl``).
    triangles : (M, 3) int
    cfg : TouchConfig

    Returns
    -------
    TouchResult

    Raises
    ------
    InputError
        If the arrays have the wrong shapes or the mesh is empty.
    """
    import open3d as o3d  # start-up: Open3D on first use

    p = check_points(positions_base, "positions_base")
    z = check_points(tool_z_base, "tool_z_base")
    if len(z) != len(p):
        raise InputError(f"touch_stop: {len(p)} positions but {len(z)} tool z axes")
    norm = np.linalg.norm(z, axis=1, keepdims=True)
    if np.any(norm < 1e-9):
        raise InputError("touch_stop: a tool z axis is zero")
    z = z / norm
    v = check_points(vertices_base, "vertices_base")
    t = np.asarray(triangles)
    if len(v) == 0 or t.ndim != 2 or len(t) == 0:
        raise InputError("touch_stop: the true surface has no triangles")
    check_positive(cfg.max_travel_m, "TouchConfig.max_travel_m")
    centre = 0.5 * (v.min(0) + v.max(0))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((v - centre).astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    start = p - cfg.start_offset_m * z
    t_hit, angle, normal = _cast(scene, start - centre, z, cfg.max_travel_m)
    hit = np.isfinite(t_hit)
    # The scene is float32 around the mesh centre: hit distances are good to ~1e-8 m.
    touched = np.where(hit[:, None], start + np.where(hit, t_hit, 0.0)[:, None] * z, np.nan)
    height_error = np.where(hit, p[:, 2] - touched[:, 2], np.nan)
    along = np.where(hit, t_hit - cfg.start_offset_m, np.nan)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))] if len(p) else np.zeros(0)
    pad_along = pad_angle = pad_off = None
    if cfg.pad_radius_m > 0 and len(p):
        pad_t, pad_angle, pad_point = _pad_cast(scene, start - centre, z, cfg)
        pad_along = pad_t - cfg.start_offset_m
        # How far the pad's first contact lies off the plane of the face the probe met.
        pad_off = np.abs(np.einsum("ij,ij->i", pad_point + centre - touched, normal))
    return TouchResult(np.arange(len(p)), p, touched, hit, height_error, along, s, angle, pad_along, pad_angle,
                       pad_off)


def _cast(scene: Any, origins: np.ndarray, z: np.ndarray, max_travel_m: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance to the first hit along ``z`` from ``origins`` (NaN beyond ``max_travel_m``), the
    angle of ``z`` to the hit triangle's normal (either winding) and that unit normal (NaN for
    a miss)."""
    import open3d as o3d  # start-up: Open3D on first use

    cast = scene.cast_rays(o3d.core.Tensor(np.hstack([origins, z]).astype(np.float32)))
    t_hit = cast["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t_hit) & (t_hit <= max_travel_m)
    normal = cast["primitive_normals"].numpy().astype(np.float64)
    normal = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-12)[:, None]
    cos = np.abs(np.einsum("ij,ij->i", normal, z))
    return (np.where(hit, t_hit, np.nan), np.where(hit, np.arccos(np.clip(cos, 0.0, 1.0)), np.nan),
            np.where(hit[:, None], normal, np.nan))


def _pad_cast(scene: Any, origins: np.ndarray, z: np.ndarray, cfg: TouchConfig
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pad's first contact moving along ``z``: the nearest hit of rays from its centre and two
    rings (8 at half, 16 at full radius) in the disc square to ``z``, the angle there and the
    contact point (scene coordinates)."""
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    ex = np.cross(z, helper)
    ex /= np.linalg.norm(ex, axis=1, keepdims=True)
    ey = np.cross(z, ex)
    disc = [(0.0, 0.0)] + [(0.5 * math.cos(a), 0.5 * math.sin(a)) for a in np.arange(8) * math.pi / 4] + \
        [(math.cos(a), math.sin(a)) for a in np.arange(16) * math.pi / 8]
    r = cfg.pad_radius_m
    o = np.concatenate([origins + r * (u * ex + v * ey) for u, v in disc])
    t_hit, angle, _ = _cast(scene, o, np.tile(z, (len(disc), 1)), cfg.max_travel_m)
    t_hit = t_hit.reshape(len(disc), -1)
    angle = angle.reshape(len(disc), -1)
    first = np.argmin(np.where(np.isfinite(t_hit), t_hit, np.inf), axis=0)
    cols = np.arange(t_hit.shape[1])
    point = o.reshape(len(disc), -1, 3)[first, cols] + t_hit[first, cols][:, None] * z
    return t_hit[first, cols], angle[first, cols], point


def touch_report(res: TouchResult, cfg: TouchConfig = TouchConfig(), judge_angle: np.ndarray | None = None
                 ) -> dict[str, Any]:
    """JSON-ready summary: ``abs_error_m`` min/mean/max/p95, ``signed_error_m`` mean/std, misses
    (base z, the papers' figure); ``tool_axis_error_m`` and ``signed_tool_axis_error_m`` (along
    tool z), ``tool_angle_rad`` mean/p95/max, and the ``verdict`` (:func:`touch_verdicts`).

    Parameters
    ----------
    res : TouchResult
    cfg : TouchConfig
        The verdict's limits.
    judge_angle : (K,) bool, optional
        Which waypoints the angle verdict covers (default: all).

    Raises
    ------
    EmptyRegionError
        If no waypoint touched the true surface.
    """
    e = res.height_error_m[res.hit]
    if len(e) == 0:
        raise EmptyRegionError(f"touch-stop: none of the {len(res.hit)} contact waypoints met the true surface")
    a = np.abs(e)
    rep = {"units": "m", "waypoints": int(len(res.hit)), "touched": int(res.hit.sum()),
           "missed": int((~res.hit).sum()),
           "abs_error_m": {"min": float(a.min()), "mean": float(a.mean()), "max": float(a.max()),
                           "p95": float(np.percentile(a, 95))},
           "signed_error_m": {"mean": float(e.mean()), "std": float(e.std())},
           "generated_mean_height_m": float(res.generated_base_m[res.hit, 2].mean()),
           "touched_mean_height_m": float(res.touched_base_m[res.hit, 2].mean()),
           "definition": "generated minus touched height (base z), touch along tool z"}
    rep.update(_tool_axis_figures(res))
    judged = res.hit if judge_angle is None else res.hit & np.asarray(judge_angle, bool)
    rep["verdict"] = touch_verdicts(res, cfg, judged)
    return rep


def _tool_axis_figures(res: TouchResult) -> dict[str, Any]:
    """The figures along the tool axis (issue 14): error and angle to the true normal."""
    t = res.along_tool_error_m[res.hit]
    at = np.abs(t)
    out: dict[str, Any] = {
        "tool_axis_error_m": {"min": float(at.min()), "mean": float(at.mean()), "max": float(at.max()),
                              "p95": float(np.percentile(at, 95))},
        "signed_tool_axis_error_m": {"mean": float(t.mean()), "std": float(t.std())},
        "tool_axis_definition": "distance from the waypoint to the true surface along tool z (positive: the "
                                "waypoint lies short of the surface, outside the part)"}
    if res.tool_angle_rad is not None:
        g = res.tool_angle_rad[res.hit]
        out["tool_angle_rad"] = {"mean": float(g.mean()), "p95": float(np.percentile(g, 95)), "max": float(g.max())}
        out["tool_angle_definition"] = "angle between tool z and the true surface normal at the touched point"
    return out


def _beyond(x: np.ndarray, limit: float, scale: float, unit: str, what: str) -> str | None:
    """One line when ``x``'s p95 exceeds ``limit`` or its max twice ``limit`` (a few outliers, at a
    face's border or a hole, do not fail a program; a wide one does); None when within."""
    if not len(x):
        return None
    p95, top = float(np.percentile(x, 95)), float(x.max())
    if p95 <= limit and top <= 2 * limit:
        return None
    n = int((x > limit).sum())
    return (f"touch-stop: {what} by up to {scale * top:.2f} {unit} (p95 {scale * p95:.2f} {unit}; {n} of {len(x)} "
            f"waypoints beyond {scale * limit:g} {unit})")


def touch_verdicts(res: TouchResult, cfg: TouchConfig = TouchConfig(), judge_angle: np.ndarray | None = None
                   ) -> dict[str, Any]:
    """The touch-stop verdict: tool-axis error and tool angle within the limits of ``cfg``
    (p95 within the limit, max within twice it).

    Parameters
    ----------
    res : TouchResult
    cfg : TouchConfig
    judge_angle : (K,) bool, optional
        The waypoints the angle is judged at (default: every touched one).

    Returns
    -------
    dict
        ``ok``, ``problems`` (one line each), the limits (metres, radians).
    """
    problems = []
    err, ang, cleared, blocked = _judged(res, cfg)
    line = _beyond(err[res.hit], cfg.max_tool_axis_error_m, 1e3, "mm",
                   "the path is off the true surface along the tool axis")
    if line:
        problems.append(line)
    if ang is not None:
        sel = res.hit if judge_angle is None else np.asarray(judge_angle, bool) & res.hit
        line = _beyond(ang[sel], cfg.max_tool_angle_rad, 180 / math.pi, "deg",
                       "the tool axis is off the true surface normal")
        if line:
            problems.append(line)
    return {"ok": not problems, "problems": problems, "max_tool_axis_error_m": cfg.max_tool_axis_error_m,
            "max_tool_angle_rad": cfg.max_tool_angle_rad, "rule": "p95 within the limit and max within twice it",
            "angle_judged_waypoints": int(len(res.hit) if judge_angle is None else np.sum(judge_angle)),
            "pad_radius_m": cfg.pad_radius_m, "pad_cleared": cleared, "pad_blocked": blocked,
            "note": "edge passes are not judged by the angle (the tool sits on the bisector of two faces); a "
                    "waypoint beyond a limit whose pad rests on the surface within the limits passes; one whose "
                    "pad meets another surface beyond the limit before it is judged by the pad"}


def _judged(res: TouchResult, cfg: TouchConfig) -> tuple[np.ndarray, np.ndarray | None, int, int]:
    """The tool-axis error and angle the verdict judges (module docstring): the probe's; the pad's
    where the probe is beyond a limit and the pad within both (``cleared``: the pad rests on the
    face at its border); the pad's error where the pad meets another surface than the probe's
    face, more than the limit before the waypoint (``blocked``: a riser or wall under the disc,
    which the line passes by). Returns (error, angle, cleared, blocked)."""
    err = np.abs(res.along_tool_error_m)
    ang = res.tool_angle_rad
    if res.pad_along_tool_error_m is None:   # no pad: its three fields are None together
        return err, ang, 0, 0
    limit = cfg.max_tool_axis_error_m
    pad_err = np.abs(res.pad_along_tool_error_m)
    with np.errstate(invalid="ignore"):
        beyond = (err > limit) | (ang > cfg.max_tool_angle_rad if ang is not None else False)
        pad_ok = (pad_err <= limit) & (res.pad_tool_angle_rad <= cfg.max_tool_angle_rad)
        cleared = res.hit & beyond & pad_ok
        blocked = res.hit & ~beyond & (pad_err > limit) & (res.pad_off_face_m > limit)
    err = np.where(cleared | blocked, pad_err, err)
    if ang is not None:
        ang = np.where(cleared, res.pad_tool_angle_rad, ang)
    return err, ang, int(cleared.sum()), int(blocked.sum())


def touch_curves(res: TouchResult, max_points: int = 2000) -> dict[str, list[float]]:
    """Both height curves, the tool-axis error and the tool angle along the path (downsampled to
    ``max_points``), for the report."""
    step = max(1, int(np.ceil(len(res.hit) / max_points)))
    sl = slice(None, None, step)

    def listed(x: np.ndarray) -> list[float | None]:
        return [None if not np.isfinite(v) else float(v) for v in x[sl]]

    out = {"path_s_m": res.path_s_m[sl].tolist(),
           "generated_z_m": res.generated_base_m[sl, 2].tolist(),
           "touched_z_m": listed(res.touched_base_m[:, 2]),
           "tool_axis_error_m": listed(res.along_tool_error_m)}
    if res.tool_angle_rad is not None:
        out["tool_angle_rad"] = listed(res.tool_angle_rad)
    return out


def _job_section(config_yaml: str | os.PathLike) -> dict[str, Any] | None:
    """The ``job`` mapping of a run's ``config.yaml``, read as plain YAML (the evaluation does
    not load the run configuration); None when the file is missing or has no readable job."""
    try:
        doc = load_yaml(config_yaml, "config.yaml")
    except CadlessError:
        return None
    job = doc.get("job") if isinstance(doc, dict) else None
    return job if isinstance(job, dict) else None


def edge_area_labels(config_yaml: str | os.PathLike) -> frozenset[str]:
    """The labels of the job's ``edges`` areas in a run's ``config.yaml`` (their segments are
    ``label[k]``): the passes whose tool sits on the bisector of two faces by design.
    ``{"edges"}`` (the default label) when the file is missing or has no readable job."""
    return _edge_labels(_job_section(config_yaml))


def _edge_labels(job: dict[str, Any] | None) -> frozenset[str]:
    areas = ([job.get("area")] + list(job.get("areas") or [])) if job is not None else []
    labels = {str(a.get("label", "edges")) for a in areas if isinstance(a, dict) and a.get("mode") == "edges"}
    return frozenset(labels or {"edges"})


def pad_radius_m(config_yaml: str | os.PathLike, default_m: float) -> float:
    """The pad radius of the run's tool: ``job.tool.radius_mm`` of its ``config.yaml``, else
    ``default_m`` (the default tool's)."""
    return _pad_radius(_job_section(config_yaml), default_m)


def _pad_radius(job: dict[str, Any] | None, default_m: float) -> float:
    tool = job.get("tool") if job is not None else None
    r = tool.get("radius_mm") if isinstance(tool, dict) else None
    if isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and r > 0:
        return float(r) / 1000.0
    return default_m


def evaluate_touch_output(out_dir: str | os.PathLike, truth_stl: str | os.PathLike,
                          cfg: TouchConfig = TouchConfig()) -> tuple[dict[str, Any], dict[str, Any]]:
    """Touch-stop ``OUT/trajectory.json`` on the true surface.

    Returns
    -------
    report : dict
        :func:`touch_report`.
    curves : dict
        :func:`touch_curves`.

    Raises
    ------
    InputError
        If the trajectory or the STL is missing or invalid.
    """
    from cadless.evaluate.distance import load_cad  # start-up: CAD readers, Open3D registration

    traj = read_trajectory(Path(out_dir) / "trajectory.json")
    cad = load_cad(truth_stl)
    if not cad.is_mesh:
        raise InputError(f"{truth_stl}: touch-stop needs a triangle mesh")
    c = traj.contact
    if not c.any():
        raise EmptyRegionError(f"{Path(out_dir) / 'trajectory.json'}: no contact waypoint (force_n > 0)")
    job = _job_section(Path(out_dir) / "config.yaml")
    cfg = dataclasses.replace(cfg, pad_radius_m=_pad_radius(job, cfg.pad_radius_m))
    res = touch_stop(traj.positions_m[c], traj.tool_z[c], cad.vertices, cad.triangles, cfg)
    edges = _edge_labels(job)
    edge = np.array([traj.labels[int(s)].split("[")[0].split("/")[0] in edges for s in traj.segment[c]], bool)
    rep = touch_report(res, cfg, judge_angle=~edge)
    log.info("touch-stop: %d waypoints, |error| mean %.3f mm, max %.3f mm; along tool z mean %.3f mm, max %.3f mm",
             rep["touched"], 1e3 * rep["abs_error_m"]["mean"], 1e3 * rep["abs_error_m"]["max"],
             1e3 * rep["tool_axis_error_m"]["mean"], 1e3 * rep["tool_axis_error_m"]["max"])
    return rep, touch_curves(res)


__all__ = ["TouchConfig", "TouchResult", "edge_area_labels", "evaluate_touch_output", "pad_radius_m", "touch_curves",
           "touch_report", "touch_stop", "touch_verdicts"]
