"""Fast clearance queries of the cell model: bounds per group of spheres first, the exact distance only near the scene.

:meth:`cadless.robot.cellmodel.CellModel.clearance` measures every sphere of the robot
against the scene for tens of thousands of configurations per job; most spheres (the
upper arm over a part on the table, the tool high above it on a travel) are far beyond
the cutoff. This module proves that cheaply and measures only the rest, with the same
arithmetic as the plain definition (:meth:`CellModel.clearance_reference`), so that the
result is the same number for every configuration (on the recorded calls of three
four-area jobs equal to the last bit but one value, whose forward kinematics rounds in its
last bit; within 1e-9 m with the same body and object on random configurations:
tests/robot/test_cellquery.py):

* the spheres of each DH frame are split into small groups (at most
  :data:`GROUP_SIZE`), each with a bounding sphere; per configuration the group's centre
  alone is moved and tested against each object with a margin of the group's spread:
  above the map's top by the reach, outside the map's near cells (a summed-area table of
  the cells whose distance layer is below the reach), beyond a lower bound of the map
  distance (:class:`MapBounds`), beyond the table plane or the keep-out boxes by the
  cutoff. A group so proven far gives exactly what the plain definition gives it (the
  cutoff, or the capped reach less the radius), without moving its spheres;
* the spheres of the other groups are moved (the same batched product as
  :meth:`CellModel.sphere_centers`), and each is tested once more on its own cell and
  level (:class:`MapBounds`) before the exact layered distance
  (:func:`cadless.robot.cellmodel._heightmap_distance`, unchanged) is evaluated;
* as only the smallest value per configuration is returned, the groups are measured in
  two rounds: the group of the smallest lower bound first, then only the groups (and
  spheres) whose bound does not exceed the smallest value so found.

Every proof keeps a margin of :data:`BOUND_MARGIN_M` (1 um, above the float32 rounding of
the distance layers); a proven-far sphere's value is only ever one the plain definition
clamps to the cutoff too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Spheres per group (a bounding sphere per group and configuration is tested first):
#: small enough that a group's spread (a few centimetres) rarely brings it within the
#: cutoff when its spheres are not, large enough that the tests per group cost less than
#: moving the spheres (184 spheres of the UR5e with tool and camera: 28 groups).
GROUP_SIZE = 8
#: Margin (metres) of every far proof: above the float32 rounding of the distance layers
#: (6e-9 m at 0.1 m) and the float64 rounding of the sums.
BOUND_MARGIN_M = 1e-6
#: Configurations measured at once (keeps the per-sphere arrays within the CPU caches).
CHUNK = 1024


@dataclass(frozen=True, eq=False)
class SphereGroups:
    """Groups of spheres on one DH frame each, with a bounding sphere.

    Attributes
    ----------
    frame : (G,) int
        DH frame of the group.
    centers_m : (G, 3) float64, metres, in that frame
        Centre of the group's bounding sphere.
    spread_m : (G,) float64, metres
        Largest distance of a member's centre from the group's centre.
    radius_m : (G,) float64, metres
        Largest radius of a member.
    members : (G, K) int
        Sphere indices, padded with -1.
    """

    frame: np.ndarray
    centers_m: np.ndarray
    spread_m: np.ndarray
    radius_m: np.ndarray
    members: np.ndarray


def sphere_groups(frame: np.ndarray, centers_m: np.ndarray, radii_m: np.ndarray,
                  size: int = GROUP_SIZE) -> SphereGroups:
    """Split the spheres of each frame into groups of at most ``size`` (halving along the
    longest side of their bounding box)."""
    groups: list[np.ndarray] = []

    def split(idx: np.ndarray) -> None:
        if len(idx) <= size:
            groups.append(idx)
            return
        c = centers_m[idx]
        axis = int(np.argmax(c.max(0) - c.min(0)))
        order = idx[np.argsort(c[:, axis], kind="stable")]
        split(order[:len(order) // 2])
        split(order[len(order) // 2:])

    for k in np.unique(frame):
        split(np.flatnonzero(frame == k))
    members = np.full((len(groups), size), -1)
    cen = np.zeros((len(groups), 3))
    spread, rad = np.zeros(len(groups)), np.zeros(len(groups))
    for g, idx in enumerate(groups):
        members[g, :len(idx)] = idx
        lo, hi = centers_m[idx].min(0), centers_m[idx].max(0)
        cen[g] = (lo + hi) / 2
        spread[g] = float(np.linalg.norm(centers_m[idx] - cen[g], axis=1).max())
        rad[g] = float(radii_m[idx].max())
    return SphereGroups(np.array([frame[g[0]] for g in groups]), cen, spread, rad, members)


@dataclass(frozen=True, eq=False)
class MapBounds:
    """Lower bounds of :func:`cadless.robot.cellmodel._heightmap_distance` on one map.

    Attributes
    ----------
    near_sum : (rows + 1, cols + 1) int32
        Summed-area table of the cells whose lowest distance layer is below the reach
        (elsewhere every point is at the reach: the plain definition skips it).
    level_bound : (L, rows, cols) float32, metres
        For a point in the cell at or above level ``t`` (``floor + t cell``), a lower bound
        of the smallest layered distance over the levels below it: the value at the level's
        own height (each level's term grows with the height), rounded down.
    suffix_bound : (L, rows, cols) float32, metres
        Smallest ``level_bound`` at levels ``t`` and above (for a group whose lowest point
        is at level ``t``).
    floor_m, top_m, cell_m : float, metres
    origin_m : (2,) float64, metres
    reach_m : float, metres
        Cap of the map distance (the cutoff plus the largest sphere radius).
    """

    near_sum: np.ndarray
    level_bound: np.ndarray
    suffix_bound: np.ndarray
    floor_m: float
    top_m: float
    cell_m: float
    origin_m: np.ndarray
    reach_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.level_bound.shape[1:]


def map_bounds(heights_m: np.ndarray, origin_m: np.ndarray, cell_m: float, layers: np.ndarray,
               reach_m: float) -> MapBounds | None:
    """The :class:`MapBounds` of a height map and its distance layers; None for an empty one."""
    if not len(layers):
        return None
    top = float(heights_m.max())
    floor = top - (len(layers) - 1) * cell_m
    near = (layers[0] < reach_m).astype(np.int32)       # the plain definition's test, as it writes it
    near_sum = np.zeros((near.shape[0] + 1, near.shape[1] + 1), np.int32)
    near_sum[1:, 1:] = near.cumsum(0).cumsum(1)
    n_lv = len(layers)
    span = min(int(math.ceil(reach_m / cell_m)) + 1, n_lv)
    z = floor + np.arange(n_lv) * cell_m
    level = np.full(layers.shape, reach_m)
    for t in range(n_lv):
        for k in range(max(0, t - span + 1), t + 1):
            term = np.sqrt(layers[k].astype(np.float64) ** 2 + (z[t] - z[k]) ** 2)
            np.minimum(level[t], term, out=level[t])
    level32 = _round_down32(level)
    suffix = np.minimum.accumulate(level32[::-1], axis=0)[::-1].copy()
    return MapBounds(near_sum, level32, suffix, floor, top, float(cell_m), np.asarray(origin_m, float), float(reach_m))


def _round_down32(x: np.ndarray) -> np.ndarray:
    y = x.astype(np.float32)
    return np.where(y.astype(np.float64) > x, np.nextafter(y, np.float32(-np.inf)), y)


def group_far_from_map(b: MapBounds, centers_m: np.ndarray, spread_m: np.ndarray, need_m: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which groups are proven far from a map, per configuration.

    Parameters
    ----------
    b : MapBounds
    centers_m : (N, G, 3) float64, metres, base frame
        The groups' centres.
    spread_m : (G,) float64, metres
    need_m : (G,) float64, metres
        Map distance a group's sphere centres must keep to be far (the cutoff plus the
        group's largest radius), inf where only the reach proof applies.

    Returns
    -------
    at_reach : (N, G) bool
        Every member's map distance is the reach (the plain definition skips it).
    beyond : (N, G) bool
        Every member's map distance is at least ``need_m`` (plus the margin).
    lower_m : (N, G) float64, metres
        A lower bound of every member's map distance (-inf where none is known).
    """
    rows, cols = b.shape
    shape = centers_m.shape[:2]
    z_lo = (centers_m[..., 2] - spread_m).ravel()
    at_reach = z_lo >= b.top_m + b.reach_m + BOUND_MARGIN_M
    beyond = np.zeros(at_reach.shape, bool)
    low = np.full(at_reach.shape, -np.inf)
    idx = np.flatnonzero(~at_reach)                       # the rest only for the groups below the top
    gi = idx % shape[1]
    sp, z_lo = spread_m[gi], z_lo[idx]
    u = (centers_m[..., :2].reshape(-1, 2)[idx] - b.origin_m) / b.cell_m + 0.5
    half = (sp / b.cell_m)[:, None]
    lo = np.minimum(np.maximum(np.floor(u - half).astype(np.int64) - 1, 0), (cols, rows))
    hi = np.minimum(np.maximum(np.floor(u + half).astype(np.int64) + 2, 0), (cols, rows))
    s = b.near_sum
    near = s[hi[:, 1], hi[:, 0]] - s[lo[:, 1], hi[:, 0]] - s[hi[:, 1], lo[:, 0]] + s[lo[:, 1], lo[:, 0]]
    at_reach[idx] = (lo[:, 0] >= hi[:, 0]) | (lo[:, 1] >= hi[:, 1]) | (near == 0)
    ij = np.floor(u).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
    t = np.minimum(np.maximum(np.floor((z_lo - b.floor_m) / b.cell_m).astype(np.int64) - 1, 0),
                   len(b.suffix_bound) - 1)
    bound = b.suffix_bound[t, np.minimum(np.maximum(ij[:, 1], 0), rows - 1),
                           np.minimum(np.maximum(ij[:, 0], 0), cols - 1)].astype(np.float64)
    # V(t, cell) is 1-Lipschitz over the cells' centres; a member's cell centre lies within
    # its spread plus a cell's diagonal of the group centre's.
    lower = bound - sp - math.sqrt(2.0) * b.cell_m
    known = inside & (z_lo >= b.floor_m + BOUND_MARGIN_M)
    beyond[idx] = known & (lower >= need_m.ravel()[idx] + BOUND_MARGIN_M)
    # A member inside the solid has the depth below its cell's top as its value, which the
    # levels do not bound; its levels' value is at most a cell there, so a bound above a
    # cell excludes it, and below that the depth is at least the height under the top.
    lower = np.where(lower > 1.01 * b.cell_m + BOUND_MARGIN_M, lower, np.minimum(lower, z_lo - b.top_m))
    low[idx] = np.where(known, lower, -np.inf)
    return at_reach.reshape(shape), beyond.reshape(shape), low.reshape(shape)


def sphere_map_lower(b: MapBounds, heights_m: np.ndarray, layers: np.ndarray, points_m: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Lower bounds (metres) of :func:`cadless.robot.cellmodel._heightmap_distance` at points,
    on their own cell and level.

    Returns
    -------
    lower_m : (P,) float64, metres
    exact : (P,) bool
        Where ``lower_m`` is the plain definition's value itself, bit for bit: the reach
        (its own far tests: above the map's top by the reach, outside the map, no cell of
        the lowest layer within the reach, or below the lowest level outside the solid) or
        the depth below the surface (a point inside the solid).
    """
    rows, cols = b.shape
    z = points_m[:, 2]
    lower = np.full(len(points_m), b.reach_m)
    exact = np.ones(len(points_m), bool)
    ij = np.round((points_m[:, :2] - b.origin_m) / b.cell_m).astype(int)
    ok = (z < b.top_m + b.reach_m) & (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
    idx = np.flatnonzero(ok)
    r, c = ij[idx, 1], ij[idx, 0]
    idx = idx[layers[0][r, c] < b.reach_m]            # the plain definition's test, as it writes it
    r, c, zi = ij[idx, 1], ij[idx, 0], z[idx]
    h = heights_m[r, c]
    inside = np.isfinite(h) & (zi < h)
    t = np.clip(np.floor((zi - b.floor_m) / b.cell_m).astype(int), -1, len(layers) - 1)
    # Below the lowest level (and not inside): no level is below the point, the value is the reach.
    # Each level's term grows with the height above the level's own: by the square of
    # the height over the band's bottom at least ((a + b)^2 >= a^2 + b^2).
    above = np.maximum(zi - (b.floor_m + np.maximum(t, 0) * b.cell_m), 0.0)
    bound = np.where(t >= 0, np.minimum(np.hypot(b.level_bound[np.maximum(t, 0), r, c].astype(np.float64), above),
                                        b.reach_m), b.reach_m)
    lower[idx] = np.where(inside, zi - h, bound)
    exact[idx] = inside | (t < 0)
    return lower, exact


def segment_min(out: np.ndarray, keys: np.ndarray, values: np.ndarray) -> None:
    """``out[k] = min(out[k], values[keys == k])`` in place, for non-decreasing ``keys``."""
    if not len(keys):
        return
    start = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    k = keys[start]
    out[k] = np.minimum(out[k], np.minimum.reduceat(values, start))


def segment_first_min(keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(P,) bool: the first smallest value of each run of equal (non-decreasing) ``keys``."""
    out = np.zeros(len(keys), bool)
    if not len(keys):
        return out
    start = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    run = np.cumsum(np.r_[True, keys[1:] != keys[:-1]]) - 1
    at_min = values == np.minimum.reduceat(values, start)[run]
    first = np.flatnonzero(at_min)
    out[first[np.r_[True, run[first][1:] != run[first][:-1]]]] = True
    return out


@dataclass(frozen=True, eq=False)
class QueryPlan:
    """What :meth:`cadless.robot.cellmodel.CellModel.clearance` precomputes once per model.

    Attributes
    ----------
    groups : SphereGroups
    bounds : tuple of (MapBounds or None)
        Per height map (workpiece, rest of the scene); None for an empty map.
    reach_m : float, metres
        Cap of the map distances (the cutoff plus the largest sphere radius).
    template : (2, 4, S) float64, metres
        ``[contact?, object, sphere]``: the value of a sphere proven far, as the plain
        definition gives it.
    uniform : bool
        Every template value is the cutoff (then only the measured values below it compete).
    sphere_need_m, group_need_m : (2, 2, S) and (2, 2, G) float64, metres
        ``[map, contact?]``: map distance a sphere's (group's) centre must keep to be far
        with the cutoff as its value; inf where only the plain definition's own far tests
        (the reach) may skip it.
    always : (G,) bool
        Groups measured against the workpiece in every contact configuration.
    all_tip, all_base : (G,) bool
        Groups of pad spheres only (not measured against the workpiece in contact), of
        base spheres only (not measured against the table).
    has_pad : (G,) bool
        Groups with spheres of the tool's body behind the pad (their contact values have
        no map bound).
    """

    groups: SphereGroups
    bounds: tuple
    reach_m: float
    template: np.ndarray
    uniform: bool
    sphere_need_m: np.ndarray
    group_need_m: np.ndarray
    always: np.ndarray
    all_tip: np.ndarray
    all_base: np.ndarray
    has_pad: np.ndarray
