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
from typing import Any

import numpy as np

from cadless.errors import EmptyRegionError, PlaneNotFoundError
from cadless.geometry import AxisBox, invert_transform, transform_points
from cadless.camera import CameraIntrinsics, pixel_rays
from cadless.segment.filters import cluster_labels
from cadless.segment.table import Plane, PlaneConfig, fit_table_plane


@dataclass(frozen=True)
class VolumeConfig:
    """How the working volume is inferred from the views.

    Attributes
    ----------
    stride_px : int or None
        Sample every ``stride_px``-th pixel of each depth image. None: the image width /
        160 (8 at 1280x720): the same grid of samples over the field of view at any
        resolution, so that a part covering a tenth of the image gets as many samples in a
        128-pixel image as in a 1280-pixel one.
    min_view_fraction : float
        A point is co-observed when at least this fraction of the views (and at least two,
        when there are two or more) see it where their own depth says it is.
    depth_tolerance_m : float
        A view observes a point when its own depth at the point's pixel agrees within this.
    range_factor : float
        Distance filter: a view's samples farther than ``range_factor`` times that view's
        distance to the convergence point (where the optical axes meet) are background:
        the floor, far walls and the table's far edge.
    max_range_m : float
        Depth beyond this is ignored.
    object_min_height_m : float
        Co-observed points this far above the table plane are candidate workpiece.
    object_cell_m : float
        Grid cell of the clustering that separates objects on the table.
    margin_m : float
        Added around the workpiece's bounds in x and y (table kept around the part for the
        plane fit) and above it; below, the volume reaches ``margin_m`` under the table.
    percentile : float
        Robust bounds: the ``percentile`` and ``100 - percentile`` of the points.
    """

    stride_px: int | None = None
    min_view_fraction: float = 0.5
    depth_tolerance_m: float = 0.02
    range_factor: float = 1.5
    max_range_m: float = 3.0
    object_min_height_m: float = 0.006
    object_cell_m: float = 0.01
    margin_m: float = 0.03
    percentile: float = 0.2


@dataclass(frozen=True, eq=False)
class WorkingVolume:
    """Result of :func:`infer_working_volume`.

    Attributes
    ----------
    box : AxisBox
        The working volume, base frame.
    center_m : (3,) float64
        Where the optical axes converge, base frame.
    method : str
        ``"object"`` (bounds of what stands on the table near the convergence point, plus
        margin) or ``"co-observed"`` (bounds of everything most views see, when no table
        or nothing on it was found in the samples).
    table : Plane or None
        The table plane fitted to the co-observed samples (None if none was found).
    table_share : float
        Share of the co-observed samples on that plane (0 without one).
    view_incidence_deg : float or None
        Median angle between the views' optical axes and the table's downward normal:
        near 0 looking straight down at it, near 90 looking along it.
    """

    box: AxisBox
    center_m: np.ndarray
    method: str
    table: Any = None
    table_share: float = 0.0
    view_incidence_deg: float | None = None


def infer_working_volume(cam2base: np.ndarray, camera: CameraIntrinsics,
                         depths: Sequence[np.ndarray], cfg: VolumeConfig = VolumeConfig(),
                         rng: np.random.Generator | int | None = 0) -> WorkingVolume:
    """Infer the working volume (base frame) from where the views converge and agree.

    1. The convergence point: nearest to all optical axes.
    2. Depth samples nearer than ``range_factor`` x each view's distance to it, kept when
       at least half the views observe them consistently (co-observed).
    3. A RANSAC plane on the co-observed samples is the table; co-observed samples above it,
       clustered, and the cluster that best combines size and nearness to the convergence
       point is the workpiece. Its bounds plus a margin are the volume.

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
        Camera poses.
    camera : CameraIntrinsics
        Intrinsics of the depth images (pixels) and their depth scale.
    depths : sequence of N (H, W) uint16
        Depth images in scan units (0 = no data).
    cfg : VolumeConfig
    rng : Generator, int or None
        For the RANSAC plane.

    Returns
    -------
    WorkingVolume

    Raises
    ------
    EmptyRegionError
        If no point is observed by enough views (the views do not converge).
    """
    center = convergence_point(cam2base, camera, depths)
    pts = _co_observed_points(cam2base, camera, depths, center, cfg)
    observed = _bounds(pts, cfg.percentile, cfg.margin_m)
    try:
        viewpoints = cam2base[:, :3, 3]
        rough = PlaneConfig(distance_m=0.004, iterations=300, score_samples=2000, min_inlier_fraction=0.1)
        table = fit_table_plane(pts, rough, rng, viewpoints)
    except PlaneNotFoundError:
        return WorkingVolume(observed, center, "co-observed")
    share = table.inliers / len(pts)
    incidence = float(np.median(np.degrees(np.arccos(np.clip(-(cam2base[:, :3, 2] @ table.normal), -1.0, 1.0)))))
    h = table.height(pts)
    above = pts[h > cfg.object_min_height_m]
    if len(above) < 20:
        return WorkingVolume(observed, center, "co-observed", table, share, incidence)
    return WorkingVolume(_object_box(above, center, table, cfg), center, "object", table, share, incidence)


def _co_observed_points(cam2base: np.ndarray, camera: CameraIntrinsics, depths: Sequence[np.ndarray],
                        center: np.ndarray, cfg: VolumeConfig) -> np.ndarray:
    """(M, 3) base frame: depth samples near the views' convergence point that enough views
    observe consistently (steps 1-2 of :func:`infer_working_volume`)."""
    n = len(depths)
    need = 1 if n == 1 else max(2, math.ceil(cfg.min_view_fraction * n))
    s = cfg.stride_px or max(1, round(camera.width / 160))
    v, u = np.mgrid[0:camera.height:s, 0:camera.width:s]
    u = u.ravel().astype(np.float64)
    v = v.ravel().astype(np.float64)
    rays = pixel_rays(camera, u, v)
    dist = np.linalg.norm(cam2base[:, :3, 3] - center, axis=1)
    ray_len = np.linalg.norm(rays, axis=1)
    base2cam = np.stack([invert_transform(c) for c in cam2base])
    kept = []
    for i in range(n):
        z = depths[i][::s, ::s].ravel() / camera.depth_scale
        ok = (z > 0) & (z < cfg.max_range_m) & (z * ray_len < cfg.range_factor * dist[i])
        pts = transform_points(cam2base[i], rays[ok] * z[ok, None])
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
    return pts


def _object_box(above: np.ndarray, center: np.ndarray, table: Plane, cfg: VolumeConfig) -> AxisBox:
    """The bounds, plus the margin and down to the table, of the cluster above the table
    that best combines size and nearness to the convergence point."""
    labels = cluster_labels(above, cfg.object_cell_m)
    best, best_score = 0, -1.0
    for k in range(min(int(labels.max()) + 1, 20)):
        cl = above[labels == k]
        d_xy = float(np.linalg.norm(np.median(cl, 0)[:2] - center[:2]))
        score = len(cl) / (1.0 + d_xy / 0.05)
        if score > best_score:
            best, best_score = k, score
    obj = above[labels == best]
    lo = np.percentile(obj, cfg.percentile, axis=0)
    hi = np.percentile(obj, 100.0 - cfg.percentile, axis=0)
    lo[:2] -= cfg.margin_m
    hi += cfg.margin_m
    # Down to below the table under the object's footprint (the table plane may be tilted).
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    nz = table.normal[2] if abs(table.normal[2]) > 1e-6 else 1e-6
    table_z = -(corners @ table.normal[:2] + table.offset_m) / nz
    lo[2] = min(lo[2], float(table_z.min())) - cfg.margin_m
    return AxisBox(lo, hi)


def _bounds(pts: np.ndarray, percentile: float, margin_m: float) -> AxisBox:
    lo = np.percentile(pts, percentile, axis=0) - margin_m
    hi = np.percentile(pts, 100.0 - percentile, axis=0) + margin_m
    return AxisBox(lo, hi)


def convergence_point(cam2base: np.ndarray, camera: CameraIntrinsics,
                      depths: Sequence[np.ndarray]) -> np.ndarray:
    """Where the views converge: the point nearest to all optical axes (least squares).

    With one view, or axes too close to parallel to intersect, the median depth seen in
    the central tenth of the images along each axis is used instead.

    Returns
    -------
    (3,) float64, metres, base frame
    """
    origins = cam2base[:, :3, 3]
    axes = cam2base[:, :3, 2]
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(origins, axes):
        m = np.eye(3) - np.outer(d, d)
        a += m
        b += m @ o
    w = np.linalg.eigvalsh(a)
    if len(origins) >= 2 and w[0] > 0.02 * len(origins):
        return np.linalg.solve(a, b)
    pts = []
    h, wd = camera.height, camera.width
    for o, d, dep in zip(origins, axes, depths):
        c = dep[int(h * 0.45):int(h * 0.55), int(wd * 0.45):int(wd * 0.55)]
        c = c[c > 0]
        if len(c):
            pts.append(o + d * float(np.median(c)) / camera.depth_scale)
    if not pts:
        raise EmptyRegionError("working volume: no view has depth at its image centre and the "
                               "optical axes do not intersect; give cell.working_area in the job")
    return np.median(np.array(pts), axis=0)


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
