"""How well each point of the reconstructed workpiece was seen: by how many views, at what angle.

A workpiece point counts as seen by a view when it lies in the view's image and depth
range, the view's own depth at its pixel agrees with it (within the same margin as the
space grid, :mod:`cadless.gaps.space`), and its outward normal faces the camera at no
more than the sensor's largest incidence (75 deg for the D415: beyond it the stereo
match fails). Two kinds of weak surface follow:

``single_view``
    seen by exactly one view: the TSDF holds one measurement there, nothing checked the
    pose or the depth of that view against another.
``grazing``
    every view saw it at more than ``grazing_deg`` (60 deg) incidence: a pixel's
    footprint on the surface grows as ``1 / cos(incidence)``, twice its frontal size at
    60 deg, which at 0.5 m on a D415 (0.6 mm per pixel frontally) already matches the
    1.3 mm TSDF voxel; beyond it the surface is sampled more coarsely than it is fused.

Each point also carries the share of surface area it stands for (its mesh vertex area),
so that totals are in square metres.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from cadless.geometry import invert_transform

#: Largest incidence at which a view is taken to see a surface, degrees (the D415's limit,
#: as the simulator models it).
MAX_INCIDENCE_DEG = 75.0
#: A surface seen only beyond this incidence is ``grazing``, degrees.
GRAZING_DEG = 60.0


@dataclass(frozen=True, eq=False)
class SurfaceViews:
    """Per workpiece point: which views saw it and how squarely.

    Attributes
    ----------
    seen_by : (N, F) bool
        Point ``i`` seen by frame ``j`` (in the order of the frames given).
    best_incidence_rad : (N,) float64
        Smallest incidence over the views that saw the point (pi/2 when none did).
    area_m2 : (N,) float64
        Surface each point stands for.
    """

    seen_by: np.ndarray
    best_incidence_rad: np.ndarray
    area_m2: np.ndarray

    @property
    def views(self) -> np.ndarray:
        """(N,) int: number of views that saw each point."""
        return self.seen_by.sum(axis=1)

    def seen_in(self, frames: np.ndarray | slice) -> np.ndarray:
        """(N,) bool: points seen by at least one of ``frames``."""
        return self.seen_by[:, frames].any(axis=1)

    def single_view(self) -> np.ndarray:
        return self.views == 1

    def grazing(self, grazing_deg: float = GRAZING_DEG) -> np.ndarray:
        return (self.views >= 1) & (self.best_incidence_rad > math.radians(grazing_deg))


def vertex_areas_m2(vertices_m: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) float64: a third of the area of every triangle around each vertex."""
    v = np.asarray(vertices_m, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    area = np.zeros(len(v))
    if len(t):
        tri = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
        for k in range(3):
            np.add.at(area, t[:, k], tri / 3.0)
    return area


def observe_surface(points_m: np.ndarray, normals: np.ndarray, area_m2: np.ndarray,
                    depths: Sequence[np.ndarray], cam2base: np.ndarray, camera: object, depth_scale: float,
                    tolerance_m: float, max_incidence_deg: float = MAX_INCIDENCE_DEG) -> SurfaceViews:
    """Which views saw each workpiece point (see the module docstring).

    Parameters
    ----------
    points_m : (N, 3) float64, metres, base frame
    normals : (N, 3) float64, unit, outward
    area_m2 : (N,) float64
    depths : sequence of (H, W) uint16, depth units, 0 = no data
    cam2base : (F, 4, 4) float64
    camera : CameraIntrinsics
    depth_scale : float
        Depth units per metre.
    tolerance_m : float
        Largest disagreement between a point's depth and the view's measured depth.
    max_incidence_deg : float

    Returns
    -------
    SurfaceViews
    """
    p = np.asarray(points_m, dtype=np.float32)
    n = np.asarray(normals, dtype=np.float32)
    cos_max = math.cos(math.radians(max_incidence_deg))
    poses = np.asarray(cam2base, dtype=np.float64).reshape(-1, 4, 4)
    seen = np.zeros((len(p), len(poses)), dtype=bool)
    best = np.full(len(p), -1.0, dtype=np.float32)

    def one(j: int) -> tuple[np.ndarray, np.ndarray]:
        return _seen_by_view(p, n, np.asarray(depths[j]), poses[j], camera, depth_scale, tolerance_m, cos_max)

    with ThreadPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1, len(poses))),
                            thread_name_prefix="cadless-observe") as pool:
        for j, (idx, cos_inc) in enumerate(pool.map(one, range(len(poses)))):
            seen[idx, j] = True
            best[idx] = np.maximum(best[idx], cos_inc)
    best_inc = np.where(best >= 0, np.arccos(np.clip(best.astype(np.float64), -1.0, 1.0)), 0.5 * math.pi)
    return SurfaceViews(seen, best_inc, np.asarray(area_m2, dtype=np.float64))


def _seen_by_view(p: np.ndarray, n: np.ndarray, depth: np.ndarray, cam2base: np.ndarray, camera: object,
                  depth_scale: float, tolerance_m: float, cos_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the points (N, 3) float32 one view saw, and the cosine of their incidence."""
    b2c = invert_transform(cam2base).astype(np.float32)
    z = p @ b2c[2, :3] + b2c[2, 3]
    idx = np.flatnonzero(z > np.float32(1e-3))
    pc, z = p[idx] @ b2c[:2, :3].T + b2c[:2, 3], z[idx]
    u = np.rint(np.float32(camera.fx) * pc[:, 0] / z + np.float32(camera.cx)).astype(np.int64)
    v = np.rint(np.float32(camera.fy) * pc[:, 1] / z + np.float32(camera.cy)).astype(np.int64)
    ok = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    idx, u, v, z = idx[ok], u[ok], v[ok], z[ok]
    d = depth.reshape(-1)[v * depth.shape[1] + u].astype(np.float32) * np.float32(1.0 / depth_scale)
    ok = (d > 0) & (np.abs(d - z) <= np.float32(tolerance_m))
    idx = idx[ok]
    ray = cam2base[:3, 3].astype(np.float32) - p[idx]
    cos_inc = np.einsum("ij,ij->i", n[idx], ray) / np.maximum(np.linalg.norm(ray, axis=1), np.float32(1e-12))
    keep = cos_inc >= np.float32(cos_max)
    return idx[keep], cos_inc[keep]
