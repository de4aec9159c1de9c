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


def cylinder_side_points(radius_m=0.035, length_m=0.16, half_angle_deg=60.0, centre_xy=(0.0, -0.47), step_m=0.001,
                         noise_m=0.0, rng=0) -> PointSet:
    """The side of a cylinder lying on the table (axis along x), within +-half_angle of its top.

    Sampled every ``step_m`` along the axis and around it (uniform on the surface); exact
    outward normals; the axis is ``radius_m`` above the table.
    """
    x = np.arange(-length_m / 2, length_m / 2 + 1e-9, step_m)
    a = math.radians(half_angle_deg)
    phi = np.arange(-a, a + 1e-9, step_m / radius_m)
    gx, gp = (g.ravel() for g in np.meshgrid(x, phi, indexing="ij"))
    nrm = np.column_stack([np.zeros(gx.size), np.sin(gp), np.cos(gp)])
    pts = np.column_stack([gx + centre_xy[0], centre_xy[1] + radius_m * nrm[:, 1], radius_m * (1 + nrm[:, 2])])
    if noise_m:
        pts = pts + np.random.default_rng(rng).normal(0, noise_m, pts.shape)
    return PointSet(pts, nrm, np.tile(GREY, (len(pts), 1)))


def roof_points(flat_m=0.040, slope_m=0.030, slope_deg=60.0, length_m=0.10, height_m=0.06, centre_xy=(0.0, -0.47),
                step_m=0.001, noise_m=0.0, rng=0) -> tuple[PointSet, np.ndarray]:
    """A flat top ``flat_m`` wide (across y) and a ``slope_deg`` chamfer ``slope_m`` long below its +y edge.

    Returns the points (exact normals) and each point's distance across the faces, measured
    on the surface from the flat top's centre line (metres): the true surface coordinate.
    """
    x = np.arange(-length_m / 2, length_m / 2 + 1e-9, step_m)
    s = np.arange(-flat_m / 2, flat_m / 2 + slope_m + 1e-9, step_m)
    gx, gs = (g.ravel() for g in np.meshgrid(x, s, indexing="ij"))
    a = math.radians(slope_deg)
    on = gs > flat_m / 2
    y = np.where(on, flat_m / 2 + (gs - flat_m / 2) * math.cos(a), gs)
    z = np.where(on, height_m - (gs - flat_m / 2) * math.sin(a), height_m)
    nrm = np.where(on[:, None], [0.0, math.sin(a), math.cos(a)], [0.0, 0.0, 1.0])
    pts = np.column_stack([gx + centre_xy[0], y + centre_xy[1], z])
    if noise_m:
        pts = pts + np.random.default_rng(rng).normal(0, noise_m, pts.shape)
    return PointSet(pts, nrm, np.tile(GREY, (len(pts), 1))), gs


def dome_points(radius_m=0.077, height_m=0.045, centre_xy=(0.0, -0.47), step_m=0.001) -> PointSet:
    """A spherical cap (the ``sphere_cap`` part's top: 140 mm across, 45 mm high), about ``step_m`` apart."""
    rings = []
    for th in np.arange(0.0, math.acos(1 - height_m / radius_m), step_m / radius_m):
        k = max(1, int(2 * math.pi * radius_m * math.sin(th) / step_m))
        ph = np.linspace(0.0, 2 * math.pi, k, endpoint=False)
        rings.append(np.column_stack([math.sin(th) * np.cos(ph), math.sin(th) * np.sin(ph), np.full(k, math.cos(th))]))
    nrm = np.vstack(rings)
    pts = nrm * radius_m + [centre_xy[0], centre_xy[1], height_m - radius_m]
    return PointSet(pts, nrm, np.tile(GREY, (len(pts), 1)))


def coverage(truth_m: np.ndarray, passes: list[np.ndarray], radius_m: float) -> float:
    """Fraction of the true surface points within ``radius_m`` of a pass (polylines, densified to 0.2 mm)."""
    from cadless.spatial import KDTree

    dense = []
    for c in passes:
        for a, b in zip(c[:-1], c[1:]):
            k = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.0002)))
            dense.append(a + (b - a) * np.linspace(0.0, 1.0, k + 1)[:, None])
        dense.append(c)
    d, _ = KDTree(np.vstack(dense)).query(truth_m, k=1)
    return float((d <= radius_m).mean())


def line_offsets(passes: list[np.ndarray], coord, min_points: int = 10, corner_deg: float = 45.0,
                 merge_m: float = 0.0015) -> np.ndarray:
    """Sorted positions of the raster lines of some passes along a surface coordinate.

    Each pass (K, 3) is cut at its corners (the snake's turns: the direction turns by more
    than ``corner_deg``); every piece of at least ``min_points`` waypoints is a line, at the
    median of ``coord`` (a function (K, 3) -> (K,), metres) over its middle half; lines
    closer than ``merge_m`` are one.
    """
    out = []
    for c in passes:
        d = np.diff(c, axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        turn = np.einsum("ij,ij->i", d[1:], d[:-1]) < math.cos(math.radians(corner_deg))
        for piece in np.split(c, np.flatnonzero(turn) + 1):
            if len(piece) >= min_points:
                k = len(piece) // 4
                out.append(float(np.median(coord(piece[k:len(piece) - k]))))
    v = np.sort(np.array(out))
    groups = np.split(v, np.flatnonzero(np.diff(v) > merge_m) + 1) if len(v) else []
    return np.array([g.mean() for g in groups])     # a line cut in two by a turn is one line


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
