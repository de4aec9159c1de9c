"""Point filters: working-area crop, statistical outlier removal, connected clusters."""

from __future__ import annotations

import numpy as np

from cadless.geometry import AxisBox
from cadless.spatial import KDTree


def crop_mask(points_m: np.ndarray, area: AxisBox, xy_only: bool = False) -> np.ndarray:
    """(N,) bool: points inside ``area`` (papers' Eq. 5 is the x/y test, ``xy_only``)."""
    if xy_only:
        p = points_m[:, :2]
        return np.all((p >= area.min_m[:2]) & (p <= area.max_m[:2]), axis=1)
    return area.contains(points_m)


def statistical_inliers(points_m: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0,
                        floor_ratio: float = 2.0) -> np.ndarray:
    """(N,) bool: statistical outlier removal (the papers' filter), with an absolute floor.

    A point is an outlier when the mean distance to its ``nb_neighbors`` nearest neighbours
    exceeds the mean of that statistic plus ``std_ratio`` standard deviations. On a clean
    surface the statistic is so narrow that this alone always trims the few per cent of
    points with the fewest neighbours (face rims, edges), so a point whose statistic is
    within ``floor_ratio`` times the median is never an outlier. 0 disables the floor.
    """
    n = len(points_m)
    if n <= nb_neighbors:
        return np.ones(n, bool)
    d, _ = KDTree(points_m).query(points_m, k=nb_neighbors + 1)
    mean_d = d[:, 1:].mean(axis=1)
    threshold = max(mean_d.mean() + std_ratio * mean_d.std(), floor_ratio * float(np.median(mean_d)))
    return mean_d <= threshold


def statistical_inliers_uniform(points_m: np.ndarray, cell_m: float, nb_neighbors: int = 20,
                                std_ratio: float = 2.0, floor_ratio: float = 2.0) -> np.ndarray:
    """(N,) bool: statistical outlier removal judged on a uniform thinning of the points.

    The points are binned on a ``cell_m`` grid; the test runs on the cells' mean points
    (uniform density) and each point inherits its cell's verdict. A global mean + k sigma
    test on the raw points would drop whole faces that are merely sparser than others
    (marching cubes gives a planar face one or two vertices per voxel, depending on where
    it cuts the grid).
    """
    if len(points_m) == 0:
        return np.zeros(0, bool)
    cells = np.floor((points_m - points_m.min(0)) / cell_m).astype(np.int64)
    dims = cells.max(0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    centers = np.zeros((len(counts), 3))
    np.add.at(centers, inverse, points_m)
    centers /= counts[:, None]
    return statistical_inliers(centers, nb_neighbors, std_ratio, floor_ratio)[inverse]


# Half of the 26-neighbourhood; the other half is covered by symmetry.
_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                     if (dx, dy, dz) > (0, 0, 0)], dtype=np.int64)


def component_roots(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the graph of ``n`` nodes and the edges ``a[i] -- b[i]``.

    Min-label propagation with pointer jumping, vectorised: every node ends labelled with
    the smallest node index of its component. (scipy's ``connected_components`` gives the
    same partition, but ``scipy.sparse.csgraph`` costs 0.4 s to import and this runs in
    every ``cadless run``.)

    Parameters
    ----------
    n : int
        Number of nodes.
    a, b : (E,) int
        The edges (undirected).

    Returns
    -------
    (n,) int64
        The smallest node index of each node's component.
    """
    parent = np.arange(n)
    a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
    while True:
        pa, pb = parent[a], parent[b]
        lo = np.minimum(pa, pb)
        changed = pa != pb
        if not changed.any():
            return parent
        np.minimum.at(parent, pa[changed], lo[changed])
        np.minimum.at(parent, pb[changed], lo[changed])
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt


def cluster_labels(points_m: np.ndarray, cell_m: float) -> np.ndarray:
    """Connected components of points on a voxel grid (26-connected cells of ``cell_m``).

    Two points are in one cluster when a chain of occupied cells, each touching the next
    (faces, edges or corners), joins them: single-linkage clustering at about ``cell_m``.

    Parameters
    ----------
    points_m : (N, 3) float64, metres
    cell_m : float
        Cell edge; gaps wider than about one cell split clusters.

    Returns
    -------
    labels : (N,) int64
        Cluster id per point, 0 for the largest cluster, 1 for the next, ...
    """
    if len(points_m) == 0:
        return np.zeros(0, np.int64)
    cells = np.floor((points_m - points_m.min(0)) / cell_m).astype(np.int64) + 1
    dims = cells.max(0) + 2
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    ukeys, inverse = np.unique(keys, return_inverse=True)
    ucells = np.stack([ukeys // (dims[1] * dims[2]), (ukeys // dims[2]) % dims[1], ukeys % dims[2]], 1)
    m = len(ukeys)
    # Edges between occupied neighbouring cells.
    src, dst = [], []
    for off in _OFFSETS:
        nb = ucells + off
        nk = (nb[:, 0] * dims[1] + nb[:, 1]) * dims[2] + nb[:, 2]
        pos = np.searchsorted(ukeys, nk)
        pos[pos >= m] = m - 1
        hit = ukeys[pos] == nk
        src.append(np.nonzero(hit)[0])
        dst.append(pos[hit])
    roots = component_roots(m, np.concatenate(src), np.concatenate(dst))[inverse]
    uroots, point_labels, sizes = np.unique(roots, return_inverse=True, return_counts=True)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[point_labels].astype(np.int64)
