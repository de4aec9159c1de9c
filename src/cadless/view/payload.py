"""What the browser viewer receives: meshes, points, boxes and tool paths as compact JSON.

Arrays travel as base64 of little-endian typed arrays (``{"dtype": "f4", "shape": [N, 3],
"b64": ...}``), decoded in the page into ``Float32Array`` / ``Uint8Array`` / ``Uint32Array``
without parsing numbers one by one. Positions are in millimetres (base frame), the unit
the page shows to the user; everything else keeps its SI unit in its name.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np

from cadless.surface import Mesh, PointSet
from cadless.trajectory import Trajectory

MM_PER_M = 1000.0


def array(a: np.ndarray, dtype: str) -> dict[str, Any]:
    """A typed array for the page: ``dtype`` one of ``f4``, ``u1``, ``u4``, ``i1``."""
    v = np.ascontiguousarray(np.asarray(a), dtype=np.dtype(dtype).newbyteorder("<"))
    return {"dtype": dtype, "shape": list(v.shape), "b64": base64.b64encode(v.tobytes()).decode("ascii")}


def _rgb8(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(colors) * 255.0), 0, 255).astype(np.uint8)


def mesh(m: Mesh) -> dict[str, Any]:
    """A triangle mesh: vertices (mm), triangles, RGB (0..255), normals (x127)."""
    return {"vertices_mm": array(m.vertices_m * MM_PER_M, "f4"), "triangles": array(m.triangles, "u4"),
            "rgb": array(_rgb8(m.colors), "u1"),
            "normals": array(np.clip(np.round(m.normals * 127.0), -127, 127), "i1")}


def points(p: PointSet, max_points: int | None = None, rng: Any = 0) -> dict[str, Any]:
    """Points (mm) with RGB; evenly subsampled to ``max_points`` when given."""
    idx = np.arange(len(p))
    if max_points is not None and len(p) > max_points:
        idx = np.sort(np.random.default_rng(rng).choice(len(p), max_points, replace=False))
    return {"points_mm": array(p.points_m[idx] * MM_PER_M, "f4"), "rgb": array(_rgb8(p.colors[idx]), "u1")}


def box(min_m: Any, max_m: Any) -> dict[str, Any]:
    return {"min_mm": [round(float(v) * MM_PER_M, 3) for v in min_m],
            "max_mm": [round(float(v) * MM_PER_M, 3) for v in max_m]}


def trajectory(traj: Trajectory) -> dict[str, Any]:
    """A :class:`~cadless.trajectory.Trajectory`: every waypoint in order.

    ``kind`` 0 contact, 1 approach, 2 retract (:mod:`cadless.trajectory`); the moves
    between waypoints of different segments are free travel.
    """
    return {"positions_mm": array(traj.positions_m * MM_PER_M, "f4"),
            "speed_mm_s": array(traj.speed_m_s * MM_PER_M, "f4"), "force_n": array(traj.force_n, "f4"),
            "kind": array(traj.kind, "u1"), "segment": array(traj.segment, "u4"), "labels": list(traj.labels)}


def polylines(lines: list[np.ndarray]) -> list[dict[str, Any]]:
    return [array(np.asarray(line) * MM_PER_M, "f4") for line in lines]
