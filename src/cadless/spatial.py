"""The one spatial index of cadless: nearest neighbours and radius queries on a fixed point set.

:class:`KDTree` answers the queries of scipy's ``cKDTree`` that the stages use:

* :meth:`KDTree.query` (k nearest, optionally within a radius) on Open3D's nanoflann
  search, exact in float64; with ``centre`` given it searches in float32 around that
  centre and recomputes the nearest distances in float64 (for queries far from the set
  across a parallel plane, the unseen bottom of a box 40 mm below the scanned top, this is
  about 20 times faster than cKDTree);
* :meth:`KDTree.query_ball_point`, :meth:`KDTree.query_pairs` and :meth:`KDTree.any_within`
  on scipy's cKDTree.

Each backend is built on first use, and imported then: Open3D costs 0.5-1 s to import and
``scipy.spatial`` 0.2-0.3 s, and the modules that use the index (selection, planning,
clustering) are loaded by ``cadless run`` before its frames start decoding, and by the job
reader. Points of 1 to 3 dimensions.
"""

from __future__ import annotations

import numpy as np

from cadless.errors import InputError


class KDTree:
    """A spatial index of ``points``.

    Parameters
    ----------
    points : (N, D) float, D <= 3
        The indexed points (any frame and unit; queries use the same).
    centre : (D,) float, optional
        Search in float32 around this point (see the module docstring); by default the
        search is exact float64.

    Raises
    ------
    InputError
        If ``points`` is not (N, 1..3) with N > 0.
    """

    def __init__(self, points: np.ndarray, centre: np.ndarray | None = None) -> None:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or not 1 <= p.shape[1] <= 3 or len(p) == 0:
            raise InputError(f"KDTree: expected (N, 1..3) points with N > 0, got shape {p.shape}")
        self.points = p
        self.n, self.dim = p.shape
        self.centre = None if centre is None else np.asarray(centre, dtype=np.float64).reshape(self.dim)
        self._knn = None
        self._scipy = None

    @classmethod
    def centred(cls, points: np.ndarray) -> KDTree:
        """The float32 search around the centre of the points' bounding box (see the module docstring)."""
        p = np.asarray(points, dtype=np.float64)
        return cls(p, 0.5 * (p.min(axis=0) + p.max(axis=0)) if p.ndim == 2 and len(p) else None)

    def _pad(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
        if self.centre is not None:
            x = (x - self.centre).astype(np.float32)
        if self.dim < 3:
            x = np.hstack([x, np.zeros((len(x), 3 - self.dim), x.dtype)])
        return np.ascontiguousarray(x)

    def _open3d(self):  # noqa: ANN202 - an Open3D search object
        if self._knn is None:
            import open3d.core as o3c  # start-up: Open3D on first use (see the module docstring)

            self._knn = o3c.nns.NearestNeighborSearch(o3c.Tensor(self._pad(self.points)))
            if not self._knn.knn_index():
                raise InputError("KDTree: could not build the search index")
        return self._knn

    def query(self, x: np.ndarray, k: int = 1, distance_upper_bound: float = np.inf
              ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the ``k`` nearest points to each of ``x`` (M, D).

        As scipy: shapes (M,) for k = 1 else (M, k), () for a single query point;
        neighbours farther than ``distance_upper_bound`` (or missing, k > N) get distance
        inf and index N.
        """
        import open3d.core as o3c  # start-up: Open3D on first use (see the module docstring)

        single = np.asarray(x).ndim == 1
        q = self._pad(x)
        if len(q) == 0:
            return np.zeros(0 if k == 1 else (0, k)), np.zeros(0 if k == 1 else (0, k), np.int64)
        kk = min(k, self.n)
        idx, d2 = self._open3d().knn_search(o3c.Tensor(q), kk)
        idx = idx.numpy().astype(np.int64)
        if self.centre is None:
            d = np.sqrt(np.maximum(d2.numpy().astype(np.float64), 0.0))
        else:  # distances of the float32 search's neighbours, in float64
            xq = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
            d = (np.linalg.norm(xq - self.points[idx[:, 0]], axis=1)[:, None] if kk == 1
                 else np.linalg.norm(xq[:, None, :] - self.points[idx], axis=2))
        if kk < k:
            idx = np.hstack([idx, np.full((len(q), k - kk), self.n, np.int64)])
            d = np.hstack([d, np.full((len(q), k - kk), np.inf)])
        if np.isfinite(distance_upper_bound):
            far = d > distance_upper_bound
            d[far] = np.inf
            idx[far] = self.n
        if k == 1:
            d, idx = d[:, 0], idx[:, 0]
        if single:
            d, idx = d[0], idx[0]
        return d, idx

    def _cktree(self):  # noqa: ANN202 - a scipy cKDTree
        if self._scipy is None:
            from scipy.spatial import cKDTree  # start-up: scipy.spatial on first use (module docstring)

            self._scipy = cKDTree(self.points)
        return self._scipy

    def query_ball_point(self, x: np.ndarray, r: float) -> list[list[int]]:
        """For each of ``x`` (M, D), the indices of the points within ``r`` (scipy's order)."""
        return self._cktree().query_ball_point(np.asarray(x, dtype=np.float64), r)

    def any_within(self, x: np.ndarray, r: float) -> np.ndarray:
        """(M,) bool: whether a point lies closer than ``r`` to each of ``x`` (scipy's bound)."""
        return np.isfinite(self._cktree().query(np.asarray(x, dtype=np.float64), distance_upper_bound=r)[0])

    def query_pairs(self, r: float) -> np.ndarray:
        """(P, 2) int: the index pairs ``i < j`` of the points within ``r`` of each other."""
        return self._cktree().query_pairs(r, output_type="ndarray")
