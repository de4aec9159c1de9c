"""Planning: workpiece surface + job -> :class:`~cadless.trajectory.Trajectory`.

For each area of the job, in order: select its regions (``cadless.select``), plan each
region with the pattern's planner (laid out on the surface), run the modifier chain on
every pass (project onto the surface, resample uniformly, project again, smooth the
normals along the path), split where the normal turns sharply or a hole interrupts it, run
the pass modifiers on the area's passes (:mod:`cadless.toolpath.passes`: order them to
shorten the free travel, join close ones, drop short ones), then finish each pass (lead
arcs, speed and force, tool orientation, approach and retract). Every pass becomes its own
segment.
"""

from __future__ import annotations

import logging

import numpy as np

from cadless.errors import EmptyRegionError
from cadless.select.registry import follows_sharp_edge, planner_of, select_regions
from cadless.select.types import Region
from cadless.surface import PointSet
from cadless.toolpath.job import AreaJob, PlanJob, check_waypoint_budget
from cadless.toolpath.modifiers import (
    ApproachRetract,
    AttachProcess,
    LeadArcs,
    Modifier,
    Orient,
    ProjectToSurface,
    Resample,
    SmoothNormals,
    SurfaceIndex,
)
from cadless.toolpath.passes import JoinClose, MinSegmentLength, OrderPasses, PassModifier
from cadless.toolpath.planners import PLANNERS, surface_extents
from cadless.toolpath.types import ToolPath
from cadless.trajectory import Trajectory

log = logging.getLogger(__name__)

#: Largest turn of the surface normal between two consecutive contact waypoints; a larger
#: one splits the pass (see :func:`split_at_turns`).
MAX_TURN_RAD = np.radians(10.0)


def modifier_chain(aj: AreaJob, surface: SurfaceIndex) -> list[Modifier]:
    """The modifiers applied to every pass of an area, in order (see :func:`plan_area`)."""
    edge = follows_sharp_edge(aj.area)
    project = _projection(aj, surface)
    lead = LeadArcs(aj.path.lead_m, aj.path.point_spacing_m, project)
    # the bound on a segment's waypoints holds with the lead arcs added
    bound = max(2, aj.path.max_waypoints - 2 * lead.points_per_arc())
    return [project, Resample(aj.path.point_spacing_m, bound), project,
            SmoothNormals(0.010 if edge else 0.006), lead, AttachProcess(aj.process), Orient(),
            ApproachRetract(aj.path.approach_m, aj.process.travel_speed_m_s, aj.process.retract_speed_m_s)]


def _projection(aj: AreaJob, surface: SurfaceIndex) -> ProjectToSurface:
    """Projection onto the reconstructed surface, narrower along a sharp edge."""
    edge = follows_sharp_edge(aj.area)
    # On an edge, a wide position neighbourhood would pull the waypoint inside the rounded
    # corner: average positions over 1.5 mm there, over 3 mm on faces.
    return ProjectToSurface(surface, position_radius_m=0.0015 if edge else 0.003, normal_radius_m=0.004,
                            agree_rad=np.radians(60.0 if edge else 20.0))


def pass_chain(aj: AreaJob, surface: SurfaceIndex) -> list[PassModifier]:
    """The pass modifiers applied to the contact passes of an area, in order."""
    p = aj.path
    return [OrderPasses(reverse=p.order != "raster"),
            JoinClose(p.join_m, p.point_spacing_m, _projection(aj, surface), MAX_TURN_RAD, p.max_waypoints),
            MinSegmentLength(p.min_segment_m)]


def plan_area(workpiece: PointSet, aj: AreaJob, surface: SurfaceIndex | None = None) -> list[ToolPath]:
    """The passes of one area of the job, in execution order.

    Each region is planned with the area's pattern; every pass is projected onto the
    surface, resampled, projected again and its normals smoothed; it is split where the
    normal turns sharply or a hole interrupts it; the contact passes of the area are then
    ordered (shortest travel), joined where close and filtered by length
    (:func:`pass_chain`); last each gets its lead arcs, speed and force, orientation,
    approach and retract.

    Raises
    ------
    EmptyRegionError
        If the selector finds nothing or no pass keeps a waypoint on the surface.
    """
    surface = surface or SurfaceIndex(workpiece)
    planner = PLANNERS[planner_of(aj.area, aj.path.pattern)]
    chain = modifier_chain(aj, surface)
    pre, post = chain[:4], chain[4:]
    pieces = []
    for region in select_regions(workpiece, aj.area):
        _check_budget(region, aj)  # before any path is built
        for path in planner(region, aj.path):
            for mod in pre:
                path = mod(path)
            pieces += [p for p in split_at_turns(path, MAX_TURN_RAD, aj.path.point_spacing_m) if p.contact.any()]
    for mod in pass_chain(aj, surface):
        pieces = mod(pieces)
    paths = []
    for piece in pieces:
        for mod in post:
            piece = mod(piece)
        paths.append(piece)
    if not paths:
        raise EmptyRegionError(f"area {aj.area.describe()}: no waypoint left on the reconstructed surface")
    return paths


def _check_budget(region: Region, aj: AreaJob) -> int:
    """Refuse a region whose path would have more waypoints than the planner may build.

    The extent comes from the region's own chart (the plane the planners rasterise),
    stretched to the surface (:func:`~cadless.toolpath.planners.surface_extents`), or from
    the edge polyline's length. Raises ResourceLimitError with the estimate.
    """
    where = f"area {aj.area.describe()}"
    if region.polyline_m is not None and planner_of(aj.area, aj.path.pattern) == "edge":
        length = float(np.linalg.norm(np.diff(region.polyline_m, axis=0), axis=1).sum())
        return check_waypoint_budget(length / 2, 0.0, aj.path.with_pattern("edge"), where)
    ext_u, ext_v = surface_extents(region, aj.path)
    return check_waypoint_budget(ext_u, ext_v, aj.path, where)


def split_at_turns(path: ToolPath, max_turn_rad: float, spacing_m: float, min_waypoints: int = 3
                   ) -> list[ToolPath]:
    """Split a contact pass where it should not be followed in one go under force control.

    Splits where the surface normal turns by more than ``max_turn_rad`` between two
    consecutive waypoints (an edge the pass would ride over; near a wrist singularity it
    would also make the wrist spin), and where consecutive waypoints are more than 1.6
    spacings apart (the spacing grown by the waypoint bound, if it was) (a hole in the reconstruction, where projection dropped waypoints).
    Pieces shorter than ``min_waypoints`` are dropped unless nothing else is left.
    """
    c = np.flatnonzero(path.contact)
    if len(c) < 2:
        return [path]
    n = path.normals[c]
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", n[1:], n[:-1]), -1.0, 1.0))
    step = np.linalg.norm(np.diff(path.positions_m[c], axis=0), axis=1)
    max_step = 1.6 * max(spacing_m, float(np.percentile(step, 25)))  # robust to many gaps
    cuts = np.flatnonzero((turn > max_turn_rad) | (step > max_step)) + 1
    if len(cuts) == 0:
        return [path]
    pieces = [c[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(c)])]
    kept = [p for p in pieces if len(p) >= min_waypoints] or [max(pieces, key=len)]
    log.info("%s: split into %d passes (normal turns above %.0f deg or gaps above %.1f mm)", path.label,
             len(kept), np.degrees(max_turn_rad), max_step * 1e3)
    return [path.subset(p) for p in kept]


def order_passes(paths: list[ToolPath]) -> list[ToolPath]:
    """Passes ordered to shorten the free travel (each may be reversed): :class:`OrderPasses`."""
    return OrderPasses()(paths)


def plan_trajectory(workpiece: PointSet, job: PlanJob) -> Trajectory:
    """Plan every area of the job on the reconstructed workpiece.

    Parameters
    ----------
    workpiece : PointSet
        The extracted workpiece (base frame, metres) with outward normals and colours.
    job : PlanJob

    Returns
    -------
    Trajectory
        Segments in execution order (areas in job order), with the job's tool.

    Raises
    ------
    EmptyRegionError
        If an area selects nothing.
    """
    surface = SurfaceIndex(workpiece)
    segments: list[ToolPath] = []
    for aj in job.areas:
        segments.extend(plan_area(workpiece, aj, surface))
    log.info("planned %d segments, %d waypoints", len(segments), sum(len(s) for s in segments))
    return Trajectory.from_passes(segments, job.tool.tcp2flange.copy(), job.tool.payload_kg, job.tool.cog_m.copy())
