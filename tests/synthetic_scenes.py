"""Exact synthetic geometry for tests (a uniquely named module, importable from any test)."""

from __future__ import annotations

import math

import numpy as np

from cadless.scan.folder import CameraIntrinsics
from cadless.surface import PointSet


def plane_depth(camera: CameraIntrinsics, cam2base: np.ndarray, height_m: float = 0.0) -> np.ndarray:
    """Exact depth (metres, along optical z) of the plane z = height_m seen by the camera."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    r = rays @ cam2base[:3, :3].T                      # ray directions in base, per unit optical z
    o = cam2base[:3, 3]
    t = (height_m - o[2]) / r[..., 2]
    return np.where(t > 0, t, 0.0)



# Workpiece point sets with exact normals (selection and tool-path tests).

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



def cylinder_top_points(radius_m=0.1, length_m=0.12, width_m=0.08, height_m=0.06, centre_xy=(0.0, -0.47),
                        step_m=0.001) -> PointSet:
    """A cylindrical crown (axis along y): z = height - R + sqrt(R^2 - x^2), exact normals."""
    x = np.arange(-length_m / 2, length_m / 2 + 1e-9, step_m)
    y = np.arange(-width_m / 2, width_m / 2 + 1e-9, step_m)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    zc = height_m - radius_m
    gz = zc + np.sqrt(radius_m ** 2 - gx ** 2)
    pts = np.column_stack([gx.ravel() + centre_xy[0], gy.ravel() + centre_xy[1], gz.ravel()])
    nrm = np.column_stack([gx.ravel(), np.zeros(gx.size), gz.ravel() - zc]) / radius_m
    return PointSet(pts, nrm, np.tile(GREY, (len(pts), 1)))


# A force-controlled zigzag on a horizontal plate (execution and report tests).

#: A straight 150 mm tool along the flange z axis (a 3D-printed probe like the papers').
PROBE_TCP2FLANGE = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.150], [0, 0, 0, 1.0]])


def zigzag_trajectory(center_m, size_m=(0.060, 0.040), stepover_m=0.005, spacing_m=0.002, speed_m_s=0.020,
                      force_n=10.0, height_noise_m=0.0, approach_m=0.010, tcp2flange=PROBE_TCP2FLANGE, rng=None,
                      segment=0):
    """A zigzag on the plane z = center_m[2], tool z pointing down: approach, contact rows, retract.

    ``height_noise_m`` adds Gaussian noise to each contact waypoint's z (a reconstruction
    error); approach and retract lie ``approach_m`` above the first and last contact.
    """
    from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

    gen = np.random.default_rng(rng)
    c = np.asarray(center_m, dtype=np.float64)
    nx = max(2, int(round(size_m[0] / spacing_m)) + 1)
    ny = max(1, int(round(size_m[1] / stepover_m)) + 1)
    xs = np.linspace(-size_m[0] / 2, size_m[0] / 2, nx)
    rows = [np.column_stack([xs if j % 2 == 0 else xs[::-1], np.full(nx, -size_m[1] / 2 + j * stepover_m)])
            for j in range(ny)]
    xy = np.vstack(rows) + c[:2]
    z = c[2] + gen.normal(0.0, height_noise_m, len(xy)) if height_noise_m > 0 else np.full(len(xy), c[2])
    contact = np.column_stack([xy, z])
    p = np.vstack([contact[0] + [0, 0, approach_m], contact, contact[-1] + [0, 0, approach_m]])
    n = len(p)
    rot = np.tile(np.diag([1.0, -1.0, -1.0]), (n, 1, 1))   # tool z = -base z (down), tool x = base x
    force = np.r_[0.0, np.full(len(contact), force_n), 0.0]
    speed = np.r_[min(speed_m_s, 0.010), np.full(len(contact), speed_m_s), min(speed_m_s, 0.010)]
    kind = np.r_[APPROACH, np.full(len(contact), CONTACT), RETRACT]
    return Trajectory(p, rot, speed, force, kind, np.full(n, segment), tcp2flange)
