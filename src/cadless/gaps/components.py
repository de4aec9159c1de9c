"""Connected components of sparse voxels (26-connected).

Hand-written: ``scipy.ndimage.label`` needs a dense array and its import costs 0.3-0.5 s
on 2 cores, a fifth of a whole ``cadless rescan``; the voxels here are sparse (a few
thousand frontier voxels or surface cells). Union by hooking to the smaller label and
pointer jumping, all in numpy: a few passes for the patch sizes of a scan.
"""

from __future__ import annotations

import itertools

import numpy as np

#: Largest grid cells per voxel for which :func:`label_voxels` uses a dense table (8 bytes a
#: cell: 16 cells a voxel is 128 bytes per voxel, the size of the index arrays already held).
DENSE_CELLS_PER_VOXEL = 16
#: ... and for any grid of at most this many cells (512 KB).
DENSE_MIN_CELLS = 1 << 16
#: Half of the 26 neighbour offsets (each undirected pair is visited once).
HALF_OFFSETS_26 = np.array([o for o in itertools.product((-1, 0, 1), repeat=3) if o > (0, 0, 0)], dtype=np.int64)


def label_voxels(index: np.ndarray) -> np.ndarray:
    """Component labels of voxels given by integer indices, 26-connected.

    Parameters
    ----------
    index : (N, 3) int
        Voxel indices (non-negative; duplicates share a label).

    Returns
    -------
    (N,) int64
        Labels ``0 .. K-1``, numbered by decreasing component size (0 is the largest).
    """
    idx = np.asarray(index, dtype=np.int64).reshape(-1, 3)
    n = len(idx)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    lo = idx.min(axis=0) - 1
    dims = idx.max(axis=0) - lo + 2
    key = _linear(idx - lo, dims)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    a_list, b_list = [], []
    cells = int(np.prod(dims))
    # Dense enough: a table from cell to voxel finds each neighbour by one lookup; else a
    # binary search. The same first voxel of each cell either way (the same pairs).
    lookup = None
    if cells <= max(DENSE_CELLS_PER_VOXEL * n, DENSE_MIN_CELLS):
        lookup = np.full(cells, -1, np.int64)
        lookup[sorted_key[::-1]] = order[::-1]
    for off in HALF_OFFSETS_26:
        nb = _linear(idx - lo + off, dims)
        if lookup is not None:
            hit = lookup[nb]
            found = hit >= 0
            a_list.append(np.flatnonzero(found))
            b_list.append(hit[found])
            continue
        pos = np.clip(np.searchsorted(sorted_key, nb), 0, n - 1)
        found = sorted_key[pos] == nb
        a_list.append(np.flatnonzero(found))
        b_list.append(order[pos[found]])
    same = np.flatnonzero(np.r_[False, sorted_key[1:] == sorted_key[:-1]])  # duplicates
    a_list.append(order[same])
    b_list.append(order[same - 1])
    parent = _union(n, np.concatenate(a_list), np.concatenate(b_list))
    _, comp, counts = np.unique(parent, return_inverse=True, return_counts=True)
    rank = np.empty(len(counts), dtype=np.int64)
    rank[np.argsort(-counts, kind="stable")] = np.arange(len(counts))
    return rank[comp]


def label_points(points_m: np.ndarray, cell_m: float) -> np.ndarray:
    """Component labels of points whose ``cell_m`` grid cells touch (26-connected), largest first."""
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor((p - p.min(axis=0)) / cell_m).astype(np.int64)
    return label_voxels(cells)


def _linear(idx: np.ndarray, dims: np.ndarray) -> np.ndarray:
    return (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]


def _union(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Root of every node after joining the pairs ``(a[k], b[k])``."""
    parent = np.arange(n, dtype=np.int64)
    while True:
        pa, pb = parent[a], parent[b]
        diff = pa != pb
        if not diff.any():
            return parent
        lo, hi = np.minimum(pa[diff], pb[diff]), np.maximum(pa[diff], pb[diff])
        np.minimum.at(parent, hi, lo)
        while True:  # pointer jumping: every node to its root
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt
