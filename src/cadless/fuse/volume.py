"""The working volume: where the views converge, so fusion scales with the part, not the room.

A scan of a part is taken by cameras that all look at it. Points that most cameras observe
consistently (inside their image, at the depth they measured) are the working area; the
floor, far walls and the edges of single views are not. The inferred box bounds TSDF
integration and the workpiece crop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cadless.errors import EmptyRegionError
from cadless.geometry import AxisBox, invert_transform, transform_points
from cadless.scan.folder import CameraIntrinsics


@dataclass(frozen=True)
class VolumeConfig:
    """How the working volume is inferred from the views.

    Attributes
    ----------
    stride_px : int
        Sample every ``stride_px``-th pixel of each depth image.
    min_view_fraction : float
        A point belongs to the working area when at least this fraction of the views
        (and at least two, when there are two or more) observe it consistently.
    depth_tolerance_m : float
        A view observes a point when its own depth at the point's pixel agrees within this.
    margin_m : float
        Added on every side of the bounds of the co-observed points.
    percentile : float
        Robust bounds: the ``percentile`` and ``100 - percentile`` of co-observed points.
    max_range_m : float
        Depth beyond this is ignored (background).
    """

    stride_px: int = 8
    min_view_fraction: float = 0.5
    depth_tolerance_m: float = 0.02
    margin_m: float = 0.02
    percentile: float = 0.5
    max_range_m: float = 3.0


def infer_working_volume(cam2base: np.ndarray, camera: CameraIntrinsics,
                         depths: Sequence[np.ndarray], cfg: VolumeConfig = VolumeConfig()) -> AxisBox:
    """Infer the working volume (base frame) from where the views agree.

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
        Camera poses.
    camera : CameraIntrinsics
        Intrinsics of the depth images (pixels) and their depth scale.
    depths : sequence of N (H, W) uint16
        Depth images in scan units (0 = no data).
    cfg : VolumeConfig

    Returns
    -------
    AxisBox
        Axis-aligned box in the base frame, metres.

    Raises
    ------
    EmptyRegionError
        If no point is observed by enough views (the views do not overlap).
    """
    n = len(depths)
    need = 1 if n == 1 else max(2, math.ceil(cfg.min_view_fraction * n))
    s = cfg.stride_px
    v, u = np.mgrid[0:camera.height:s, 0:camera.width:s]
    u = u.ravel().astype(np.float64)
    v = v.ravel().astype(np.float64)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], 1)
    samples = []
    for i in range(n):
        z = depths[i][::s, ::s].ravel() / camera.depth_scale
        ok = (z > 0) & (z < cfg.max_range_m)
        samples.append(transform_points(cam2base[i], rays[ok] * z[ok, None]))
    base2cam = np.stack([invert_transform(c) for c in cam2base])
    kept = []
    for i, pts in enumerate(samples):
        if len(pts) == 0:
            continue
        count = np.zeros(len(pts), np.int32)
        for j in range(n):
            count += _observed(pts, base2cam[j], camera, depths[j], cfg.depth_tolerance_m)
        kept.append(pts[count >= need])
    pts = np.concatenate(kept) if kept else np.zeros((0, 3))
    if len(pts) < 20:
        raise EmptyRegionError(
            f"working volume: no region is observed by {need} of the {n} views (found {len(pts)} "
            "co-observed points); the views do not converge on a part; give the working area "
            "in the job (cell.working_area)")
    lo = np.percentile(pts, cfg.percentile, axis=0) - cfg.margin_m
    hi = np.percentile(pts, 100.0 - cfg.percentile, axis=0) + cfg.margin_m
    return AxisBox(lo, hi)


def _observed(points_base: np.ndarray, base2cam: np.ndarray, camera: CameraIntrinsics,
              depth: np.ndarray, tol_m: float) -> np.ndarray:
    """(N,) bool: the camera sees each point where its depth image says it is."""
    p = transform_points(base2cam, points_base)
    z = p[:, 2]
    front = z > 1e-3
    u = np.full(len(p), -1, np.int64)
    v = np.full(len(p), -1, np.int64)
    u[front] = np.floor(camera.fx * p[front, 0] / z[front] + camera.cx + 0.5).astype(np.int64)
    v[front] = np.floor(camera.fy * p[front, 1] / z[front] + camera.cy + 0.5).astype(np.int64)
    inside = front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    out = np.zeros(len(p), bool)
    d = depth[v[inside], u[inside]] / camera.depth_scale
    out[inside] = (d > 0) & (np.abs(d - z[inside]) < tol_m)
    return out
