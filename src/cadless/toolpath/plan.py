"""Planning: workpiece surface + job -> :class:`~cadless.trajectory.Trajectory`.

For each area of the job, in order: select its regions (``cadless.select``), plan each
region with the pattern's planner, run the modifier chain (project onto the surface,
resample uniformly, project again, smooth the normals along the path, split where the
normal turns sharply, attach speed and force, orient the tool, add approach
and retract), and order the passes to shorten the free travel between them. Every region
becomes its own segment.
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
    Modifier,
    Orient,
    ProjectToSurface,
    Resample,
    SmoothNormals,
    SurfaceIndex,
)
from cadless.toolpath.planners import PLANNERS, make_chart
from cadless.toolpath.types import ToolPath
from cadless.trajectory import Trajectory

log = logging.getLogger(__name__)

#: Largest turn of the surface normal between two consecutive contact waypoints; a larger
#: one splits the pass (see :func:`split_at_turns`).
MAX_TURN_RAD = np.radians(10.0)


def modifier_chain(aj: AreaJob, surface: SurfaceIndex) -> list[Modifier]:
    """The modifiers applied to every pass of an area, in order."""
    edge = follows_sharp_edge(aj.area)
    # On an edge, a wide position neighbourhood would pull the waypoint inside the rounded
    # corner: average positions over 1.5 mm there, over 3 mm on faces.
    project = ProjectToSurface(surface, position_radius_m=0.0015 if edge else 0.003, normal_radius_m=0.004,
                               agree_rad=np.radians(60.0 if edge else 20.0))
    return [project, Resample(aj.path.point_spacing_m, aj.path.max_waypoints), project,
            SmoothNormals(0.010 if edge else 0.006), AttachProcess(aj.process), Orient(),
            ApproachRetract(aj.path.approach_m, aj.process.travel_speed_m_s, aj.process.retract_speed_m_s)]


def plan_area(workpiece: PointSet, aj: AreaJob, surface: SurfaceIndex | None = None) -> list[ToolPath]:
    """The passes (one per region) of one area of the job.

    Raises
    ------
    EmptyRegionError
        If the selector finds nothing or no pass keeps a waypoint on the surface.
    """
    surface = surface or SurfaceIndex(workpiece)
    planner = PLANNERS[planner_of(aj.area, aj.path.pattern)]
    chain = modifier_chain(aj, surface)
    paths = []
    pre, post = chain[:4], chain[4:]
    for region in select_regions(workpiece, aj.area):
        _check_budget(region, aj)  # before any path is built
        for path in planner(region, aj.path):
            for mod in pre:
                path = mod(path)
            for piece in split_at_turns(path, MAX_TURN_RAD, aj.path.point_spacing_m):
                if not piece.contact.any():  # projection dropped every waypoint: nothing to orient
                    continue
                for mod in post:
                    piece = mod(piece)
                if piece.contact.sum() >= 1:
                    paths.append(piece)
    if not paths:
        raise EmptyRegionError(f"area {aj.area.describe()}: no waypoint left on the reconstructed surface")
    return order_passes(paths)


def _check_budget(region: Region, aj: AreaJob) -> int:
    """Refuse a region whose path would have more waypoints than the planner may build.

    The extent comes from the region's own chart (the plane the planners rasterise), or
    from the edge polyline's length. Raises ResourceLimitError with the estimate.
    """
    where = f"area {aj.area.describe()}"
    if region.polyline_m is not None and planner_of(aj.area, aj.path.pattern) == "edge":
        length = float(np.linalg.norm(np.diff(region.polyline_m, axis=0), axis=1).sum())
        return check_waypoint_budget(length / 2, 0.0, aj.path.with_pattern("edge"), where)
    uvw = make_chart(region, aj.path.angle_rad).to_uvw(region.points.points_m)
    ext = uvw.max(axis=0) - uvw.min(axis=0)
    return check_waypoint_budget(float(ext[0]), float(ext[1]), aj.path, where)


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
    """Greedy nearest-next order of passes (each may be reversed) to shorten free travel."""
    if len(paths) <= 1:
        return paths
    left = list(paths)
    out = [left.pop(0)]
    while left:
        end = out[-1].positions_m[-1]
        best = min(range(len(left)), key=lambda i: min(np.linalg.norm(left[i].positions_m[0] - end),
                                                       np.linalg.norm(left[i].positions_m[-1] - end)))
        p = left.pop(best)
        if np.linalg.norm(p.positions_m[-1] - end) < np.linalg.norm(p.positions_m[0] - end):
            p = _reversed(p)
        out.append(p)
    return out


def _reversed(p: ToolPath) -> ToolPath:
    """The pass run backwards, with approach/retract and the touch-stop speed swapped to fit."""
    q = p.subset(np.arange(len(p))[::-1])
    kind = q.kind.copy()
    kind[0], kind[-1] = p.kind[0], p.kind[-1]
    speed = p.speed_m_s[::-1].copy()
    # the touch-stop (first contact) speed and the travel/retract speeds keep their roles
    speed[0], speed[-1] = p.speed_m_s[0], p.speed_m_s[-1]
    speed[1], speed[-2] = p.speed_m_s[1], p.speed_m_s[-2]
    return q.with_(kind=kind, speed_m_s=speed)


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
