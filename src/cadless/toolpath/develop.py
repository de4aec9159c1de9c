"""Developing a region onto the plane: chart coordinates -> arc lengths measured on the surface.

The area planners lay passes out in a 2D chart of the region (:class:`~cadless.toolpath.planners.Chart`:
``u`` along the passes, ``v`` across, ``w`` along the mean outward normal). On a curved or
steep region equal steps in the chart are unequal on the surface: 5 mm in ``v`` is 10 mm on
the surface where it slopes 60 deg to the chart (the flank of a cylinder, the chamfer
beside a flat top). The :class:`Development` maps ``(u, v)`` to ``(U, S)``: ``U`` is the arc
length along the surface at constant ``v`` (a row of the chart), ``S`` the arc length at
constant ``u`` (a column), both from the region's centroid. The planners then work in
``(U, S)``: raster lines ``stepover`` apart in ``S`` are ``stepover`` apart on the surface,
waypoints ``spacing`` apart in ``U`` are ``spacing`` apart along the pass, and the inset from
the border is measured on the surface too.

On a plane, a slope, a crease between two planes along ``u`` or ``v``, and a cylinder whose
axis lies along ``u`` or ``v`` the development is an isometry (the surface unrolled), so the
stepover is exact; on a doubly curved surface (a dome) rows and columns are still measured on
the surface, and the distance between neighbouring passes is the stepover along the columns
and a little less elsewhere (passes overlap; nothing is missed). The region must be a height
field over its chart (no part of it turned more than 90 deg from its mean normal: a
half-cylinder at most); slopes above :data:`MAX_SLOPE_RAD` count as that slope.

The arc lengths are cumulative sums over a raster of the chart of ``sqrt(1 + w_u^2)`` and
``sqrt(1 + w_v^2)``, the slopes taken from the region's (smoothed) normals at each cell (the
mean of the nearest points' normals: no finite differences of noisy heights). Hand-written
(a few numpy lines): the geodesic-distance libraries (potpourri3d's heat method, Dijkstra on
a kNN graph) give distances from a source, not a chart with an inset border, and are not
exact on a plane, where the paths must stay what they were.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cadless.select.types import Region
from cadless.spatial import KDTree
from cadless.toolpath.types import Chart

#: Raster cell of the development, metres (the normals vary slowly; 1 mm resolves a 10 mm radius).
CELL_M = 0.001
#: Most raster cells; a larger region gets larger cells.
MAX_CELLS = 250_000
#: Steepest slope to the chart taken as it is; steeper cells count as this slope.
MAX_SLOPE_RAD = math.radians(80.0)
#: Queries inverted at a time (memory: queries x raster width).
CHUNK = 2048


@dataclass(frozen=True, eq=False)
class Development:
    """Arc lengths ``U`` (along rows) and ``S`` (along columns) over a raster of the chart.

    Attributes
    ----------
    chart : Chart
    u0, v0 : float, metres
        Chart coordinates of cell ``[0, 0]``.
    cell_m : float, metres
    arc_u, arc_s : (nu, nv) float64, metres
        ``U`` and ``S`` at each cell centre; both 0 on the lines through the chart origin
        (``U`` increases with ``u`` along each row, ``S`` with ``v`` along each column).
    """

    chart: Chart
    u0: float
    v0: float
    cell_m: float
    arc_u: np.ndarray
    arc_s: np.ndarray

    def _frac(self, x: np.ndarray, x0: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        f = np.clip((x - x0) / self.cell_m, 0.0, n - 1.000001)
        i = np.floor(f).astype(int)
        return i, f - i

    def forward(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) chart ``(u, v)`` -> (N, 2) developed ``(U, S)`` (bilinear; metres)."""
        nu, nv = self.arc_u.shape
        i, a = self._frac(uv[:, 0], self.u0, nu)
        j, b = self._frac(uv[:, 1], self.v0, nv)
        out = np.empty((len(uv), 2))
        for k, grid in enumerate((self.arc_u, self.arc_s)):
            out[:, k] = ((1 - a) * (1 - b) * grid[i, j] + a * (1 - b) * grid[i + 1, j]
                         + (1 - a) * b * grid[i, j + 1] + a * b * grid[i + 1, j + 1])
        # Beyond the raster (never for the region's own points): continue at unit slope.
        out[:, 0] += uv[:, 0] - np.clip(uv[:, 0], self.u0, self.u0 + (nu - 1) * self.cell_m)
        out[:, 1] += uv[:, 1] - np.clip(uv[:, 1], self.v0, self.v0 + (nv - 1) * self.cell_m)
        return out

    def inverse(self, us: np.ndarray, iterations: int = 6) -> np.ndarray:
        """(N, 2) developed ``(U, S)`` -> (N, 2) chart ``(u, v)``.

        Alternates the two monotone 1D inversions (``v`` from ``S`` along the column at the
        current ``u``, then ``u`` from ``U`` along the row at the current ``v``); exact in one
        round where the development is separable (planes, cylinders along ``u`` or ``v``).
        """
        us = np.asarray(us, dtype=np.float64).reshape(-1, 2)
        uv = us.copy()
        for start in range(0, len(us), CHUNK):
            q, x = us[start:start + CHUNK], uv[start:start + CHUNK]
            for _ in range(iterations):
                x[:, 1] = self._invert(self.arc_s, x[:, 0], q[:, 1], self.u0, self.v0)
                x[:, 0] = self._invert(self.arc_u.T, x[:, 1], q[:, 0], self.v0, self.u0)
        return uv

    def _invert(self, grid: np.ndarray, across: np.ndarray, target: np.ndarray, a0: float, b0: float
                ) -> np.ndarray:
        """Coordinate along axis 1 of ``grid`` where it reaches ``target`` at ``across`` (axis 0)."""
        n_a, n_b = grid.shape
        i, a = self._frac(across, a0, n_a)
        line = (1 - a)[:, None] * grid[i] + a[:, None] * grid[i + 1]           # (Q, n_b), increasing
        j = np.clip((line < target[:, None]).sum(axis=1) - 1, 0, n_b - 2)
        lo, hi = line[np.arange(len(j)), j], line[np.arange(len(j)), j + 1]
        t = (target - lo) / np.maximum(hi - lo, 1e-12)
        # Beyond the raster's ends t leaves [0, 1]: the last cell's slope carries on.
        return b0 + (j + t) * self.cell_m


def develop(chart: Chart, region: Region, k: int = 8) -> Development:
    """The :class:`Development` of a region over its chart (see the module docstring).

    Parameters
    ----------
    chart : Chart
        The region's chart (its ``normal`` is the mean outward normal).
    region : Region
    k : int
        Nearest region points whose mean normal gives the slopes at a cell.

    Returns
    -------
    Development
        Over the region's chart bounding box plus two cells.
    """
    uvw = chart.to_uvw(region.points.points_m)
    lo, hi = uvw[:, :2].min(axis=0), uvw[:, :2].max(axis=0)
    cell = max(CELL_M, math.sqrt(float(np.prod(hi - lo + 4 * CELL_M)) / MAX_CELLS))
    lo = lo - 2 * cell
    shape = np.ceil((hi + 2 * cell - lo) / cell).astype(int) + 1
    gu = lo[0] + cell * np.arange(shape[0])
    gv = lo[1] + cell * np.arange(shape[1])
    cu, cv = np.meshgrid(gu, gv, indexing="ij")
    _, idx = KDTree(uvw[:, :2]).query(np.column_stack([cu.ravel(), cv.ravel()]), k=min(k, len(uvw)))
    idx = idx.reshape(len(cu.ravel()), -1)
    n = region.points.normals[idx].mean(axis=1)
    n = np.stack([n @ chart.e_u, n @ chart.e_v, n @ chart.normal], axis=1).reshape(*shape, 3)
    arc_u = _cumulative(stretch(n[..., 0], n[..., 2]), cell, axis=0, zero=-lo[0] / cell)
    arc_s = _cumulative(stretch(n[..., 1], n[..., 2]), cell, axis=1, zero=-lo[1] / cell)
    return Development(chart, float(lo[0]), float(lo[1]), cell, arc_u, arc_s)


def stretch(n_along: np.ndarray, n_w: np.ndarray) -> np.ndarray:
    """Surface length per chart length along one chart axis: ``sqrt(1 + slope^2)`` from the normal.

    Parameters
    ----------
    n_along, n_w : (...) float64
        Components of the outward unit normal along that axis and along the chart's normal.

    Returns
    -------
    (...) float64, at least 1; slopes above :data:`MAX_SLOPE_RAD` count as that slope.
    """
    r = np.hypot(n_along, n_w)
    return r / np.maximum(n_w, math.cos(MAX_SLOPE_RAD) * np.maximum(r, 1e-12))


def _cumulative(rate: np.ndarray, cell: float, axis: int, zero: float) -> np.ndarray:
    """Trapezoidal running integral of ``rate`` along ``axis``, 0 at the fractional index ``zero``."""
    g = np.moveaxis(rate, axis, 0)
    steps = 0.5 * (g[1:] + g[:-1]) * cell
    c = np.concatenate([np.zeros((1,) + g.shape[1:]), np.cumsum(steps, axis=0)], axis=0)
    i = int(np.clip(math.floor(zero), 0, len(c) - 2))
    f = zero - i
    return np.moveaxis(c - ((1 - f) * c[i] + f * c[i + 1]), 0, axis)
