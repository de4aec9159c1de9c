"""Trajectory accuracy by touch-stop, as the papers measured it.

For every contact waypoint the tool starts a little above it (against tool z) and moves
along tool z until it meets the true surface, where it stops (UR ``tool_contact``). The
touched point is exact here: a ray cast along tool z on the true mesh. The papers'
figure is the *height* error: generated minus touched height (base z), per waypoint,
and its min/mean/max of the absolute value; both height curves along the path are kept
for the plot.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import EmptyRegionError, InputError
from cadless.geometry import check_points, check_positive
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
    """

    start_offset_m: float = 0.02
    max_travel_m: float = 0.06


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
    """

    index: np.ndarray
    generated_base_m: np.ndarray
    touched_base_m: np.ndarray
    hit: np.ndarray
    height_error_m: np.ndarray
    along_tool_error_m: np.ndarray
    path_s_m: np.ndarray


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
    rays = np.hstack([start - centre, z]).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t_hit) & (t_hit <= cfg.max_travel_m)
    # The scene is float32 around the mesh centre: hit distances are good to ~1e-8 m.
    touched = np.where(hit[:, None], start + np.where(hit, t_hit, 0.0)[:, None] * z, np.nan)
    height_error = np.where(hit, p[:, 2] - touched[:, 2], np.nan)
    along = np.where(hit, t_hit - cfg.start_offset_m, np.nan)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))] if len(p) else np.zeros(0)
    return TouchResult(np.arange(len(p)), p, touched, hit, height_error, along, s)


def touch_report(res: TouchResult) -> dict[str, Any]:
    """JSON-ready summary: ``abs_error_m`` min/mean/max/p95, ``signed_error_m`` mean/std, misses.

    Raises
    ------
    EmptyRegionError
        If no waypoint touched the true surface.
    """
    e = res.height_error_m[res.hit]
    if len(e) == 0:
        raise EmptyRegionError(f"touch-stop: none of the {len(res.hit)} contact waypoints met the true surface")
    a = np.abs(e)
    return {"units": "m", "waypoints": int(len(res.hit)), "touched": int(res.hit.sum()),
            "missed": int((~res.hit).sum()),
            "abs_error_m": {"min": float(a.min()), "mean": float(a.mean()), "max": float(a.max()),
                            "p95": float(np.percentile(a, 95))},
            "signed_error_m": {"mean": float(e.mean()), "std": float(e.std())},
            "generated_mean_height_m": float(res.generated_base_m[res.hit, 2].mean()),
            "touched_mean_height_m": float(res.touched_base_m[res.hit, 2].mean()),
            "definition": "generated minus touched height (base z), touch along tool z"}


def touch_curves(res: TouchResult, max_points: int = 2000) -> dict[str, list[float]]:
    """Both height curves along the path (downsampled to ``max_points``), for the report."""
    step = max(1, int(np.ceil(len(res.hit) / max_points)))
    sl = slice(None, None, step)
    return {"path_s_m": res.path_s_m[sl].tolist(),
            "generated_z_m": res.generated_base_m[sl, 2].tolist(),
            "touched_z_m": [None if not np.isfinite(x) else float(x) for x in res.touched_base_m[sl, 2]]}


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
    res = touch_stop(traj.positions_m[c], traj.tool_z[c], cad.vertices, cad.triangles, cfg)
    rep = touch_report(res)
    log.info("touch-stop: %d waypoints, |error| mean %.3f mm, max %.3f mm", rep["touched"],
             1e3 * rep["abs_error_m"]["mean"], 1e3 * rep["abs_error_m"]["max"])
    return rep, touch_curves(res)


__all__ = ["TouchConfig", "TouchResult", "evaluate_touch_output", "touch_curves", "touch_report", "touch_stop"]
