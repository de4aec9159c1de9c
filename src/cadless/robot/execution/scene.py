"""The reconstructed cell as MuJoCo collision geometry: what the simulated execution must not hit.

The scene is the one the planner's collision check uses (:func:`cadless.robot.cellmodel.cell_model`,
from the run's ``workpiece.ply``, ``model.ply``, table plane and the scan's hand-eye
calibration): the workpiece and the rest of the fused scene as two height maps (2-6 mm
cells: the collision cost of a MuJoCo height field grows with the cells under a geom), the
table as a plane, the job's keep-out boxes as boxes; the tool as the job's ``tool:``
cylinder, the camera as its housing on ``cam2flange``. A height map is exact for a part
resting on the table without overhangs, and fills an overhang down to the table (the safe
side). MuJoCo's own collision measures the robot against it (:mod:`.collisions`); the
planner's sphere model is independent of it, so the two checks cross-check each other.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadless.errors import CadlessError, InputError
from cadless.geometry import check_transform
from cadless.jsonio import read_json
from cadless.robot.cellmodel import PART, OTHER, HeightMap, ToolGeometry, cell_model

log = logging.getLogger(__name__)

#: How far below the table (or the lowest seen point) a height map's empty cells lie, metres:
#: a tool up to this deep in the table touches the table, not the workpiece's map.
FLOOR_BELOW_M = 0.02


@dataclass(frozen=True, eq=False)
class SceneGrid:
    """A height map ready for a MuJoCo height field, base frame.

    Attributes
    ----------
    heights : (rows, cols) float64, metres, base z
        Finite everywhere (empty cells at ``floor_m``); ``heights[r, c]`` at
        ``origin_m + cell_m * (c, r)``.
    origin_m : (2,) float64, metres
    cell_m : float, metres
    floor_m : float, metres
        Lowest height (the height field's zero elevation).
    """

    heights: np.ndarray
    origin_m: np.ndarray
    cell_m: float
    floor_m: float

    @property
    def elevation_m(self) -> float:
        """Height range above the floor, metres (at least 0.1 mm: MuJoCo needs a positive size)."""
        return max(float(self.heights.max() - self.floor_m), 1e-4)

    def normalized(self) -> np.ndarray:
        """(rows * cols,) float64 in 0..1: MuJoCo's ``hfield_data``."""
        return np.clip((self.heights - self.floor_m) / self.elevation_m, 0.0, 1.0).ravel()


def grid_of(hm: HeightMap, floor_m: float) -> SceneGrid | None:
    """The :class:`SceneGrid` of a height map (None if nothing was seen above the floor)."""
    seen = np.isfinite(hm.heights_m) & (hm.heights_m > floor_m)
    if not seen.any():
        return None
    return SceneGrid(np.where(seen, hm.heights_m, floor_m), np.asarray(hm.origin_m, float), float(hm.cell_m),
                     float(floor_m))


@dataclass(frozen=True, eq=False)
class ExecutionScene:
    """The collision geometry of the simulated execution (base frame, metres).

    Attributes
    ----------
    part : SceneGrid or None
        The workpiece (the tool may touch it during a contact pass).
    other : SceneGrid or None
        Everything else the scan saw above the table.
    table_plane : (4,) float64 or None
        ``n . p + d = 0``, unit normal up; below is solid.
    keepout_boxes_m : (K, 2, 3) float64
        Axis-aligned boxes (min corner, max corner).
    tool : ToolGeometry
    cam2flange : (4, 4) float64 or None
        The camera housing's placement; None: no camera on the flange.
    """

    part: SceneGrid | None
    other: SceneGrid | None
    table_plane: np.ndarray | None
    keepout_boxes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    tool: ToolGeometry = ToolGeometry()
    cam2flange: np.ndarray | None = None

    def describe(self) -> dict:
        """A summary for ``metrics.json`` (cells, sizes, what is present)."""
        out: dict = {"table": self.table_plane is not None, "keepout_boxes": len(self.keepout_boxes_m),
                     "camera": self.cam2flange is not None,
                     "tool": {"radius_m": self.tool.radius_m, "length_m": self.tool.length_m,
                              "pad_m": self.tool.pad_m}}
        for name, g in (("workpiece", self.part), ("other", self.other)):
            out[name] = None if g is None else {"cell_m": round(g.cell_m, 5), "cells": list(g.heights.shape),
                                                "top_m": round(float(g.heights.max()), 5)}
        return out


def execution_scene(workpiece_points_m: np.ndarray, tcp2flange: np.ndarray, *,
                    scene_points_m: np.ndarray | None = None, table_plane: np.ndarray | None = None,
                    cam2flange: np.ndarray | None = None, tool: ToolGeometry = ToolGeometry(),
                    keepout_boxes_m: np.ndarray | None = None) -> ExecutionScene:
    """The :class:`ExecutionScene` of a reconstructed cell (the height maps of :func:`cell_model`).

    Parameters are those of :func:`cadless.robot.cellmodel.cell_model` (base frame, metres).

    Raises
    ------
    InputError
        If the workpiece is empty or an argument has the wrong shape.
    """
    cell = cell_model(workpiece_points_m, tcp2flange, scene_points_m=scene_points_m, table_plane=table_plane,
                      cam2flange=cam2flange, tool=tool, keepout_boxes_m=keepout_boxes_m)
    plane = cell.table_plane
    if plane is not None:
        hm = cell.maps[PART]
        centre = hm.origin_m + 0.5 * hm.cell_m * np.array(hm.heights_m.shape[::-1])
        floor = float(-(plane[3] + plane[:2] @ centre) / plane[2]) - FLOOR_BELOW_M
    else:
        seen = [m.heights_m[np.isfinite(m.heights_m)] for m in cell.maps]
        floor = float(min(s.min() for s in seen if len(s))) - FLOOR_BELOW_M
    return ExecutionScene(grid_of(cell.maps[PART], floor), grid_of(cell.maps[OTHER], floor), plane,
                          cell.keepout_boxes_m, tool.check(), None if cam2flange is None else
                          check_transform(cam2flange, "cam2flange"))


def scene_from_run(out_dir: str | os.PathLike, tcp2flange: np.ndarray, tool: ToolGeometry = ToolGeometry(),
                   keepout_boxes_m: np.ndarray | None = None) -> ExecutionScene | None:
    """The scene of a run folder: ``workpiece.ply``, ``model.ply``, ``metrics.json``'s
    ``table_plane`` and the scan's ``cam2flange`` (``metrics.json`` ``scan``/scan.json).

    Returns None when the folder has no ``workpiece.ply`` (nothing to collide with); a
    missing ``model.ply``, table or scan leaves that part out (logged).

    Raises
    ------
    InputError
        If ``workpiece.ply`` or ``metrics.json`` ``table_plane`` is unreadable.
    """
    from cadless import o3d_adapter  # start-up: Open3D's PLY reader

    out = Path(out_dir)
    if not (out / "workpiece.ply").is_file():
        return None
    wp = o3d_adapter.read_points(out / "workpiece.ply").points_m
    scene_pts = o3d_adapter.read_points(out / "model.ply").points_m if (out / "model.ply").is_file() else None
    metrics = read_json(out / "metrics.json", "metrics.json") if (out / "metrics.json").is_file() else {}
    plane = _table_plane(metrics, out / "metrics.json")
    cam2flange = _cam2flange(metrics)
    if scene_pts is None or plane is None or cam2flange is None:
        log.info("execution scene of %s: %s", out, ", ".join(
            f"no {what}" for what, v in (("model.ply", scene_pts), ("table plane", plane), ("camera", cam2flange))
            if v is None))
    return execution_scene(wp, tcp2flange, scene_points_m=scene_pts, table_plane=plane, cam2flange=cam2flange,
                           tool=tool, keepout_boxes_m=keepout_boxes_m)


def _table_plane(metrics: dict, path: Path) -> np.ndarray | None:
    t = metrics.get("table_plane") if isinstance(metrics, dict) else None
    if not isinstance(t, dict):
        return None
    try:
        plane = np.r_[np.asarray(t["normal"], float).reshape(3), float(t["offset_m"])]
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path} table_plane: expected normal (3 numbers) and offset_m") from None
    if not (np.all(np.isfinite(plane)) and np.linalg.norm(plane[:3]) > 0):
        raise InputError(f"{path} table_plane: not finite")
    return plane


def _cam2flange(metrics: dict) -> np.ndarray | None:
    scan = metrics.get("scan") if isinstance(metrics, dict) else None
    if not scan or not (Path(str(scan)) / "scan.json").is_file():
        return None
    scan_json = Path(str(scan)) / "scan.json"
    try:
        return check_transform(read_json(scan_json, "scan.json").get("cam2flange"), "cam2flange")
    except (CadlessError, AttributeError):
        return None   # the scan moved or changed: no camera
