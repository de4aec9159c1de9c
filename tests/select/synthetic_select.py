"""Synthetic workpiece surfaces with known faces, normals and colours."""

from __future__ import annotations

import math

import numpy as np

from cadless.surface import PointSet

GREY = (0.74, 0.75, 0.77)


def box_points(size_m=(0.127, 0.099, 0.040), centre_xy=(0.0, -0.47), yaw_rad=0.0, step_m=0.001,
               spot=None, noise_m=0.0, rng=0) -> PointSet:
    """Top and four sides of a box on the table (no bottom), exact outward normals.

    ``spot``: ``(centre_xy_offset, radius_m, rgb01)`` painted on the top.
    """
    sx, sy, sz = size_m
    faces = []
    u = np.arange(-sx / 2, sx / 2 + 1e-9, step_m)
    v = np.arange(-sy / 2, sy / 2 + 1e-9, step_m)
    w = np.arange(step_m, sz + 1e-9, step_m)
    gu, gv = np.meshgrid(u, v, indexing="ij")
    faces.append((np.column_stack([gu.ravel(), gv.ravel(), np.full(gu.size, sz)]), (0, 0, 1)))
    for sign in (-1, 1):
        a, b = np.meshgrid(u, w, indexing="ij")
        faces.append((np.column_stack([a.ravel(), np.full(a.size, sign * sy / 2), b.ravel()]), (0, sign, 0)))
        a, b = np.meshgrid(v, w, indexing="ij")
        faces.append((np.column_stack([np.full(a.size, sign * sx / 2), a.ravel(), b.ravel()]), (sign, 0, 0)))
    pts = np.vstack([f[0] for f in faces])
    nrm = np.vstack([np.tile(f[1], (len(f[0]), 1)) for f in faces]).astype(float)
    col = np.tile(GREY, (len(pts), 1))
    if spot is not None:
        (ox, oy), r, rgb = spot
        painted = (nrm[:, 2] > 0.5) & ((pts[:, 0] - ox) ** 2 + (pts[:, 1] - oy) ** 2 <= r * r)
        col[painted] = rgb
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    pts = pts @ rot.T + [centre_xy[0], centre_xy[1], 0.0]
    nrm = nrm @ rot.T
    if noise_m:
        pts = pts + np.random.default_rng(rng).normal(0, noise_m, pts.shape)
    return PointSet(pts, nrm, col)
