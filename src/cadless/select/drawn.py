"""Areas drawn by hand on the model (``cadless pick``): a lasso outline, a region grown from a
click, painted strokes, a polyline to follow.

Each function maps the workpiece's points (base frame, metres, with unit outward normals)
and the drawn geometry to a point mask (or an ordered line); :mod:`cadless.select.regions`
wraps them as selectors. The drawn geometry is stored in the job file in base-frame
millimetres (view-independent), so the same job selects the same points on the same
workpiece whatever the view it was drawn in.

- **polygon** (a lasso): the outline's vertices lie on the surface; a point is selected when
  its projection along ``normal`` (the direction the selected surface faces: the reversed
  view direction of the lasso) falls inside the outline and its own normal is within the
  tolerance of ``normal``. The inside test is the even-odd crossing rule, written here on
  numpy (a few lines; no geometry library in the dependencies has a vectorised one).
- **region grown from a seed**: ``planar``: connected points whose normal is within
  ``angle`` of the seed's (smoothed) normal and that lie within ``plane_tol`` of its
  tangent plane; ``smooth``: points reached from the seed through neighbours (within
  ``link``) whose normals differ by at most ``angle`` (a curved face, stopping at edges).
- **painted region**: the points within the brush radius of each painted centre whose
  normal is within the tolerance of the surface normal under the brush (the brush paints
  the surface it touches, not around a corner).
- **polyline**: the drawn vertices, checked to lie on the workpiece and densified.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from cadless.errors import EmptyRegionError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: Farthest a drawn point may be from the workpiece's points, metres (it was drawn on the
#: fused model, whose surface the workpiece samples at about one voxel).
ON_SURFACE_M = 0.005
#: Radius of the neighbourhood whose mean normal is the seed's or the brush's normal, metres.
NORMAL_RADIUS_M = 0.003
#: Neighbour link of the ``smooth`` region growth, metres (about two voxels).
LINK_M = 0.0025
#: Step of a densified polyline, metres.
POLYLINE_STEP_M = 0.001


def _fmt(p_m: np.ndarray) -> str:
    return "[" + ", ".join(f"{v * 1e3:.1f}" for v in np.asarray(p_m).ravel()) + "] mm"


def _nearest(tree: cKDTree, point_m: np.ndarray, where: str) -> int:
    d, i = tree.query(point_m)
    if not d <= ON_SURFACE_M:
        raise EmptyRegionError(f"{where}: {_fmt(point_m)} is {d * 1e3:.1f} mm from the workpiece (expected a "
                               f"point on its surface, within {ON_SURFACE_M * 1e3:g} mm)")
    return int(i)


def local_normal(points_m: np.ndarray, normals: np.ndarray, tree: cKDTree, point_m: np.ndarray) -> np.ndarray:
    """(3,) unit: mean outward normal of the points within NORMAL_RADIUS_M of ``point_m``."""
    idx = tree.query_ball_point(point_m, NORMAL_RADIUS_M)
    if not idx:
        idx = [int(tree.query(point_m)[1])]
    n = normals[idx].mean(axis=0)
    return n / max(float(np.linalg.norm(n)), 1e-12)


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3): two unit vectors spanning the plane normal to ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def inside_polygon(uv: np.ndarray, polygon_uv: np.ndarray) -> np.ndarray:
    """(N,) bool: even-odd rule for 2-D points against a closed polygon (K, 2)."""
    x, y = uv[:, 0:1], uv[:, 1:2]
    a, b = polygon_uv, np.roll(polygon_uv, -1, axis=0)
    straddle = (a[:, 1] > y) != (b[:, 1] > y)                       # (N, K)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(straddle & (x < xc), axis=1) % 2) == 1


def outline_normal(polygon_m: np.ndarray) -> np.ndarray:
    """(3,) unit: the best-fit plane normal of an outline, turned towards base +z."""
    c = polygon_m - polygon_m.mean(axis=0)
    n = np.linalg.svd(c, full_matrices=False)[2][-1]
    return n if n[2] >= 0 else -n


def polygon_mask(points_m: np.ndarray, normals: np.ndarray, polygon_m: np.ndarray,
                 normal: np.ndarray | None, tolerance_rad: float) -> np.ndarray:
    """(N,) bool: the points inside a drawn outline (see the module docstring).

    Parameters
    ----------
    points_m, normals : (N, 3) float64, metres / unit, base frame
    polygon_m : (K, 3) float64, metres, base frame
        The outline's vertices (K >= 3), on the surface.
    normal : (3,) float or None
        Direction the selected surface faces; None: :func:`outline_normal`.
    tolerance_rad : float
        Largest angle of a selected point's normal from ``normal``.
    """
    polygon_m = np.asarray(polygon_m, dtype=np.float64)
    n = outline_normal(polygon_m) if normal is None else np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    basis = plane_basis(n)
    poly = polygon_m @ basis.T
    facing = normals @ n >= math.cos(tolerance_rad)
    uv = points_m @ basis.T
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    cand = np.flatnonzero(facing & np.all((uv >= lo) & (uv <= hi), axis=1))
    mask = np.zeros(len(points_m), bool)
    for start in range(0, len(cand), 20000):  # bounded (N, K) temporaries
        part = cand[start:start + 20000]
        mask[part] = inside_polygon(uv[part], poly)
    return mask


def grow_planar(points_m: np.ndarray, normals: np.ndarray, seed_m: np.ndarray, angle_rad: float,
                plane_tol_m: float, where: str = "region") -> tuple[np.ndarray, int]:
    """Points near the seed's tangent plane with normals near the seed's; (candidates, seed index).

    The caller keeps the connected piece that holds the seed.
    """
    from scipy.spatial import cKDTree  # deferred: scipy.spatial costs 0.2 s of every run's start-up

    tree = cKDTree(points_m)
    i = _nearest(tree, np.asarray(seed_m), where)
    n0 = local_normal(points_m, normals, tree, points_m[i])
    p0 = points_m[tree.query_ball_point(points_m[i], NORMAL_RADIUS_M)].mean(axis=0)
    mask = (normals @ n0 >= math.cos(angle_rad)) & (np.abs((points_m - p0) @ n0) <= plane_tol_m)
    mask[i] = True
    return mask, i


def grow_smooth(points_m: np.ndarray, normals: np.ndarray, seed_m: np.ndarray, angle_rad: float,
                link_m: float = LINK_M, where: str = "region") -> np.ndarray:
    """(N,) bool: points reached from the seed through neighbours whose normals differ by <= ``angle_rad``.

    Normals are first averaged over NORMAL_RADIUS_M (the fused surface's normals carry a
    few degrees of noise, of the order of the step-to-step turn of a gently curved face).
    """
    from scipy.sparse import coo_matrix  # deferred: scipy.sparse costs 0.3 s to import
    from scipy.sparse.csgraph import breadth_first_order  # start-up: scipy.sparse on first use

    from scipy.spatial import cKDTree  # deferred: scipy.spatial costs 0.2 s of every run's start-up

    tree = cKDTree(points_m)
    i = _nearest(tree, np.asarray(seed_m), where)
    smooth = _smoothed_normals(tree, normals)
    pairs = tree.query_pairs(link_m, output_type="ndarray")
    keep = np.einsum("ij,ij->i", smooth[pairs[:, 0]], smooth[pairs[:, 1]]) >= math.cos(angle_rad)
    pairs = pairs[keep]
    n = len(points_m)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    reached = breadth_first_order(graph, i, directed=False, return_predecessors=False)
    mask = np.zeros(n, bool)
    mask[reached] = True
    return mask


def _smoothed_normals(tree: cKDTree, normals: np.ndarray) -> np.ndarray:
    pairs = tree.query_pairs(NORMAL_RADIUS_M, output_type="ndarray")
    acc = normals.copy()
    np.add.at(acc, pairs[:, 0], normals[pairs[:, 1]])
    np.add.at(acc, pairs[:, 1], normals[pairs[:, 0]])
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)


def paint_mask(points_m: np.ndarray, normals: np.ndarray, centres_m: np.ndarray, radius_m: float,
               tolerance_rad: float, where: str = "region") -> np.ndarray:
    """(N,) bool: the points under a brush of ``radius_m`` at each painted centre.

    A point counts for a centre when its normal is within ``tolerance_rad`` of the surface
    normal under that centre.
    """
    from scipy.spatial import cKDTree  # deferred: scipy.spatial costs 0.2 s of every run's start-up

    tree = cKDTree(points_m)
    mask = np.zeros(len(points_m), bool)
    cos_tol = math.cos(tolerance_rad)
    for k, c in enumerate(np.asarray(centres_m, dtype=np.float64)):
        _nearest(tree, c, f"{where} paint_mm[{k}]")
        n0 = local_normal(points_m, normals, tree, c)
        idx = np.asarray(tree.query_ball_point(c, radius_m), dtype=np.int64)
        if len(idx):
            mask[idx[normals[idx] @ n0 >= cos_tol]] = True
    return mask


def polyline_on_surface(points_m: np.ndarray, vertices_m: np.ndarray, where: str = "polyline",
                        step_m: float = POLYLINE_STEP_M) -> np.ndarray:
    """(M, 3) the drawn vertices densified to ``step_m``, after checking each lies on the workpiece.

    Raises
    ------
    EmptyRegionError
        Naming the first vertex farther than ON_SURFACE_M from the workpiece.
    """
    v = np.asarray(vertices_m, dtype=np.float64)
    from scipy.spatial import cKDTree  # deferred: scipy.spatial costs 0.2 s of every run's start-up

    tree = cKDTree(points_m)
    for k, p in enumerate(v):
        _nearest(tree, p, f"{where} points_mm[{k}]")
    out = [v[:1]]
    for a, b in zip(v[:-1], v[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step_m)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(out)
