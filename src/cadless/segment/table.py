"""RANSAC table plane (the papers: 2 mm, 3 points, 1000 iterations)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadless.errors import InputError, PlaneNotFoundError


@dataclass(frozen=True)
class PlaneConfig:
    """RANSAC plane search.

    Attributes
    ----------
    distance_m : float
        Inlier distance (papers: 2 mm).
    ransac_n : int
        Points sampled per hypothesis (papers: 3).
    iterations : int
        Hypotheses tried (papers: 1000).
    max_tilt_deg : float or None
        Only planes whose normal is within this angle of ``up`` qualify as the table
        (the base frame's z is up on a table-mounted robot). None accepts any plane.
    up : tuple of 3 floats
        The expected table normal in the point frame.
    min_inlier_fraction : float
        A plane with fewer inliers (share of the points) is not a table.
    score_samples : int
        Hypotheses are scored on a random subset of this many points, then the best is
        refined by least squares on all its inliers.
    prefer_lowest_fraction : float
        Everything rests on the table, so among the planes with at least this share of the
        best plane's inliers the lowest (along ``up``) is the table. This keeps a large flat
        part's top from being taken for the table when less table than part is in view.
        1.0 takes the plane with most inliers, as plain RANSAC does.
    """

    distance_m: float = 0.002
    ransac_n: int = 3
    iterations: int = 1000
    max_tilt_deg: float | None = 30.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    min_inlier_fraction: float = 0.05
    score_samples: int = 4000
    prefer_lowest_fraction: float = 0.3

    def check(self) -> PlaneConfig:
        if self.distance_m <= 0:
            raise InputError(f"plane.distance_m: expected > 0, got {self.distance_m}")
        if self.ransac_n < 3:
            raise InputError(f"plane.ransac_n: expected >= 3, got {self.ransac_n}")
        if self.iterations < 1:
            raise InputError(f"plane.iterations: expected >= 1, got {self.iterations}")
        return self


@dataclass(frozen=True, eq=False)
class Plane:
    """Plane ``normal . p + offset = 0`` with ``normal`` a unit vector toward the cameras.

    Attributes
    ----------
    normal : (3,) float64
    offset_m : float
    inliers : int
        Points within the inlier distance.
    """

    normal: np.ndarray
    offset_m: float
    inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (N,) of ``points`` (N, 3) above the plane, metres."""
        return points @ self.normal + self.offset_m

    def to_json(self) -> dict:
        return {"normal": self.normal.tolist(), "offset_m": self.offset_m, "inliers": self.inliers}


def fit_table_plane(points: np.ndarray, cfg: PlaneConfig = PlaneConfig(),
                    rng: np.random.Generator | int | None = None,
                    viewpoints: np.ndarray | None = None) -> Plane:
    """Find the table: the plane with most inliers among those tilted at most ``max_tilt_deg``.

    Parameters
    ----------
    points : (N, 3) float64, metres
    cfg : PlaneConfig
    rng : Generator, int or None
    viewpoints : (V, 3) float64, optional
        Camera centres; the returned normal points toward them (else along ``cfg.up``).

    Returns
    -------
    Plane

    Raises
    ------
    PlaneNotFoundError
        If no qualifying plane has ``min_inlier_fraction`` of the points.
    """
    cfg = cfg.check()
    rng = np.random.default_rng(rng)
    n = len(points)
    if n < cfg.ransac_n:
        raise PlaneNotFoundError(f"table plane: only {n} points, need at least {cfg.ransac_n}")
    up = np.asarray(cfg.up, np.float64)
    up /= np.linalg.norm(up)
    score = points[rng.choice(n, size=min(n, cfg.score_samples), replace=False)]
    idx = rng.integers(0, n, size=(cfg.iterations, cfg.ransac_n))
    p = points[idx]                                  # (I, k, 3)
    normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    valid = norm > 1e-12
    normals[valid] /= norm[valid, None]
    if cfg.max_tilt_deg is not None:
        valid &= np.abs(normals @ up) >= np.cos(np.radians(cfg.max_tilt_deg))
    if not valid.any():
        raise PlaneNotFoundError(
            f"table plane: no plane within {cfg.max_tilt_deg} deg of up {up.tolist()} among "
            f"{cfg.iterations} RANSAC hypotheses on {n} points (plane.max_tilt_deg=None accepts any)")
    normals = normals[valid]
    offsets = -np.einsum("ij,ij->i", normals, p[valid, 0])
    counts = np.zeros(len(normals), np.int64)
    for s in range(0, len(normals), 128):          # chunked: (128, S) distance matrix
        d = np.abs(normals[s:s + 128] @ score.T + offsets[s:s + 128, None])
        counts[s:s + 128] = (d < cfg.distance_m).sum(1)
    good = np.nonzero(counts >= cfg.prefer_lowest_fraction * counts.max())[0]
    # Height of each candidate plane along `up` at the points' centroid.
    c0 = score.mean(0)
    heights = -(normals[good] @ c0 + offsets[good]) / (normals[good] @ up)
    lowest = heights.min()
    # The lowest plane, and among hypotheses of that same plane the best supported.
    same = good[heights < lowest + 2 * cfg.distance_m]
    best = int(same[np.argmax(counts[same])])
    normal, offset = _refine(points, normals[best], offsets[best], cfg.distance_m)
    if viewpoints is not None and len(viewpoints):
        side = float(np.median(np.asarray(viewpoints) @ normal + offset))
        if side < 0:
            normal, offset = -normal, -offset
    elif normal @ up < 0:
        normal, offset = -normal, -offset
    inliers = int((np.abs(points @ normal + offset) < cfg.distance_m).sum())
    if inliers < cfg.min_inlier_fraction * n:
        raise PlaneNotFoundError(
            f"table plane: best plane has {inliers} inliers within {cfg.distance_m * 1e3:g} mm, "
            f"{100 * inliers / n:.1f}% of {n} points (need {100 * cfg.min_inlier_fraction:g}%)")
    return Plane(normal, float(offset), inliers)


def _refine(points: np.ndarray, normal: np.ndarray, offset: float, dist: float,
            rounds: int = 3) -> tuple[np.ndarray, float]:
    """Least-squares plane through the inliers, repeated a few times."""
    for _ in range(rounds):
        inl = points[np.abs(points @ normal + offset) < dist]
        if len(inl) < 3:
            break
        c = inl.mean(0)
        _, _, vt = np.linalg.svd(inl - c, full_matrices=False)
        n_new = vt[2] if vt[2] @ normal >= 0 else -vt[2]
        normal, offset = n_new, float(-n_new @ c)
    return normal, float(offset)
