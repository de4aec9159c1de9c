"""Collision model of the cell: the UR5e, its tool and camera as spheres; the scene as height maps.

The robot is a set of spheres rigidly attached to the DH frames of
:mod:`cadless.robot.kinematics` (the links' capsules from the DH table and the UR5e's
published housing sizes, the tool cylinder of the job's ``tool:`` section, the camera box
of ``cam2flange``), the scene a signed distance on height maps (the workpiece, and
anything else the scan saw above the table) plus the table plane and keep-out boxes.

Why spheres and height maps, and not MuJoCo's or coal's mesh collision (written here):
planning checks tens of thousands of configurations (every interpolation step of every
move of every candidate route), and the check must stay within a fraction of a second on
2 cores. One MuJoCo ``mj_collision`` of the capsule arm against a height field or a few
hundred boxes costs 0.7-7 ms once the tool is near the part (measured: the contacts of
every cell within the margin), 20-200x too slow. A sphere model against a distance on a
height map is the standard of fast arm planners (CHOMP, cuRobo: spheres against a
Euclidean distance field) and vectorises over all configurations at once with numpy.
The spheres lie inside the true shapes by at most :attr:`CellModel.model_error_m`, which
the checker adds to the clearance asked for. A height map is exact for a part resting on
the table without overhangs (what the scan of a part on a table sees); an overhang is
filled down to the table, which errs on the safe side.

:meth:`CellModel.robot_clearance` is the small API other stages use (scan-view
planning): the clearance of whole-robot configurations, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_points, check_transform
from cadless.robot.cellquery import (BOUND_MARGIN_M, CHUNK, QueryPlan, group_far_from_map, map_bounds,
                                     segment_first_min, segment_min, sphere_groups,
                                     sphere_map_lower)
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.robot.mount import CAMERA_HALF_SIZE_M, camera_housing_spheres

#: Bodies of the sphere model (the index is ``Spheres.body``).
BODIES = ("base", "shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3", "tool", "camera")
TOOL_BODY = BODIES.index("tool")
#: Objects of the scene (the index of :meth:`CellModel.clearance`'s ``obj``).
OBJECTS = ("workpiece", "scene", "table", "keep-out box")
PART, OTHER, TABLE, KEEPOUT = range(4)

#: UR5e capsules per DH frame (frame ``k``: after joint ``k``), frame coordinates, metres:
#: ``(frame, body, p0, p1, radius)``. From the DH table (a2 = -0.425, a3 = -0.3922,
#: d4 = 0.1333, d5 = 0.0997, d6 = 0.0996) and the arm's offsets along the joint axes
#: (shoulder 0.138 m, elbow -0.131 m: the upper arm lies 0.138 m, the forearm 0.007 m
#: out along z1); radii of the housings (size-3 joints 60 mm, wrists 45 mm) and tubes.
UR5E_CAPSULES = (
    (1, "shoulder", (0.0, -0.07, 0.0), (0.0, 0.0, 0.0), 0.060),
    (1, "shoulder", (0.0, 0.0, -0.06), (0.0, 0.0, 0.138), 0.060),
    (2, "upper_arm", (0.425, 0.0, 0.138), (0.0, 0.0, 0.138), 0.050),
    (2, "upper_arm", (0.0, 0.0, 0.138), (0.0, 0.0, 0.0), 0.050),
    (3, "forearm", (0.3922, 0.0, 0.007), (0.0, 0.0, 0.007), 0.040),
    (3, "wrist_1", (0.0, 0.0, 0.007), (0.0, 0.0, 0.1333), 0.045),
    (4, "wrist_2", (0.0, 0.0, -0.03), (0.0, 0.0, 0.0997), 0.045),
    (5, "wrist_3", (0.0, 0.0, -0.03), (0.0, 0.0, 0.0996 - 0.045), 0.045),
)


#: Thickness of the pad's contact layer (metres): what the tool's compliance and the scan
#: leave between the planned TCP on the surface and the true one. Under force control the
#: tool's compliant axis is pressed in by the setpoint over its spring (10 N default on the
#: 3000 N/m of :class:`cadless.robot.execution.mjcf.MujocoConfig`: 3.3 mm, so the housing
#: sits that much nearer the surface than planned), and the reconstructed surface under the
#: pad is off the true one by the fused depth noise (3 sigma of the D415 at 0.5 m, 0.4 mm a
#: view: about 1.2 mm): 4.5 mm, rounded up to 5 mm. A step or a concave corner that reaches
#: farther up the tool than this (and the contact clearance) is a collision of the tool.
PAD_LAYER_M = 0.005
#: Half a cell's diagonal (in cells): how much nearer than the cells' squares the layered
#: distance of a height map may place a surface (:func:`layered_distance`).
HALF_DIAGONAL = 0.7072
#: How much nearer than its points (in cells) MuJoCo's height field of the same map may
#: place a steep face: linear from the edge cell's centre (the point anywhere in that
#: cell) down to the next one's. The pad's contact layer of the simulated execution's
#: collision model is this much thicker (:func:`contact_layer_m`; the planner's check
#: measures the tool's body to the workpiece's points instead, :meth:`CellModel.clearance`).
PAD_MAP_CELLS = 2 * HALF_DIAGONAL
#: Map clearances (metres) of the tool's body in a contact pass below which its distance is
#: measured to the workpiece's points (:meth:`CellModel.clearance`): above the contact
#: clearance and the model's error (2 + 5 mm) with the map's error (two cells) to spare;
#: above it the map's own (smaller, so safe) value is kept.
POINTS_BELOW_M = 0.020
#: Spheres of the tool's first body layer behind the pad (metres): half the coarse ones, so
#: that the body's bottom rim, a few millimetres over the surface by design, is modelled
#: to within (sqrt 2 - 1) of it (2.1 mm) rather than 4.1 mm.
PAD_BODY_SPHERE_M = 0.005


@dataclass(frozen=True)
class ToolGeometry:
    """The tool as a cylinder along tool z behind the TCP (job ``tool:`` section).

    Attributes
    ----------
    radius_m : float, metres
        Cylinder radius (a round pad: the tool is symmetric about its axis).
    length_m : float, metres
        Length from the TCP back towards the flange; the rest up to the flange is a
        shaft of ``shaft_radius_m``.
    shaft_radius_m : float, metres
    pad_m : float, metres
        Thickness of the pad's contact layer: the slice of the cylinder from the TCP back
        along tool z that may touch the workpiece during a contact pass
        (:data:`PAD_LAYER_M`); the rest of the tool is held clear of the workpiece there
        like every other body.
    """

    radius_m: float = 0.020
    length_m: float = 0.100
    shaft_radius_m: float = 0.015
    pad_m: float = PAD_LAYER_M

    def check(self) -> ToolGeometry:
        for name in ("radius_m", "length_m", "shaft_radius_m", "pad_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v < 1.0):
                raise InputError(f"tool {name}: expected 0 < value < 1 m, got {v}")
        if self.pad_m >= self.length_m:
            raise InputError(f"tool pad_m: the pad's contact layer ({self.pad_m} m) must be thinner than the "
                             f"tool ({self.length_m} m)")
        return self


@dataclass(frozen=True, eq=False)
class Spheres:
    """Spheres rigidly attached to the robot's frames.

    Attributes
    ----------
    frame : (S,) int
        DH frame each sphere moves with (0 base .. 6 flange).
    centers_m : (S, 3) float64, metres, in that frame
    radii_m : (S,) float64, metres
    body : (S,) int
        Index into :data:`BODIES`.
    tip : (S,) bool
        Spheres of the pad's contact layer (they may touch the workpiece during a contact
        pass; :attr:`ToolGeometry.pad_m`).
    pad_body : (S,) bool or None
        Spheres of the tool behind the pad layer that are measured against the workpiece
        during a contact pass with their own error, ``pad_body_error_m``, instead of the
        model's largest one (they sit a pad layer over the surface by design).
    pad_body_error_m : float, metres
    """

    frame: np.ndarray
    centers_m: np.ndarray
    radii_m: np.ndarray
    body: np.ndarray
    tip: np.ndarray
    pad_body: np.ndarray | None = None
    pad_body_error_m: float = 0.0


def capsule_spheres(p0: np.ndarray, p1: np.ndarray, radius_m: float, error_m: float) -> tuple[np.ndarray, float]:
    """Spheres of one radius along a segment whose union lies within ``error_m`` of the capsule.

    Returns the (K, 3) centres and the sphere radius (the capsule's).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    # Between two spheres spaced s apart the union dips by r - sqrt(r^2 - s^2 / 4).
    spacing = 2 * math.sqrt(max(radius_m ** 2 - (radius_m - error_m) ** 2, 1e-12))
    n = max(1, int(math.ceil(length / spacing))) + 1
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0), radius_m


def cylinder_spheres(radius_m: float, length_m: float, sphere_m: float, start_m: float = 0.0) -> np.ndarray:
    """(K, 4) centres and radii filling a cylinder along -z from z = -start (0: the TCP) to -length.

    Rings of spheres of radius ``sphere_m`` on the circle of radius ``radius - sphere_m``
    and one sphere on the axis, spaced ``sphere_m`` apart along the axis; the union lies
    within about ``0.41 sphere_m`` of the cylinder at its rims, ``0.14 sphere_m`` elsewhere.
    """
    span = length_m - start_m
    rho = min(sphere_m, radius_m, span / 2)
    ring = radius_m - rho
    n_ring = max(1, int(math.ceil(2 * math.pi * ring / rho))) if ring > 1e-6 else 0
    zs = -start_m - np.linspace(rho, span - rho, max(2, int(math.ceil((span - 2 * rho) / rho)) + 1))
    ang = np.arange(n_ring) * 2 * math.pi / max(n_ring, 1)
    rows = []
    for z in zs:
        rows.append((0.0, 0.0, z, rho))
        rows += [(ring * math.cos(a), ring * math.sin(a), z, rho) for a in ang]
    return np.array(rows)


def disc_spheres(radius_m: float, sphere_m: float, z_m: float) -> np.ndarray:
    """(K, 4) centres and radii of one layer of spheres of radius ``sphere_m`` at height
    ``z_m`` filling a disc of ``radius_m`` about the z axis: rings ``2 sphere_m`` apart
    from ``radius - sphere_m`` inwards, and one sphere on the axis (the layer's union
    reaches the disc's rim and lies within ``(sqrt 2 - 1) sphere_m`` of a cylinder of
    height ``2 sphere_m`` at its rims)."""
    rho = min(sphere_m, radius_m)
    rows = [(0.0, 0.0, z_m, rho)]
    ring = radius_m - rho
    while ring > 1e-6:
        n = max(3, int(math.ceil(2 * math.pi * ring / rho)))
        rows += [(ring * math.cos(a), ring * math.sin(a), z_m, rho) for a in np.arange(n) * 2 * math.pi / n]
        ring -= 2 * rho
    return np.array(rows)


def contact_layer_m(tool: ToolGeometry, cell_m: float) -> float:
    """Thickness (metres) of the pad's contact layer as a check against MuJoCo's height field
    of ``cell_m`` cells sees it: ``tool.pad_m`` plus :data:`PAD_MAP_CELLS` cells (at most
    half the tool's length)."""
    return min(tool.check().pad_m + PAD_MAP_CELLS * float(cell_m), 0.5 * tool.length_m)


def robot_spheres(tcp2flange: np.ndarray, tool: ToolGeometry = ToolGeometry(), cam2flange: np.ndarray | None = None,
                  error_m: float = 0.002) -> tuple[Spheres, float]:
    """The sphere model of the UR5e with its tool and camera, and the model's error bound.

    Parameters
    ----------
    tcp2flange : (4, 4) float64
    tool : ToolGeometry
    cam2flange : (4, 4) float64, optional
        Hand-eye calibration; None: no camera on the flange.
    error_m : float, metres
        How far inside the capsules the spheres may lie (sets their spacing).

    Returns
    -------
    spheres : Spheres
    model_error_m : float
        The largest distance by which the spheres may lie inside the true shapes.
    """
    t = check_transform(tcp2flange, "tcp2flange")
    tool = tool.check()
    rows: list[tuple[int, float, float, float, float, int, bool]] = []
    for frame, body, p0, p1, r in UR5E_CAPSULES:
        c, rad = capsule_spheres(np.array(p0), np.array(p1), r, error_m)
        rows += [(frame, *x, rad, BODIES.index(body), False) for x in c]
    # The tool: a cylinder behind the TCP, then a shaft to the flange (flange frame). Only
    # the pad's contact layer (the first pad_m) may touch the workpiece in a contact pass:
    # one layer of spheres reaching from the TCP past it (tip; checked against the rest of
    # the scene), then the body from pad_m back, its first layer of finer spheres.
    sphere = min(0.010, tool.radius_m, tool.length_m / 2)
    fine = min(PAD_BODY_SPHERE_M, sphere, (tool.length_m - tool.pad_m) / 2)
    parts = [(disc_spheres(tool.radius_m, sphere, -sphere), True),
             (disc_spheres(tool.radius_m, fine, -tool.pad_m - fine), False)]
    if tool.length_m - tool.pad_m - fine > 2 * sphere:
        parts.append((cylinder_spheres(tool.radius_m, tool.length_m, sphere, tool.pad_m + fine), False))
    for cyl, tip in parts:
        pts = cyl[:, :3] @ t[:3, :3].T + t[:3, 3]
        rows += [(6, *p, r, TOOL_BODY, tip) for p, r in zip(pts, cyl[:, 3])]
    back = t[:3, 3] - tool.length_m * t[:3, 2]
    if np.linalg.norm(back) > tool.shaft_radius_m:
        c, rad = capsule_spheres(np.zeros(3), back, tool.shaft_radius_m, error_m)
        rows += [(6, *x, rad, TOOL_BODY, False) for x in c]
    if cam2flange is not None:
        c_fl, cam_r = camera_housing_spheres(cam2flange)
        rows += [(6, *p, cam_r, BODIES.index("camera"), False) for p in c_fl]
    a = np.array([r[:5] for r in rows])
    body = np.array([r[5] for r in rows])
    tip = np.array([r[6] for r in rows], dtype=bool)
    # The tool body's bottom rim, behind the pad: (sqrt 2 - 1) of its fine spheres.
    sph = Spheres(a[:, 0].astype(int), a[:, 1:4], a[:, 4], body, tip, (body == TOOL_BODY) & ~tip,
                  max(error_m, (math.sqrt(2) - 1) * fine))
    # Rims of the tool cylinder: sqrt(2) rho - rho; the camera's corners: its half height.
    return sph, max(error_m, (math.sqrt(2) - 1) * sphere, 0.5 * CAMERA_HALF_SIZE_M[2])


@dataclass(frozen=True, eq=False)
class HeightMap:
    """The highest surface point per cell of a regular xy grid (base frame); the solid is below it.

    Attributes
    ----------
    heights_m : (rows, cols) float64, metres, base z; ``-inf`` where nothing was seen
    origin_m : (2,) float64, metres
        xy of the centre of cell ``[0, 0]``; cell ``[r, c]`` is at ``origin + cell * (c, r)``.
    cell_m : float, metres
    """

    heights_m: np.ndarray
    origin_m: np.ndarray
    cell_m: float

    @property
    def top_m(self) -> float:
        """Highest point, metres (``-inf`` for an empty map)."""
        return float(self.heights_m.max()) if self.heights_m.size else -math.inf


def heightmap_from_points(points_base: np.ndarray, cell_m: float, origin_m: np.ndarray, shape: tuple[int, int],
                          floor_z_m: float) -> HeightMap:
    """The height map of points above ``floor_z_m`` on a grid; cells without points but
    between seen cells (a hole of one cell in the reconstruction) take their neighbours' height."""
    import cv2  # local: as the rest of the planner's image maths (scipy.ndimage would cost 0.3 s of start-up)

    h = np.full(shape, -np.inf)
    p = np.asarray(points_base, float).reshape(-1, 3)
    p = p[p[:, 2] > floor_z_m]
    if len(p):
        ij = np.round((p[:, :2] - origin_m) / cell_m).astype(int)
        keep = (ij[:, 0] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[0])
        np.maximum.at(h, (ij[keep, 1], ij[keep, 0]), p[keep, 2])
        seen = np.isfinite(h)
        filled = cv2.dilate(np.where(seen, h, -1e9), np.ones((3, 3), np.uint8))
        mask = seen.astype(np.uint8)
        inside = ~seen & (cv2.dilate(mask, np.ones((3, 1), np.uint8)) > 0) \
            & (cv2.dilate(mask, np.ones((1, 3), np.uint8)) > 0)
        h = np.where(inside & (filled > -1e8), filled, h)
    return HeightMap(h, np.asarray(origin_m, float), float(cell_m))


@dataclass(frozen=True, eq=False)
class CellModel:
    """The robot's sphere model and the scene, ready for :meth:`clearance` queries.

    Attributes
    ----------
    spheres : Spheres
    model_error_m : float, metres
        How far the spheres may lie inside the true shapes (added to clearances asked for).
    maps : tuple of HeightMap
        ``maps[PART]`` the workpiece, ``maps[OTHER]`` the rest of the scene above the table.
    table_plane : (4,) float64 or None
        ``n . p + d = 0`` with the unit normal ``n`` pointing up (base frame); below is solid.
    keepout_boxes_m : (K, 2, 3) float64, metres, base frame
        Axis-aligned boxes nothing may enter (min corner, max corner).
    robot : DHRobot
    cutoff_m : float, metres
        Clearances are computed exactly up to this distance; farther is reported as it.
    layers : tuple of (L, rows, cols) float32
        :func:`layered_distance` of each map.
    part_tree : cadless.spatial.KDTree or None
        The workpiece's points: where the map puts the tool's body behind the pad near the
        part during a contact pass, its distance is measured to them (:meth:`clearance`).
    tool : ToolGeometry or None
    tcp2flange : (4, 4) float64 or None
        The tool's cylinder and where it sits (for that exact distance).
    """

    spheres: Spheres
    model_error_m: float
    maps: tuple[HeightMap, HeightMap]
    table_plane: np.ndarray | None
    keepout_boxes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    robot: DHRobot = UR5E
    cutoff_m: float = 0.05
    layers: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 0, 0)), np.zeros((0, 0, 0)))
    part_tree: object | None = None
    tool: ToolGeometry | None = None
    tcp2flange: np.ndarray | None = None

    @property
    def top_m(self) -> float:
        """Highest point of the scene, metres (base z)."""
        tops = [m.top_m for m in self.maps]
        if len(self.keepout_boxes_m):
            tops.append(float(self.keepout_boxes_m[:, 1, 2].max()))
        if self.table_plane is not None:
            tops.append(-float(self.table_plane[3]) / max(float(self.table_plane[2]), 1e-6))
        return max(tops)

    def sphere_centers(self, joints_rad: np.ndarray) -> np.ndarray:
        """(N, S, 3) sphere centres in the base frame for (N, 6) configurations."""
        q = np.atleast_2d(np.asarray(joints_rad, float))
        return _moved(self.spheres.frame, self.spheres.centers_m, self.robot.link_frames(q))

    def clearance(self, joints_rad: np.ndarray, tool_may_touch_part: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clearance of each configuration to the scene, and which body and object are closest.

        The same result as :meth:`clearance_reference` (the plain definition: parameters
        and returns there), computed by :mod:`cadless.robot.cellquery`: the groups of
        spheres proven beyond the cutoff of an object are not measured against it.
        """
        q = np.atleast_2d(np.asarray(joints_rad, float))
        touch = np.zeros(len(q), bool) if tool_may_touch_part is None else np.asarray(tool_may_touch_part, bool)
        if not len(q):
            return np.zeros(0), np.zeros(0, int), np.zeros(0, int)
        parts = [self._clearance_chunk(q[i:i + CHUNK], touch[i:i + CHUNK]) for i in range(0, len(q), CHUNK)]
        return tuple(np.concatenate(x) for x in zip(*parts))

    @cached_property
    def _plan(self) -> QueryPlan:
        """What :meth:`clearance` precomputes once per model (:class:`QueryPlan`)."""
        sp, cut = self.spheres, self.cutoff_m
        r = sp.radii_m
        reach = self.cutoff_m + float(r.max())
        s = len(r)
        groups = sphere_groups(sp.frame, sp.centers_m, r)
        bounds = tuple(map_bounds(m.heights_m, m.origin_m, m.cell_m, lay, reach) for m, lay in zip(self.maps, self.layers))
        far = reach - r                                      # a map distance at the reach, less the radius
        template = np.full((2, 4, s), cut)
        template[:, PART] = template[:, OTHER] = np.minimum(far, cut)
        beyond = np.ones((2, 2, s), bool)                    # [map][contact]: a proven-far sphere's value is the cutoff
        beyond[:, :] = far >= cut
        always = np.zeros(s, bool)
        tip = sp.tip
        template[1, PART, tip] = cut
        pad = np.zeros(s, bool) if sp.pad_body is None else sp.pad_body & ~tip
        if sp.pad_body is not None:
            pad_err = max(sp.pad_body_error_m, 0.0)
            exact_path = self.part_tree is not None and self.tool is not None and self.tcp2flange is not None
            template[1, PART, pad] = np.minimum(far[pad] + self.model_error_m - pad_err, cut)
            # The pad's exact path could take a sphere at the reach: measure those always.
            always = pad & (exact_path & (far < POINTS_BELOW_M))
            beyond[PART, 1, pad] = (template[1, PART, pad] >= cut) & (self.model_error_m >= pad_err) \
                & (POINTS_BELOW_M < cut)
        sphere_need = np.where(beyond, cut + r, np.inf)
        ok = np.zeros((2, 2, len(groups.frame)), bool)
        member = np.zeros((len(groups.frame), s), bool)
        for g, mem in enumerate(groups.members):
            m = mem[mem >= 0]
            member[g, m] = True
            ok[:, 0, g] = beyond[:, 0, m].all(axis=1)
            ok[:, 1, g] = (beyond[:, 1, m] | tip[m]).all(axis=1)
        cells = [m.cell_m for m, b in zip(self.maps, bounds) if b is not None]
        if cells and cut <= 2 * max(cells):
            ok[:] = False                                    # the proof needs the cutoff above a cell
        group_need = np.where(ok, cut + groups.radius_m, np.inf)
        return QueryPlan(groups, bounds, reach, template, bool((template == cut).all()), sphere_need, group_need,
                         (member & always).any(axis=1), (member <= tip).all(axis=1),
                         (member <= (sp.body == 0)).all(axis=1), (member & pad).any(axis=1))

    def _clearance_chunk(self, q: np.ndarray, contact: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`clearance` of (n, 6) configurations (``contact``: (n,) bool).

        With a uniform template (``QueryPlan.uniform``), in two rounds: per configuration
        the group of the smallest lower bound first, then only the groups whose bound does
        not exceed the smallest value so found (the others cannot hold the smallest)."""
        plan, n = self._plan, len(q)
        frames = self.robot.link_frames(q)                              # (n, 7, 4, 4)
        gc = _moved(plan.groups.frame, plan.groups.centers_m, frames)   # (n, G, 3)
        need, lower = self._group_bounds(gc, contact)                   # (4, n, G), (n, G)
        if not plan.uniform:
            return self._closest_template(contact, self._measured_pairs(q, contact, frames, need, need.any(axis=0)))
        lower = np.where(need.any(axis=0), lower, np.inf)
        first = np.zeros(lower.shape, bool)
        g1 = lower.argmin(axis=1)
        hit = np.flatnonzero(lower[np.arange(n), g1] < self.cutoff_m)
        first[hit, g1[hit]] = True
        upper = np.full(n, self.cutoff_m)
        done = self._measured_pairs(q, contact, frames, need, first, upper)
        for _, c, _, v in done:
            segment_min(upper, c, v)
        rest = ~first & (lower <= upper[:, None] + BOUND_MARGIN_M)
        return self._closest(n, done + self._measured_pairs(q, contact, frames, need, rest, upper))

    def _measured_pairs(self, q: np.ndarray, contact: np.ndarray, frames: np.ndarray, need: np.ndarray,
                        pairs: np.ndarray, upper: np.ndarray | None = None) -> list[tuple[int, ...]]:
        """``(object, configuration, sphere, clearance)`` of the spheres of the (configuration,
        group) ``pairs`` ((n, G) bool) against the objects ``need`` asks for (:meth:`_measured`)."""
        sp, g = self.spheres, self._plan.groups
        ci, gi = np.nonzero(pairs)
        mem = g.members[gi]
        valid = mem >= 0
        f = frames[ci, g.frame[gi]]                                     # (P, 4, 4)
        # The same batched product as _moved (sphere_centers), for the groups measured only.
        pts = np.matmul(sp.centers_m[np.maximum(mem, 0)], f[:, :3, :3].transpose(0, 2, 1)) + f[:, None, :3, 3]
        conf, sph, pts = np.broadcast_to(ci[:, None], mem.shape)[valid], mem[valid], pts[valid]
        obj_need = np.broadcast_to(need[:, ci, gi][:, :, None], (4,) + mem.shape)[:, valid]
        upper = np.full(len(q), np.inf) if upper is None else upper.copy()
        return [(k, conf[idx], sph[idx], v) for k, idx, v in self._measured(q, contact, conf, sph, pts, obj_need,
                                                                              upper)]

    def _closest_template(self, contact: np.ndarray, measured: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plain definition's smallest value per configuration and its (object, sphere)
        where the values not measured are the template's (``QueryPlan.template``)."""
        plan, s = self._plan, len(self.spheres.radii_m)
        kind = contact.astype(int)
        per_obj = plan.template[kind]                                   # (n, 4, S)
        for k, c, sph, v in measured:
            per_obj[c, k, sph] = v
        flat = per_obj.reshape(len(kind), -1)
        best = flat.argmin(axis=1)
        obj, sph_best = np.divmod(best, s)
        return flat[np.arange(len(kind)), best], self.spheres.body[sph_best], obj

    def _group_bounds(self, gc: np.ndarray, contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the groups (centres ``gc``, (n, G, 3), base frame): (4, n, G) bool, those not
        proven beyond the cutoff of each object; (n, G) metres, a lower bound of the
        clearances of their spheres to the objects not so proven (-inf: none known)."""
        plan = self._plan
        g = plan.groups
        need = np.zeros((4,) + gc.shape[:2], bool)
        lower = np.full(gc.shape[:2], np.inf)
        part_low = np.full(gc.shape[:2], plan.reach_m)                 # an empty map: the reach
        for k in (PART, OTHER):
            if plan.bounds[k] is not None:
                need_m = np.where(contact[:, None], plan.group_need_m[k, 1], plan.group_need_m[k, 0])
                at_reach, beyond, low = group_far_from_map(plan.bounds[k], gc, g.spread_m, need_m)
                need[k] = ~(at_reach | beyond)
                lower = np.where(need[k], np.minimum(lower, low - g.radius_m), lower)
                if k == PART:
                    part_low = low
        need[PART] &= ~(contact[:, None] & plan.all_tip[None])
        need[PART] |= contact[:, None] & plan.always[None]
        if self.spheres.pad_body is not None:
            pad = need[PART] & contact[:, None] & plan.has_pad[None]
            lower[pad] = np.minimum(lower[pad], self._pad_lower(part_low[pad] - np.broadcast_to(g.radius_m,
                                                                                                  pad.shape)[pad]))
        if self.table_plane is not None:
            tp = self.table_plane
            low = gc @ tp[:3] + tp[3] - float(np.linalg.norm(tp[:3])) * g.spread_m - g.radius_m
            need[TABLE] = (low < self.cutoff_m + BOUND_MARGIN_M) & ~plan.all_base[None]
            lower = np.where(need[TABLE], np.minimum(lower, low), lower)
        if len(self.keepout_boxes_m):
            low = _box_distance(self.keepout_boxes_m, gc.reshape(-1, 3)).reshape(gc.shape[:2]) - g.spread_m \
                - g.radius_m
            need[KEEPOUT] = low < self.cutoff_m + BOUND_MARGIN_M
            lower = np.where(need[KEEPOUT], np.minimum(lower, low), lower)
        return need, lower - BOUND_MARGIN_M

    def _pad_lower(self, part_lower_m: np.ndarray) -> np.ndarray:
        """Lower bounds (metres) of :meth:`_pad_body_part`'s values for spheres whose map
        clearance is at least ``part_lower_m``: the map's value with the pad body's error
        where it is not measured exactly, and where it may be, the deepest the body's
        cylinder can hold a point (its radius or half its length behind the pad)."""
        sp = self.spheres
        out = part_lower_m + min(0.0, self.model_error_m - max(sp.pad_body_error_m, 0.0))
        if self.part_tree is not None and self.tool is not None and self.tcp2flange is not None:
            t = self.tool
            deepest = -min(t.radius_m, (t.length_m - t.pad_m) / 2) + self.model_error_m
            out = np.where(part_lower_m >= POINTS_BELOW_M + BOUND_MARGIN_M, out, np.minimum(out, deepest))
        return out - BOUND_MARGIN_M

    def _measured(self, q: np.ndarray, contact: np.ndarray, conf: np.ndarray, sph: np.ndarray, pts: np.ndarray,
                  obj_need: np.ndarray, upper: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Per object, ``(object, indices into the samples, clearances)`` of the spheres
        ``sph`` of configurations ``q[conf]`` (centres ``pts``) that ``obj_need`` asks for:
        the plain definition's values, clamped at the cutoff. A map value whose lower bound
        exceeds ``upper`` (per configuration: the smallest value so far, inf for none;
        updated) is left out (it cannot be the smallest)."""
        sp, cut = self.spheres, self.cutoff_m
        r = sp.radii_m[sph]
        out = []
        if self.table_plane is not None and obj_need[TABLE].any():
            idx = np.flatnonzero(obj_need[TABLE])
            v = (pts[idx] @ self.table_plane[:3] + self.table_plane[3]) - r[idx]
            v[sp.body[sph[idx]] == 0] = cut                                 # the base stands on the table
            out.append((TABLE, idx, np.minimum(v, cut)))
        if len(self.keepout_boxes_m) and obj_need[KEEPOUT].any():
            idx = np.flatnonzero(obj_need[KEEPOUT])
            out.append((KEEPOUT, idx, np.minimum(_box_distance(self.keepout_boxes_m, pts[idx]) - r[idx], cut)))
        for _, idx, v in out:
            segment_min(upper, conf[idx], v)
        for k in (PART, OTHER):
            sel = obj_need[k] & ~(contact[conf] & sp.tip[sph]) if k == PART else obj_need[k]
            idx = np.flatnonzero(sel)
            if len(idx):
                idx, v = self._map_values(k, q, contact, conf, sph, pts, idx, upper)
                out.append((k, idx, v))
                segment_min(upper, conf[idx], v)
        return out

    def _map_values(self, k: int, q: np.ndarray, contact: np.ndarray, conf: np.ndarray, sph: np.ndarray,
                    pts: np.ndarray, idx: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The clearances (clamped at the cutoff) of samples ``idx`` to map ``k``, less those
        whose lower bound exceeds ``upper`` (per configuration) or proves the cutoff."""
        plan, sp, cut = self._plan, self.spheres, self.cutoff_m
        r, cont = sp.radii_m[sph[idx]], contact[conf[idx]]
        pad = cont & sp.pad_body[sph[idx]] if (k == PART and sp.pad_body is not None) else np.zeros(len(idx), bool)
        d = np.full(len(idx), plan.reach_m)
        if plan.bounds[k] is not None:
            lower, exact = sphere_map_lower(plan.bounds[k], self.maps[k].heights_m, self.layers[k], pts[idx])
            need_m = plan.sphere_need_m[k, cont.astype(int), sph[idx]]
            beyond = ~exact & (lower >= need_m + BOUND_MARGIN_M)
            d[exact] = lower[exact]
            c = conf[idx]
            segment_min(upper, c[exact], np.minimum(d[exact] - r[exact], cut))
            todo = ~exact & ~beyond
            # First the most promising sample of each configuration, then only those whose
            # bound does not exceed the smallest value so far (they cannot be the smallest).
            first = todo & ~pad & (lower - r <= upper[c] + BOUND_MARGIN_M)
            first[first] = segment_first_min(c[first], (lower - r)[first])
            ex = np.flatnonzero(first)
            d[ex] = _heightmap_distance(self.maps[k], self.layers[k], pts[idx[ex]], plan.reach_m)
            segment_min(upper, c[ex], np.minimum(d[ex] - r[ex], cut))
            bound = np.where(pad, self._pad_lower(lower - r), lower - r)
            skip = todo & ~first & (bound > upper[c] + BOUND_MARGIN_M)
            ex = np.flatnonzero(todo & ~first & ~skip)
            d[ex] = _heightmap_distance(self.maps[k], self.layers[k], pts[idx[ex]], plan.reach_m)
            keep = ~skip
            idx, d, r, pad = idx[keep], d[keep], r[keep], pad[keep]
        v = d - r
        if pad.any():
            p = np.flatnonzero(pad)
            v[p] = self._pad_body_part(q, conf[idx[p]], sph[idx[p]], pts[idx[p]], v[p])
        return idx, np.minimum(v, cut)

    def _closest(self, n: int, measured: list) -> tuple[np.ndarray, ...]:
        """The plain definition's smallest value per configuration and its (object, sphere)
        (the first in object-major order among equal ones) where every value not measured
        is the cutoff (``QueryPlan.uniform``) or above the smallest measured one."""
        cut, s = self.cutoff_m, len(self.spheres.radii_m)
        clear, best = np.full(n, cut), np.zeros(n, int)                # all at the cutoff: the first entry
        for k, c, sph, v in measured:
            order = np.argsort(c, kind="stable")
            segment_min(clear, c[order], v[order])
        first = np.full(n, np.iinfo(np.int64).max)
        for k, c, sph, v in measured:
            win = np.flatnonzero((v == clear[c]) & (v < cut))
            np.minimum.at(first, c[win], k * s + sph[win])
        hit = first < np.iinfo(np.int64).max
        best[hit] = first[hit]
        obj, sph_best = np.divmod(best, s)
        return clear, self.spheres.body[sph_best], obj

    def clearance_reference(self, joints_rad: np.ndarray, tool_may_touch_part: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clearance of each configuration to the scene, and which body and object are closest:
        the plain definition (every sphere against every object), which :meth:`clearance`
        computes faster with the same result.

        Parameters
        ----------
        joints_rad : (N, 6) float, radians
        tool_may_touch_part : (N,) bool, optional
            Configurations in a contact pass: the spheres of the pad's contact layer
            (``Spheres.tip``) are not measured against the workpiece there (only the pad
            may touch the part); the rest of the tool is, with its own modelling error
            (``Spheres.pad_body_error_m``) in place of ``model_error_m`` (the value is
            shifted by their difference, so that the caller's subtraction of
            ``model_error_m`` leaves that error); links and camera as always.

        Returns
        -------
        clearance_m : (N,) float64, metres
            Smallest surface-to-surface distance (negative: penetration), at most
            ``cutoff_m``; the sphere model's error is not added.
        body : (N,) int
            Index into :data:`BODIES` of the closest body.
        obj : (N,) int
            Index into :data:`OBJECTS` of the closest object.
        """
        c = self.sphere_centers(joints_rad)
        n, s = c.shape[:2]
        r = self.spheres.radii_m
        per_obj = np.full((4, n, s), self.cutoff_m)
        flat = c.reshape(-1, 3)
        reach = self.cutoff_m + float(r.max())
        touch = np.zeros((n, s), bool)
        body_near = np.zeros((n, s), bool)
        if tool_may_touch_part is not None:
            contact = np.asarray(tool_may_touch_part, bool)[:, None]
            touch = contact & self.spheres.tip[None, :]
            if self.spheres.pad_body is not None:
                body_near = contact & self.spheres.pad_body[None, :]
        for k in (PART, OTHER):
            rows = np.flatnonzero(~touch.ravel()) if k == PART else np.arange(n * s)
            d = np.full(n * s, reach)
            d[rows] = _heightmap_distance(self.maps[k], self.layers[k], flat[rows], reach)
            per_obj[k] = d.reshape(n, s) - r
        if body_near.any():
            idx = np.flatnonzero(body_near.ravel())
            per_obj[PART][body_near] = self._pad_body_part(np.atleast_2d(joints_rad), idx // s, idx % s, flat[idx],
                                                           per_obj[PART].ravel()[idx])
        if self.table_plane is not None:
            per_obj[TABLE] = (flat @ self.table_plane[:3] + self.table_plane[3]).reshape(n, s) - r
            per_obj[TABLE][:, self.spheres.body == 0] = self.cutoff_m   # the base stands on the table
        if len(self.keepout_boxes_m):
            per_obj[KEEPOUT] = _box_distance(self.keepout_boxes_m, flat).reshape(n, s) - r
        per_obj[PART][touch] = self.cutoff_m
        per_obj = np.minimum(per_obj, self.cutoff_m)
        flat_idx = per_obj.transpose(1, 0, 2).reshape(n, -1).argmin(axis=1)
        obj, sph = np.divmod(flat_idx, s)
        clear = per_obj[obj, np.arange(n), sph]
        return clear, self.spheres.body[sph], obj

    def _pad_body_part(self, joints_rad: np.ndarray, conf: np.ndarray, sph: np.ndarray, centres: np.ndarray,
                       part_m: np.ndarray) -> np.ndarray:
        """Clearance (metres) of the tool's body spheres behind the pad to the workpiece in a
        contact pass (sphere ``sph[i]`` of configuration ``joints_rad[conf[i]]``, centred at
        ``centres[i]``, base frame; ``part_m`` their clearance on the map), on the scale the
        caller's subtraction of ``model_error_m`` expects.

        The body lies a pad layer from the surface by design, so the map's cells (which put
        a steep face up to about two cells nearer than its points: the query's cell, the
        layered distance's half diagonal, the point within its cell) and the spheres' error
        at the body's rim would refuse a tool lying clear of the part. Where the map puts a
        sphere near the part (below :data:`POINTS_BELOW_M`) but its centre outside the map's
        solid (a superset of the part's: then outside the part too), the value is the exact
        distance of the body's cylinder to the workpiece's points nearest that sphere;
        elsewhere the map's, with the spheres' own error (``Spheres.pad_body_error_m``) in
        place of the model's largest.
        """
        r = self.spheres.radii_m[sph]
        out = part_m + self.model_error_m - max(self.spheres.pad_body_error_m, 0.0)
        if self.part_tree is None or self.tool is None or self.tcp2flange is None:
            return out
        sel = np.flatnonzero((part_m < POINTS_BELOW_M) & (part_m + r >= 0.0))
        if len(sel):
            _, nn = self.part_tree.query(centres[sel], k=4)
            pts = self.part_tree.points[np.minimum(nn, len(self.part_tree.points) - 1)]      # (m, 4, 3)
            uniq, inv = np.unique(conf[sel], return_inverse=True)
            tcp = (self.robot.forward(joints_rad[uniq]) @ self.tcp2flange)[inv.ravel()]      # (m, 4, 4)
            local = np.einsum("mkj,mji->mki", pts - tcp[:, None, :3, 3], tcp[:, :3, :3])    # tool frame
            radial = np.hypot(local[..., 0], local[..., 1])
            z, t = local[..., 2], self.tool
            dr, dz = radial - t.radius_m, np.maximum(z + t.pad_m, -t.length_m - z)   # body: z in [-L, -pad]
            exact = np.where((dr > 0) | (dz > 0), np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)),
                             np.maximum(dr, dz))                                        # < 0: inside the body
            out[sel] = np.minimum(exact.min(axis=1), self.cutoff_m) + self.model_error_m
        return out

    def robot_clearance(self, joints_rad: np.ndarray) -> np.ndarray:
        """(N,) metres: clearance of whole-robot configurations (tool included) to the scene,
        less the sphere model's error (a value >= 0 is a configuration free of collision)."""
        return self.clearance(joints_rad)[0] - self.model_error_m


def layered_distance(hm: HeightMap, cutoff_m: float) -> np.ndarray:
    """(L, rows, cols) float32: per height level ``z_k = floor + k cell`` (``floor`` the
    lowest seen height), the xy distance (metres) from each cell to the map's cross-section
    at that level (the cells at least that high), less half a cell diagonal (so it never
    exceeds the distance to the cells' squares); capped at ``cutoff_m``."""
    import cv2  # local: OpenCV's exact Euclidean distance transform (scipy.ndimage: 0.3 s of start-up)

    h = hm.heights_m
    seen = np.isfinite(h)
    if not seen.any():
        return np.zeros((0,) + h.shape, np.float32)
    floor = float(h[seen].min())
    n_levels = int(math.ceil((hm.top_m - floor) / hm.cell_m)) + 1
    out = np.empty((n_levels,) + h.shape, np.float32)
    for k in range(n_levels):
        solid = seen & (h >= floor + k * hm.cell_m - 1e-9)
        if not solid.any():
            out[k] = cutoff_m
            continue
        d = cv2.distanceTransform((~solid).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * hm.cell_m
        out[k] = np.minimum(np.maximum(d - HALF_DIAGONAL * hm.cell_m, 0.0), cutoff_m)
    return out


def _moved(frame: np.ndarray, local_m: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N, P, 3) base-frame positions of points ``local_m`` ((P, 3), metres, each in DH frame
    ``frame[p]``) for the link frames ``frames`` ((N, 7, 4, 4)) of N configurations.

    One batched (p, 3) x (3, 3) product per frame and configuration (numpy's matmul: the
    same products and sums as a BLAS tensordot, without its transposed copies).
    """
    out = np.empty((len(frames), len(local_m), 3))
    for k in np.unique(frame):
        sel = np.flatnonzero(frame == k)
        out[:, sel] = np.matmul(local_m[sel][None], frames[:, k, :3, :3].transpose(0, 2, 1)) + frames[:, k, None, :3, 3]
    return out


def _heightmap_distance(hm: HeightMap, layers: np.ndarray, points: np.ndarray, cutoff_m: float) -> np.ndarray:
    """Distance (metres, negative inside) from points to the solid below a height map,
    capped at ``cutoff_m``: the smallest ``sqrt(d_xy(level)^2 + dz^2)`` over the levels
    below the point within the cutoff (:func:`layered_distance`)."""
    out = np.full(len(points), cutoff_m)
    if not len(layers) or not len(points):
        return out
    rows, cols = hm.heights_m.shape
    floor = hm.top_m - (len(layers) - 1) * hm.cell_m
    idx = np.flatnonzero(points[:, 2] < hm.top_m + cutoff_m)
    ij = np.round((points[idx, :2] - hm.origin_m) / hm.cell_m).astype(int)
    inside_grid = (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
    idx, ij = idx[inside_grid], ij[inside_grid]
    near = layers[0][ij[:, 1], ij[:, 0]] < cutoff_m
    idx, ij = idx[near], ij[near]
    if not len(idx):
        return out
    r, c, z = ij[:, 1], ij[:, 0], points[idx, 2]
    top_level = np.clip(np.floor((z - floor) / hm.cell_m).astype(int), -1, len(layers) - 1)
    span = min(int(math.ceil(cutoff_m / hm.cell_m)) + 1, len(layers))
    best = np.full(len(idx), cutoff_m)
    active = np.arange(len(idx))
    chunk = 4
    for start in range(0, span, chunk):
        # Levels start .. start + chunk - 1 below each point; a level dz below cannot be nearer than dz.
        k = top_level[active, None] - (start + np.arange(chunk))[None, :]
        valid = k >= 0
        kk = np.maximum(k, 0)
        dxy = layers[kk, r[active, None], c[active, None]].astype(np.float64)
        dz = z[active, None] - (floor + kk * hm.cell_m)
        best[active] = np.minimum(best[active], np.where(valid, np.sqrt(dxy ** 2 + dz ** 2), cutoff_m).min(axis=1))
        next_dz = z[active] - (floor + (top_level[active] - start - chunk) * hm.cell_m)
        active = active[(best[active] > next_dz) & (top_level[active] - start - chunk >= 0)]
        if not len(active):
            break
    h = hm.heights_m[r, c]
    inside = np.isfinite(h) & (z < h)
    best[inside] = z[inside] - h[inside]
    out[idx] = np.minimum(best, cutoff_m)
    return out


def _box_distance(boxes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (metres) from points to the nearest of axis-aligned boxes."""
    lo, hi = boxes[:, 0][None], boxes[:, 1][None]
    p = points[:, None, :]
    q = np.maximum(lo - p, p - hi)                               # > 0 outside along an axis
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=2)
    inside = np.minimum(q.max(axis=2), 0.0)
    return (outside + inside).min(axis=1)


def cell_model(workpiece_points_m: np.ndarray, tcp2flange: np.ndarray, *, scene_points_m: np.ndarray | None = None,
               table_plane: np.ndarray | None = None, cam2flange: np.ndarray | None = None,
               tool: ToolGeometry = ToolGeometry(), keepout_boxes_m: np.ndarray | None = None,
               robot: DHRobot = UR5E, margin_m: float = 0.25, cutoff_m: float = 0.05) -> CellModel:
    """Build the :class:`CellModel` of a reconstructed cell.

    Parameters
    ----------
    workpiece_points_m : (N, 3) float64, metres, base frame
        The extracted workpiece (its surface points; the solid is below them).
    tcp2flange : (4, 4) float64
    scene_points_m : (M, 3) float64, metres, base frame, optional
        The fused scene (``model.ply`` vertices): what stands on the table besides the
        workpiece (points within 5 mm of the workpiece belong to it) becomes ``maps[OTHER]``.
    table_plane : (4,) float64, optional
        ``n . p + d = 0``, normal up; without it there is no table (a scan without one).
    cam2flange : (4, 4) float64, optional
    tool : ToolGeometry
    keepout_boxes_m : (K, 2, 3) float64, metres, base frame, optional
    robot : DHRobot
    margin_m : float, metres
        How far around the workpiece the scene is mapped.
    cutoff_m : float, metres

    Raises
    ------
    InputError
        If the workpiece is empty or an argument has the wrong shape.
    """
    wp = check_points(workpiece_points_m, "workpiece_points_m")
    if not len(wp):
        raise InputError("cell model: the workpiece has no points")
    plane = None
    if table_plane is not None:
        plane = np.asarray(table_plane, float).reshape(4)
        plane = plane / np.linalg.norm(plane[:3]) * (1 if plane[2] >= 0 else -1)
    # Without a table the workpiece's points are all kept (its solid reaches down below them).
    floor = plane if plane is not None else np.array([0.0, 0.0, 1.0, np.inf])
    lo, hi = wp[:, :2].min(0) - margin_m, wp[:, :2].max(0) + margin_m
    cell = float(np.clip((hi - lo).max() / 200, 0.002, 0.006))
    shape = (int(math.ceil((hi[1] - lo[1]) / cell)) + 1, int(math.ceil((hi[0] - lo[0]) / cell)) + 1)
    above = _height_above(floor, wp) > 0.001
    part = heightmap_from_points(wp[above], cell, lo, shape, -np.inf)
    other_pts = np.zeros((0, 3))
    if scene_points_m is not None and len(scene_points_m):
        from cadless.spatial import KDTree  # local: Open3D's kNN (loaded by then; scipy.spatial: 0.4 s of start-up)

        sp = check_points(scene_points_m, "scene_points_m")
        inside = np.all((sp[:, :2] >= lo) & (sp[:, :2] <= hi), axis=1) & (_height_above(floor, sp) > 0.005)
        sp = sp[inside]
        if len(sp):
            dist, _ = KDTree(wp).query(sp, distance_upper_bound=0.005)
            other_pts = sp[~np.isfinite(dist)]
    other = heightmap_from_points(other_pts, cell, lo, shape, -np.inf)
    spheres, err = robot_spheres(tcp2flange, tool, cam2flange)
    boxes = np.zeros((0, 2, 3)) if keepout_boxes_m is None else np.asarray(keepout_boxes_m, float).reshape(-1, 2, 3)
    reach = cutoff_m + float(spheres.radii_m.max())
    layers = (layered_distance(part, reach), layered_distance(other, reach))
    from cadless.spatial import KDTree  # local: Open3D's kNN, built on the first query

    return CellModel(spheres, err, (part, other), plane, boxes, robot, cutoff_m, layers, KDTree(wp), tool.check(),
                     check_transform(tcp2flange, "tcp2flange"))


def _height_above(plane: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ plane[:3] + plane[3]
