"""Edges of a point cloud from the variation of neighbouring normals, as ordered polylines.

1. Edge score per point: ``1 - |mean of the unit normals within radius|``. Two faces whose
   normals differ by ``angle`` mixed half and half score ``1 - cos(angle / 2)``; that is the
   threshold.
2. Edge points are pulled onto the ridge of the score (two weighted mean-shift steps),
   thinned on a grid, linked into a graph, and each connected piece is turned into
   polylines by repeatedly taking the longest path of its minimum spanning tree.
3. Polylines are split where they turn by more than 45 degrees (box corners), shortened by
   one neighbourhood radius at both ends (the normals turn around a corner), smoothed, and
   kept when at least ``min_length_m`` long.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict

import numpy as np

from cadless.segment.filters import component_roots
from cadless.spatial import KDTree
from cadless.surface import PointSet

#: Turning angle that splits a polyline into separate edges.
CORNER_RAD = math.radians(45.0)


def edge_scores(points_m: np.ndarray, normals: np.ndarray, radius_m: float) -> np.ndarray:
    """(N,) float: ``1 - |mean unit normal|`` over the neighbours within ``radius_m``."""
    pairs = KDTree(points_m).query_pairs(radius_m)
    acc = normals.copy()
    np.add.at(acc, pairs[:, 0], normals[pairs[:, 1]])
    np.add.at(acc, pairs[:, 1], normals[pairs[:, 0]])
    count = np.ones(len(points_m))
    np.add.at(count, pairs.ravel(), 1.0)
    return 1.0 - np.linalg.norm(acc, axis=1) / count


def edge_polylines(workpiece: PointSet, angle_rad: float, radius_m: float, min_length_m: float
                   ) -> tuple[list[np.ndarray], int]:
    """Ordered edge polylines of a workpiece.

    Parameters
    ----------
    workpiece : PointSet
        Points (base frame, metres) with unit outward normals.
    angle_rad : float
        Smallest angle between the normals of two faces that makes an edge.
    radius_m : float
        Neighbourhood radius of the score, metres (about 3 voxels).
    min_length_m : float
        Shortest polyline kept.

    Returns
    -------
    polylines : list of (K, 3) float64, metres, base frame
        Longest first; consecutive points about ``radius_m / 2`` apart.
    n_edge_points : int
        How many points scored as edge (for messages).
    """
    pts, nrm = workpiece.points_m, workpiece.normals
    score = edge_scores(pts, nrm, radius_m)
    thr = 1.0 - math.cos(angle_rad / 2.0)
    mask = score >= thr
    n_edge = int(mask.sum())
    if n_edge < 5:
        return [], n_edge
    ep, es = pts[mask], score[mask] - thr + 1e-6
    tree = KDTree(ep)
    q = ep.copy()
    for _ in range(2):  # weighted mean shift towards the ridge of the score
        q = _weighted_means(ep, es, tree.query_ball_point(q, radius_m))
    step = radius_m / 2.0
    keys = np.floor(q / step).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    nodes = np.zeros((inv.max() + 1, 3))
    np.add.at(nodes, inv, q)
    nodes /= np.bincount(inv)[:, None]
    lines = _graph_polylines(nodes, 2.2 * step, min_length_m)
    out = []
    trim = int(math.ceil(radius_m / step)) + 1  # stay a neighbourhood away from corners and ends
    for line in lines:
        for piece in _split_corners(line, step):
            piece = piece[trim:len(piece) - trim]
            if len(piece) >= 2 and _length(piece) >= min_length_m:
                out.append(_smooth(piece))
    out.sort(key=lambda p: -_length(p))
    return out, n_edge


def _weighted_means(points: np.ndarray, weights: np.ndarray, neighbours: list) -> np.ndarray:
    """(Q, 3): the ``weights``-weighted mean of ``points`` over each neighbour list (none empty:
    each query point is its own neighbour).

    The lists of one length are stacked and reduced at once (2-3x faster than one numpy
    call per list on the four-area job's edges) with the same summation order per list, so
    the means are bitwise those of ``(points[i] * weights[i, None]).sum(0) / weights[i].sum()``.
    """
    counts = np.fromiter((len(i) for i in neighbours), np.int64, len(neighbours))
    out = np.empty((len(neighbours), 3))
    for k in np.unique(counts):
        rows = np.flatnonzero(counts == k)
        idx = np.array([neighbours[r] for r in rows], np.int64).reshape(len(rows), k)
        w = weights[idx]
        out[rows] = (points[idx] * w[..., None]).sum(1) / w.sum(1)[:, None]
    return out


#: Edge polylines of the last few workpieces (``cadless pick`` re-plans the same workpiece
#: on every change; the edge search is most of an edge area's planning time).
_CACHE: OrderedDict[tuple[bytes, float, float, float], tuple[list[np.ndarray], int]] = OrderedDict()
_CACHE_SIZE = 4


def edge_polylines_cached(workpiece: PointSet, angle_rad: float, radius_m: float, min_length_m: float
                          ) -> tuple[list[np.ndarray], int]:
    """:func:`edge_polylines`, remembered for the last few workpieces (keyed by their contents)."""
    h = hashlib.blake2b(digest_size=16)
    for a in (workpiece.points_m, workpiece.normals):
        h.update(np.ascontiguousarray(a).tobytes())
    key = (h.digest(), float(angle_rad), float(radius_m), float(min_length_m))
    if key in _CACHE:
        _CACHE.move_to_end(key)
    else:
        _CACHE[key] = edge_polylines(workpiece, angle_rad, radius_m, min_length_m)
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    lines, n = _CACHE[key]
    return [line.copy() for line in lines], n


def _length(line: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) if len(line) > 1 else 0.0


def _graph_polylines(nodes: np.ndarray, link_m: float, min_length_m: float) -> list[np.ndarray]:
    from scipy.sparse import coo_matrix  # deferred: scipy.sparse costs 0.3 s to import
    from scipy.sparse.csgraph import minimum_spanning_tree, shortest_path  # start-up: scipy.sparse on first use

    n = len(nodes)
    pairs = KDTree(nodes).query_pairs(link_m)
    if len(pairs) == 0:
        return []
    w = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) + 1e-9
    graph = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    # components numbered by their smallest node, as scipy's connected_components numbers them
    comp = np.unique(component_roots(n, pairs[:, 0], pairs[:, 1]), return_inverse=True)[1].ravel()
    ncomp = int(comp.max()) + 1
    lines = []
    for c in range(ncomp):
        members = np.flatnonzero(comp == c)
        if len(members) < 3:
            continue
        sub = graph[members][:, members]
        alive = np.ones(len(members), bool)
        while alive.sum() >= 3:
            idx = np.flatnonzero(alive)
            tree = minimum_spanning_tree(sub[idx][:, idx])
            d0 = shortest_path(tree, directed=False, indices=0)
            d0[~np.isfinite(d0)] = -1
            a = int(np.argmax(d0))
            da, pred = shortest_path(tree, directed=False, indices=a, return_predecessors=True)
            da[~np.isfinite(da)] = -1
            b = int(np.argmax(da))
            if da[b] < min_length_m:
                break
            path = [b]
            while path[-1] != a:
                path.append(int(pred[path[-1]]))
            line = nodes[members[idx[path[::-1]]]]
            lines.append(line)
            # Remove the path and the band around it, then look for further branches.
            alive[idx[KDTree(line).any_within(nodes[members[idx]], 1.5 * link_m)]] = False
    return lines


def _split_corners(line: np.ndarray, step: float) -> list[np.ndarray]:
    """Split where the direction (over a window of about 3 steps) turns by more than 45 deg."""
    k = 3
    if len(line) < 2 * k + 2:
        return [line]
    pieces, start = [], 0
    i = k
    while i < len(line) - k:
        a = line[i] - line[i - k]
        b = line[i + k] - line[i]
        cos = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
        if cos < math.cos(CORNER_RAD):
            # the sharpest turn in the next window is the corner
            j = max(range(i, min(i + k, len(line) - k)), key=lambda m: -_turn_cos(line, m, k))
            pieces.append(line[start:j + 1])
            start = j
            i = j + k
        else:
            i += 1
    pieces.append(line[start:])
    return pieces


def _turn_cos(line: np.ndarray, i: int, k: int) -> float:
    a = line[i] - line[i - k]
    b = line[i + k] - line[i]
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))


def _smooth(line: np.ndarray, half: int = 2) -> np.ndarray:
    """Moving average along the polyline, ends kept."""
    if len(line) < 2 * half + 1:
        return line
    out = line.copy()
    for i in range(half, len(line) - half):
        out[i] = line[i - half:i + half + 1].mean(0)
    return out
