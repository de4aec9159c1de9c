"""Planners: a selected region of the surface -> tool paths (contact waypoints only).

A planner is a function ``(region, path_spec) -> list[ToolPath]``; :data:`PLANNERS` is the
registry (style guide, convention 9): a new pattern is one new file plus one
:func:`register_planner` line (with, optionally, its estimate of the raw waypoints it lays
out, which the job's waypoint budget is checked against before any path is built). Waypoints come out on the region's surface with its
smoothed outward normals; the modifiers then snap them to the reconstructed surface,
space them uniformly, attach speed and force and add approach and retract moves.

Area planners work in a 2D chart of the region: the plane through its centroid normal to
its mean outward normal, with ``u`` along the long side (or ``path_spec.angle_rad``),
developed onto the surface (:mod:`cadless.toolpath.develop`: ``(u, v)`` -> arc lengths
``(U, S)`` along the chart's rows and columns), so that the stepover between raster lines,
the spacing along them and the inset from the border are measured on the surface, not on
the projection (``path.layout: chart`` keeps the flat chart). The region's footprint in
those coordinates is rasterised (0.5 mm cells), closed over the point spacing, and eroded
by the inset (half the stepover by default, so a tool as wide as the stepover stays inside
the area). Heights and normals come from the nearest region points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cadless.errors import EmptyRegionError
from cadless.jobspec import PathSpec
from cadless.select.types import Region
from cadless.spatial import KDTree
from cadless.toolpath.develop import MAX_SLOPE_RAD, Development, develop, stretch
from cadless.toolpath.types import Chart, ToolPath, reference_x

#: Cell of the 2D footprint raster, metres.
GRID_M = 0.0005
#: The first and last raster lines are kept this far inside the footprint's border, metres.
EDGE_TOL_M = 0.001


class Planner(Protocol):
    """A selected region and the path spec -> contact-only passes over it."""

    def __call__(self, region: Region, spec: PathSpec) -> list[ToolPath]: ...


class WaypointEstimate(Protocol):
    """``(extent along, extent across the raster lines, spec) -> raw waypoints`` (an upper estimate)."""

    def __call__(self, extent_u_m: float, extent_v_m: float, spec: PathSpec) -> float: ...


def make_chart(region: Region, angle_rad: float | None) -> Chart:
    """Chart with ``u`` along the region's long side (PCA) or at ``angle_rad`` from tool x."""
    n = region.mean_normal
    o = region.points.points_m.mean(axis=0)
    x = reference_x(-n)
    x = x - (x @ n) * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    if angle_rad is None:
        d = region.points.points_m - o
        uv = np.stack([d @ x, d @ y], 1)
        evals, evecs = np.linalg.eigh(np.cov(uv.T))
        a = evecs[:, int(np.argmax(evals))]
        if a[0] < 0:
            a = -a
        e_u = a[0] * x + a[1] * y
    else:
        e_u = math.cos(angle_rad) * x + math.sin(angle_rad) * y
    e_u /= np.linalg.norm(e_u)
    return Chart(o, e_u, np.cross(n, e_u), n)


def surface_extents(region: Region, spec: PathSpec) -> tuple[float, float]:
    """The region's extent along and across the raster lines, metres, for the waypoint budget.

    The chart's extents, each stretched by the region's mean surface length per chart length
    along that axis (from the normals: about the developed extent, without developing).
    """
    chart = make_chart(region, spec.angle_rad)
    uvw = chart.to_uvw(region.points.points_m)
    ext = uvw.max(axis=0) - uvw.min(axis=0)
    if spec.layout == "chart":
        return float(ext[0]), float(ext[1])
    n = region.points.normals
    nu, nv, nw = n @ chart.e_u, n @ chart.e_v, n @ chart.normal
    return float(ext[0] * stretch(nu, nw).mean()), float(ext[1] * stretch(nv, nw).mean())


@dataclass(frozen=True, eq=False)
class Footprint:
    """The region's inner footprint in its chart: a boolean raster of allowed tool centres."""

    inner: np.ndarray  # (nu, nv) bool
    u0: float
    v0: float

    def index(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (np.round((u - self.u0) / GRID_M).astype(int), np.round((v - self.v0) / GRID_M).astype(int))

    def contains(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        i, j = self.index(u, v)
        ok = (i >= 0) & (j >= 0) & (i < self.inner.shape[0]) & (j < self.inner.shape[1])
        out = np.zeros(len(u), bool)
        out[ok] = self.inner[i[ok], j[ok]]
        return out

    def uv(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.u0 + i * GRID_M, self.v0 + j * GRID_M


def footprint(uv: np.ndarray, inset_m: float) -> Footprint:
    """Inner footprint of chart points ``uv`` (N, 2): closed over the point gaps, eroded by the inset."""
    tree = KDTree(uv)
    # Typical point spacing: the median distance to the 4th neighbour (robust to noise,
    # which makes nearest-neighbour distances misleadingly small).
    gap = float(np.median(tree.query(uv[:: max(1, len(uv) // 2000)], k=min(5, len(uv)))[0][:, -1]))
    close = 1.5 * max(gap, GRID_M)
    pad = close + 2 * GRID_M
    lo = uv.min(0) - pad
    shape = np.ceil((uv.max(0) + pad - lo) / GRID_M).astype(int) + 1
    occ = np.zeros(shape, bool)
    ij = np.round((uv - lo) / GRID_M).astype(int)
    occ[ij[:, 0], ij[:, 1]] = True
    dilated = _distance_to_false(~occ) * GRID_M <= close
    inner = _distance_to_false(dilated) * GRID_M > close + inset_m
    return Footprint(inner, float(lo[0]), float(lo[1]))


def _distance_to_false(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (cells) of each True cell to the nearest False cell.

    OpenCV's precise distance transform: the same result as scipy.ndimage's
    ``distance_transform_edt`` without importing scipy.ndimage (0.2 s) in every run.
    """
    import cv2  # start-up: OpenCV on first use

    return cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)


def lift(chart: Chart, region: Region, uv: np.ndarray, k: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """3D points and normals over chart coordinates from the k nearest region points.

    The height is the mean of the neighbours' heights, each carried to the query along its
    tangent plane (the slope its normal gives, at most :data:`~cadless.toolpath.develop.MAX_SLOPE_RAD`):
    on a steep flank the neighbours lie a millimetre or two away in the chart, and their
    plain mean would put the point off the surface, which the projection along the tilted
    normal would turn into a sideways shift of the pass.
    """
    uvw = chart.to_uvw(region.points.points_m)
    _, idx = KDTree(uvw[:, :2]).query(uv, k=min(k, len(uvw)))
    idx = np.atleast_2d(idx.T).T if idx.ndim == 1 else idx
    n = region.points.normals[idx]
    n_w = np.maximum(n @ chart.normal, math.cos(MAX_SLOPE_RAD))
    grad = -np.stack([n @ chart.e_u, n @ chart.e_v], axis=-1) / n_w[..., None]   # dw/du, dw/dv per neighbour
    w = (uvw[idx, 2] + np.einsum("qkj,qkj->qk", grad, uv[:, None, :] - uvw[idx, :2])).mean(axis=1)
    nrm = n.mean(axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return chart.to_xyz(np.column_stack([uv, w])), nrm


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (inclusive) of the True runs of a 1D mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _line(a: float, b: float, spacing: float) -> np.ndarray:
    n = max(1, int(math.ceil(abs(b - a) / spacing - 1e-9)))
    return np.linspace(a, b, n + 1)


@dataclass(frozen=True, eq=False)
class Layout:
    """Where an area planner lays its pattern out: the region's chart, developed onto the surface.

    Attributes
    ----------
    chart : Chart
    development : Development or None
        None for ``path.layout: chart`` (lengths measured in the chart plane).
    points_us : (N, 2) float64, metres
        The region's points in the layout's coordinates (developed ``(U, S)``, or chart
        ``(u, v)``).
    """

    chart: Chart
    development: Development | None
    points_us: np.ndarray

    def lift(self, region: Region, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """3D points and normals over layout coordinates (see :func:`lift`)."""
        uv = us if self.development is None else self.development.inverse(us)
        return lift(self.chart, region, uv)


def layout(region: Region, spec: PathSpec) -> Layout:
    """The region's :class:`Layout` for ``spec`` (``spec.layout``: ``surface`` or ``chart``)."""
    chart = make_chart(region, spec.angle_rad)
    uv = chart.to_uvw(region.points.points_m)[:, :2]
    if spec.layout == "chart":
        return Layout(chart, None, uv)
    dev = develop(chart, region)
    return Layout(chart, dev, dev.forward(uv))


def raster_lines(fp: Footprint, spec: PathSpec, label: str) -> list[np.ndarray]:
    """The raster lines over a footprint: (K, 2) layout points each, ``stepover`` apart, in order.

    Every line runs along ``u`` (the first coordinate) in the same direction; a line crossing a
    gap of the footprint keeps its pieces in one array (the jump is split off later, where
    projection finds no surface or the step is long).
    """
    cols = np.flatnonzero(fp.inner.any(axis=0))
    if len(cols) == 0:
        raise EmptyRegionError(f"area {label}: narrower than twice the inset "
                               f"({spec.inset_m * 1e3:.1f} mm); nothing to cover with a zigzag")
    v_lo, v_hi = fp.v0 + cols[0] * GRID_M, fp.v0 + cols[-1] * GRID_M
    # The footprint's border is ragged by the depth noise: keep the outer lines 1 mm inside.
    if v_hi - v_lo > 4 * EDGE_TOL_M:
        v_lo, v_hi = v_lo + EDGE_TOL_M, v_hi - EDGE_TOL_M
    n_lines = max(1, int(math.ceil((v_hi - v_lo) / spec.stepover_m - 1e-6)) + 1)
    vs = np.linspace(v_lo, v_hi, n_lines) if n_lines > 1 else np.array([(v_lo + v_hi) / 2])
    lines = []
    for v in vs:
        j = int(round((v - fp.v0) / GRID_M))
        runs = _runs(fp.inner[:, j])
        longest = max((e - a for a, e in runs), default=0)
        # drop fragments shorter than a step (noise on the border), unless nothing else is there
        runs = [(a, e) for a, e in runs if (e - a) * GRID_M >= spec.point_spacing_m or e - a == longest]
        if not runs:
            continue
        us = np.concatenate([_line(fp.u0 + a * GRID_M, fp.u0 + b * GRID_M, spec.point_spacing_m)
                             for a, b in runs])
        lines.append(np.column_stack([us, np.full(len(us), v)]))
    return lines


def plan_zigzag(region: Region, spec: PathSpec) -> list[ToolPath]:
    """Zigzag raster: lines ``stepover`` apart along ``u``, measured on the surface.

    ``spec.order``: ``snake`` joins the lines into one pass, alternating direction;
    ``raster`` makes every line its own pass, all in the same direction.
    """
    lay = layout(region, spec)
    lines = raster_lines(footprint(lay.points_us, spec.inset_m), spec, region.label)
    if spec.order == "raster":
        return [ToolPath.contact_only(*lay.lift(region, line), region.label) for line in lines]
    snake = [line[::-1] if k % 2 else line for k, line in enumerate(lines)]
    pts, nrm = lay.lift(region, np.vstack(snake))
    return [ToolPath.contact_only(pts, nrm, region.label)]


def plan_spot(region: Region, spec: PathSpec) -> list[ToolPath]:
    """Spot coverage: an Archimedean spiral from the region's centre, ``stepover`` per turn."""
    lay = layout(region, spec)
    uv = lay.points_us
    fp = footprint(uv, spec.inset_m)
    ii, jj = np.nonzero(fp.inner)
    if len(ii) == 0:
        return [ToolPath.contact_only(*lay.lift(region, uv.mean(axis=0, keepdims=True)), region.label)]
    cu, cv = fp.uv(ii, jj)
    centre = np.array([cu.mean(), cv.mean()])
    r_max = float(np.sqrt((cu - centre[0]) ** 2 + (cv - centre[1]) ** 2).max())
    b = spec.stepover_m / (2 * math.pi)
    theta, out = 0.0, [centre]
    while b * theta <= r_max:
        r = b * theta
        theta += spec.point_spacing_m / math.hypot(r, b) if r > spec.point_spacing_m else 2 * math.pi / 6
        r = b * theta
        out.append(centre + r * np.array([math.cos(theta), math.sin(theta)]))
    q = np.array(out)
    q = q[fp.contains(q[:, 0], q[:, 1]) | (np.arange(len(q)) == 0)]
    return [ToolPath.contact_only(*lay.lift(region, q), region.label)]


def plan_edge(region: Region, spec: PathSpec) -> list[ToolPath]:
    """Follow an edge polyline; normals are the mean of the region's normals nearby (the bisector)."""
    line = region.polyline_m
    if line is None or len(line) < 2:
        raise EmptyRegionError(f"area {region.label}: the edge planner needs an edge polyline")
    nb = KDTree(region.points.points_m).query_ball_point(line, 0.004)
    nrm = np.array([region.points.normals[i].mean(0) if len(i) else region.mean_normal for i in nb])
    return [ToolPath.contact_only(line, nrm, region.label)]


def raster_waypoints(extent_u_m: float, extent_v_m: float, spec: PathSpec) -> float:
    """Zigzag: lines ``extent_v / stepover + 1`` of ``extent_u / spacing + 1`` points."""
    return (extent_v_m / spec.stepover_m + 1) * (extent_u_m / spec.point_spacing_m + 1)


def spiral_waypoints(extent_u_m: float, extent_v_m: float, spec: PathSpec) -> float:
    """Spot: the disc area over ``stepover x spacing`` plus its circumference over the spacing."""
    r = 0.5 * math.hypot(extent_u_m, extent_v_m)
    return math.pi * r * r / (spec.stepover_m * spec.point_spacing_m) + 2 * math.pi * r / spec.point_spacing_m


def perimeter_waypoints(extent_u_m: float, extent_v_m: float, spec: PathSpec) -> float:
    """Edge: the perimeter over the spacing."""
    return 2 * (extent_u_m + extent_v_m) / spec.point_spacing_m


#: Path patterns; ``edge`` is used for ``edges`` areas (see :func:`register_planner`).
PLANNERS: dict[str, Planner] = {
    "zigzag": plan_zigzag,
    "spot": plan_spot,
    "edge": plan_edge,
}
#: Waypoint estimates by pattern; a pattern without one is estimated as a raster.
ESTIMATES: dict[str, WaypointEstimate] = {
    "zigzag": raster_waypoints,
    "spot": spiral_waypoints,
    "edge": perimeter_waypoints,
}


def register_planner(name: str, planner: Planner, estimate: WaypointEstimate | None = None) -> None:
    """Register path pattern ``name`` (``path: {pattern: NAME}`` in a job)."""
    PLANNERS[name] = planner
    if estimate is not None:
        ESTIMATES[name] = estimate


def estimate_raw_waypoints(extent_u_m: float, extent_v_m: float, spec: PathSpec) -> int:
    """Waypoints a planner lays out over a region before resampling (an upper estimate).

    Parameters
    ----------
    extent_u_m, extent_v_m : float, metres
        The region's extent along and across the raster lines (for ``spot``: any two
        perpendicular extents of the spiral's disc).
    spec : PathSpec

    Returns
    -------
    int
        The pattern's estimate (:data:`ESTIMATES`; a raster's by default), rounded up, plus one.
    """
    u, v = max(extent_u_m, 0.0), max(extent_v_m, 0.0)
    n = ESTIMATES.get(spec.pattern, raster_waypoints)(u, v, spec)
    return int(math.ceil(n)) + 1
