"""Next best views: the few extra views that see the most of what the scan missed.

Targets are the gaps of :mod:`cadless.gaps` (the frontier of unseen space, the surface
seen by one view or only at grazing angles), thinned to one per ``target_cell_m`` cell
and weighted (the job's work area first, unseen surroundings last). Candidate camera
poses:

- aimed at each of the largest patches: along its normal and tilted around it
  (``tilts_deg`` in ``tilt_azimuths`` directions), at the distance that keeps the whole
  workpiece ``standoff`` beyond the sensor's minimum range (the scan path's rule);
- on a view sphere around the workpiece (``sphere_elevations_deg`` x ``sphere_azimuths``);
- each with the camera rolled by ``rolls_deg`` about its optical axis (the arm reaches
  some rolls of a pose and not others).

A candidate sees a target when the target is in its image and depth range, faces it at
no more than ``max_incidence_deg``, and the line of sight crosses only seen-through space
(:mod:`cadless.gaps.occlusion`) and not the robot's own base. Views are chosen greedily by weighted gain; a chosen
view must be reachable by the UR5e (inverse kinematics, joint limits, singularities,
table clearance: :func:`cadless.scan.scanpath.plan_robot_poses`) and clear of the scene
(a :class:`~cadless.robot.clearance.CollisionChecker`); reachability is only computed for
the candidates that could win (a few IK solves, not one per candidate). The chosen views
are ordered for short moves and solved as one sequence so that the arm does not flip
between them; every joint move is checked too. Selection stops at ``max_views`` or when
the best remaining view would add less than ``min_gain_m2``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.errors import InputError, UnreachableError
from cadless.gaps.analyse import GapAnalysis
from cadless.gaps.components import label_points
from cadless.gaps.occlusion import Occlusion, free_boundary_mesh
from cadless.geometry import look_at, make_transform, rotvec_to_matrix
from cadless.robot.clearance import ClearanceConfig, CollisionChecker, robot_base_mesh
from cadless.scan.plan import PlanView, ScanPlan
from cadless.scan.scanpath import distance_along, plan_robot_poses
from cadless.gaps.space import UNKNOWN
from cadless.robot.kinematics import UR5E
import itertools

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewPlanConfig:
    """How next best views are proposed (angles in degrees are turned to radians where used).

    Attributes
    ----------
    max_views : int
        At most this many views.
    standoff_margins_m : tuple of float
        Candidate distances: the camera this much beyond the sensor's minimum range from
        the workpiece's bounds (0.07 m: the scan path's margin; 0.17 m: a step back that
        the arm reaches more often).
    tilts_deg, tilt_azimuths : tuple of float, int
        Patch-aimed candidates: along the patch normal and tilted by these angles in this
        many directions around it.
    patches : int
        Patch-aimed candidates for at most this many of the largest (weighted) patches.
    sphere_elevations_deg, sphere_azimuths : tuple of float, int
        View-sphere candidates around the workpiece.
    min_elevation_deg : float
        No candidate looks at its aim from lower than this above the horizontal: the
        table around the part would be seen beyond 75 deg of incidence, where the D415's
        depth is lost or biased (and a camera that low is a few cm above the table).
    undercut_elevation_deg, undercut_normal_deg : float
    undercut_azimuths_deg : tuple of float
        The exception: a patch facing down (its normal more than ``undercut_normal_deg``
        below the horizontal: the underside of a lying cylinder, an overhang) is seen only
        from below ``min_elevation_deg``; it gets candidates from this elevation, in
        its normal's azimuth and ``undercut_azimuths_deg`` around it. Vertical faces do not (from 15 deg their incidence is 15 deg
        more, and the views that low mostly see grazing table).
    rolls_deg : tuple of float
        Rolls of every candidate about its optical axis.
    max_incidence_deg : float
        A candidate sees a target facing it within this angle: 75, where the D415 loses
        depth (as the simulator and the reachable-visible measure model it). A view seen
        that steeply scores only cos 75 = 0.26 of a square one, so squarer views win
        wherever the arm reaches one; where it does not (the far flank of a lying cylinder,
        facing away from the robot, reachable only from above at 68-75 deg), a margin of
        5 deg (70) made the planner take that surface as invisible and spend its views
        elsewhere (93.9 and 94.8 % reachable-visible coverage on two of three seeds).
    image_margin : float
        Targets within this fraction of the image size from its border do not count.
    job_weight, weak_weight, surroundings_weight : float
        Weights of targets in the job's work area, of weak surface (single view or
        grazing) and of unseen surroundings, against unseen workpiece surface (1).
    min_gain_m2 : float
        Stop when the best remaining view adds less weighted area than this.
    target_cell_m : float
        Targets are thinned to one per cell of this size (area summed).
    table_clearance_m : float
        Camera and joint frames above the table (as the scan path).
    clearance : ClearanceConfig
    """

    max_views: int = 3
    standoff_margins_m: tuple[float, ...] = (0.07, 0.17)
    tilts_deg: tuple[float, ...] = (0.0, 20.0, 40.0)
    tilt_azimuths: int = 6
    patches: int = 6
    sphere_elevations_deg: tuple[float, ...] = (15.0, 25.0, 35.0, 45.0, 60.0, 75.0, 88.0)
    min_elevation_deg: float = 15.0
    undercut_elevation_deg: float = 5.0
    undercut_normal_deg: float = 10.0
    undercut_azimuths_deg: tuple[float, ...] = (0.0, 30.0, -30.0, 60.0, -60.0)
    sphere_azimuths: int = 12
    rolls_deg: tuple[float, ...] = (0.0, 90.0, -90.0, 180.0)
    max_incidence_deg: float = 75.0
    image_margin: float = 0.04
    job_weight: float = 4.0
    weak_weight: float = 0.5
    surroundings_weight: float = 0.05
    min_gain_m2: float = 20e-6
    target_cell_m: float = 0.005
    table_clearance_m: float = 0.05
    clearance: ClearanceConfig = field(default_factory=ClearanceConfig)

    def check(self) -> ViewPlanConfig:
        if isinstance(self.max_views, bool) or not isinstance(self.max_views, int) or not 1 <= self.max_views <= 50:
            raise InputError(f"views: expected an integer 1-50, got {self.max_views!r}")
        if not self.standoff_margins_m or any(not 0.0 <= m <= 1.0 for m in self.standoff_margins_m):
            raise InputError(f"rescan standoff_margins_m: expected 0-1 m each, got {self.standoff_margins_m!r}")
        if not (0.0 <= self.min_elevation_deg <= 80.0) or not (0.0 <= self.undercut_elevation_deg <= 80.0):
            raise InputError(f"rescan min_elevation_deg / undercut_elevation_deg: expected 0-80, got "
                             f"{self.min_elevation_deg!r} / {self.undercut_elevation_deg!r}")
        if not (10.0 <= self.max_incidence_deg <= 85.0):
            raise InputError(f"rescan max_incidence_deg: expected 10-85, got {self.max_incidence_deg!r}")
        if not (0.0 <= self.image_margin < 0.4) or self.min_gain_m2 < 0 or not 0.001 <= self.target_cell_m <= 0.05:
            raise InputError("rescan image_margin (0-0.4), min_gain_m2 (>= 0) or target_cell_m (1-50 mm) out of range")
        self.clearance.check()
        return self


@dataclass(frozen=True, eq=False)
class Targets:
    """What the views should see (thinned gap elements).

    Attributes
    ----------
    points_m, normals : (M, 3) float64, base frame
    area_m2, weight : (M,) float64
    patch : (M,) int64
        Index of the target's patch in ``GapAnalysis.patches``.
    lift_m : (M,) float64
        The line of sight starts this far along the normal (out of the voxel it is in).
    """

    points_m: np.ndarray
    normals: np.ndarray
    area_m2: np.ndarray
    weight: np.ndarray
    patch: np.ndarray
    lift_m: np.ndarray

    def __len__(self) -> int:
        return len(self.points_m)


@dataclass(frozen=True, eq=False)
class ProposedView:
    """One chosen view, in capture order.

    Attributes
    ----------
    cam2base, flange2base : (4, 4) float64
    joints_rad : (6,) float64
    expected_gain_m2 : float
        Gap area on the workpiece this view sees first (unweighted).
    reason : str
    label : str
        Which candidate family it came from.
    """

    cam2base: np.ndarray
    flange2base: np.ndarray
    joints_rad: np.ndarray
    expected_gain_m2: float
    reason: str
    label: str


@dataclass(frozen=True, eq=False)
class ViewProposal:
    """Result of :func:`propose_views`: the views and why the selection stopped."""

    views: tuple[ProposedView, ...]
    stop_reason: str
    candidates: int
    ik_checked: int
    remaining_gain_m2: float

    def to_plan(self, cam2flange: np.ndarray) -> ScanPlan:
        return ScanPlan(tuple(PlanView(v.flange2base, v.joints_rad, v.expected_gain_m2, v.reason)
                              for v in self.views), np.asarray(cam2flange, dtype=np.float64))


def gap_targets(analysis: GapAnalysis, cfg: ViewPlanConfig) -> Targets:
    """The gap elements of every patch as weighted targets, one per ``target_cell_m`` cell."""
    pts, nrm, area, weight, patch, lift = [], [], [], [], [], []
    v = analysis.grid.voxel_m
    for k, p in enumerate(analysis.patches):
        if p.kind == "unseen":
            fr = analysis.frontier
            e_p, e_n, e_a = fr.points_m[p.element_ids], fr.normals[p.element_ids], fr.area_m2[p.element_ids]
            w, up = (1.0 if p.on == "workpiece" else cfg.surroundings_weight), 0.75 * v
        else:
            wp, views = analysis.workpiece, analysis.views
            e_p, e_n, e_a = wp.points_m[p.element_ids], wp.normals[p.element_ids], views.area_m2[p.element_ids]
            w, up = cfg.weak_weight, 2.5 * v  # out of the surface band of the grid
        cells = np.floor(e_p / cfg.target_cell_m).astype(np.int64)
        _, first, inv = np.unique(cells, axis=0, return_index=True, return_inverse=True)
        a = np.bincount(inv.ravel(), weights=e_a)
        n = np.zeros((len(first), 3))
        np.add.at(n, inv.ravel(), e_n * e_a[:, None])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        job = analysis.job.contains(e_p[first], n) if not analysis.job.empty else np.zeros(len(first), bool)
        pts.append(e_p[first])
        nrm.append(n)
        area.append(a)
        weight.append(w * np.where(job, cfg.job_weight, 1.0))
        patch.append(np.full(len(first), k))
        lift.append(np.full(len(first), up))
    if not pts:
        z = np.zeros((0, 3))
        return Targets(z, z, np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
    return Targets(*(np.concatenate(x) for x in (pts, nrm, area, weight)), np.concatenate(patch).astype(np.int64),
                   np.concatenate(lift))


def _roll(cam2base: np.ndarray, roll_rad: float) -> np.ndarray:
    return cam2base @ make_transform(rotvec_to_matrix([0.0, 0.0, roll_rad]))


def _look(eye: np.ndarray, aim: np.ndarray) -> np.ndarray:
    """A camera at ``eye`` looking at ``aim``, image up toward +z (toward the robot base from above)."""
    d = aim - eye
    up = np.array([0.0, 0.0, 1.0])
    if abs(d[2]) > 0.98 * np.linalg.norm(d):  # looking straight down: up toward the robot base
        up = -np.array([aim[0], aim[1], 0.0]) / max(float(np.hypot(aim[0], aim[1])), 1e-9)
    return look_at(eye, aim, up)


def _tilted(n: np.ndarray, tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """``n`` tilted by ``tilt_rad`` toward the direction at ``azimuth_rad`` around it."""
    a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    return math.cos(tilt_rad) * n + math.sin(tilt_rad) * (math.cos(azimuth_rad) * a + math.sin(azimuth_rad) * b)


def candidate_views(analysis: GapAnalysis, targets: Targets, min_range_m: float, cfg: ViewPlanConfig
                    ) -> tuple[np.ndarray, list[str]]:
    """(C, 4, 4) candidate camera poses and their labels (see the module docstring)."""
    lo, hi = analysis.vicinity.min_m, analysis.vicinity.max_m
    standoffs = [min_range_m + m for m in cfg.standoff_margins_m]
    dirs, aims, labels = [], [], []
    score = np.bincount(targets.patch, weights=targets.area_m2 * targets.weight, minlength=len(analysis.patches))
    for k in np.argsort(-score)[: cfg.patches]:
        if score[k] <= 0:
            continue
        p = analysis.patches[int(k)]
        for tilt in cfg.tilts_deg:
            for j in range(1 if tilt == 0 else cfg.tilt_azimuths):
                dirs.append(_tilted(p.normal, math.radians(tilt), 2 * math.pi * j / cfg.tilt_azimuths))
                aims.append(p.centre_m)
                labels.append(f"patch {int(k)} ({p.face}), tilt {tilt:.0f} deg")
        h = float(np.hypot(p.normal[0], p.normal[1]))
        if p.normal[2] < -math.sin(math.radians(cfg.undercut_normal_deg)) and h > 1e-6:  # facing down
            e, az0 = math.radians(cfg.undercut_elevation_deg), math.atan2(p.normal[1], p.normal[0])
            for daz in cfg.undercut_azimuths_deg:  # the arm or its base may be in the way of some
                az = az0 + math.radians(daz)
                dirs.append(np.array([math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)]))
                aims.append(p.centre_m)
                labels.append(f"patch {int(k)} ({p.face}), from {cfg.undercut_elevation_deg:.0f} deg over the "
                              f"table, {daz:+.0f} deg of azimuth")
    centre = 0.5 * (lo + hi)
    centre[2] = lo[2] + 0.5 * (hi[2] - lo[2])
    for el in cfg.sphere_elevations_deg:
        for j in range(cfg.sphere_azimuths):
            az = 2 * math.pi * j / cfg.sphere_azimuths
            e = math.radians(el)
            dirs.append(np.array([math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)]))
            aims.append(centre)
            labels.append(f"view sphere, elevation {el:.0f} deg, azimuth {math.degrees(az):.0f} deg")
    cams, out_labels = [], []
    for d, aim, label in zip(dirs, aims, labels):
        low = math.sin(math.radians(min(cfg.min_elevation_deg, cfg.undercut_elevation_deg))) - 1e-9
        if d[2] < low or (d[2] < math.sin(math.radians(cfg.min_elevation_deg)) and "over the table" not in label):
            continue  # too low over the table (an undercut's own view excepted)
        for s in standoffs:
            eye = aim + distance_along(aim, d, lo, hi, s) * d
            base = _look(eye, aim)
            for r in cfg.rolls_deg:
                cams.append(_roll(base, math.radians(r)))
                out_labels.append(f"{label}, {s:.2f} m standoff, roll {r:.0f} deg")
    return np.array(cams).reshape(-1, 4, 4), out_labels


def visibility(targets: Targets, cams: np.ndarray, camera: Any, range_m: tuple[float, float],
               occlusion: Occlusion, cfg: ViewPlanConfig, chunk: int = 64) -> np.ndarray:
    """(C, M) float32: how well each candidate sees each target, 0 where it does not.

    A seen target scores the cosine of its incidence: the image area a surface element
    covers, and so the samples the view takes of it, shrink with it. The facing and
    occlusion tests depend on the camera position only, so they run once per distinct
    position (the rolls of a candidate share it); the image test per pose.
    """
    c = np.asarray(cams, dtype=np.float64).reshape(-1, 4, 4)
    out = np.zeros((len(c), len(targets)), dtype=np.float32)
    if len(targets) == 0 or len(c) == 0:
        return out
    eyes, which = np.unique(np.round(c[:, :3, 3], 6), axis=0, return_inverse=True)
    which = which.ravel()
    facing = np.zeros((len(eyes), len(targets)), dtype=np.float32)
    cos_max = math.cos(math.radians(cfg.max_incidence_deg))
    for s in range(0, len(eyes), chunk):
        e = eyes[s:s + chunk]
        rel = targets.points_m[None] - e[:, None]                             # (E, M, 3)
        dist = np.linalg.norm(rel, axis=2)
        cos_inc = -np.einsum("emi,mi->em", rel, targets.normals) / np.maximum(dist, 1e-12)
        ok = (cos_inc >= cos_max) & (dist > range_m[0]) & (dist < range_m[1])
        ei, mi = np.nonzero(ok)
        if len(ei):
            origin = targets.points_m[mi] + targets.normals[mi] * targets.lift_m[mi, None]
            blocked = occlusion.blocked(origin, e[ei])
            ok[ei[blocked], mi[blocked]] = False
        facing[s:s + chunk] = np.where(ok, cos_inc, 0.0)
    mu, mv = cfg.image_margin * camera.width, cfg.image_margin * camera.height
    for s in range(0, len(c), chunk):
        cc = c[s:s + chunk]
        rel = targets.points_m[None] - cc[:, None, :3, 3]
        pc = np.einsum("cji,cmj->cmi", cc[:, :3, :3], rel)                  # camera frame
        z = pc[..., 2]
        zs = np.where(z > 1e-6, z, 1.0)
        u = camera.fx * pc[..., 0] / zs + camera.cx
        v = camera.fy * pc[..., 1] / zs + camera.cy
        ok = (z > range_m[0] + 0.01) & (z < range_m[1]) & (u >= mu) & (u <= camera.width - mu) & \
            (v >= mv) & (v <= camera.height - mv)
        out[s:s + chunk] = np.where(ok, facing[which[s:s + chunk]], 0.0)
    return out


def scene_obstacles(analysis: GapAnalysis, scene_points_m: np.ndarray | None, table: Any,
                    cell_m: float = 0.01) -> np.ndarray:
    """(K, 3) obstacle points for the clearance check: the scene above the table and the
    unseen space of the working volume, one per ``cell_m`` cell."""
    g = analysis.grid
    unknown = g.centres_m(np.argwhere(g.states == UNKNOWN))
    pts = unknown if scene_points_m is None else np.vstack([unknown, np.asarray(scene_points_m).reshape(-1, 3)])
    if table is not None:
        pts = pts[pts @ np.asarray(table.normal) + float(table.offset_m) > 0.5 * cell_m]
    if len(pts) == 0:
        return pts
    _, first = np.unique(np.floor(pts / cell_m).astype(np.int64), axis=0, return_index=True)
    return pts[first]


@dataclass
class _Feasibility:
    """Reachability and clearance of candidates, computed once each (a search with state)."""

    cams: np.ndarray
    cam2flange: np.ndarray
    checker: CollisionChecker | None
    table_clearance_m: float
    cache: dict[int, np.ndarray | str] = field(default_factory=dict)

    def joints(self, k: int) -> np.ndarray | str:
        """The view's joints (best IK branch), or why it cannot be taken."""
        if k not in self.cache:
            try:
                q = plan_robot_poses(self.cams[k][None], self.cam2flange,
                                     table_clearance_m=self.table_clearance_m).joints_rad[0]
                why = None if self.checker is None else self.checker.pose_reason(q)
                self.cache[k] = q if why is None else why
            except UnreachableError as exc:
                self.cache[k] = str(exc)
        return self.cache[k]

    @property
    def checked(self) -> int:
        return len(self.cache)


def _greedy(vis: np.ndarray, value: np.ndarray, feas: _Feasibility, cfg: ViewPlanConfig
            ) -> tuple[list[int], str, float]:
    """Candidates chosen greedily among the feasible ones; why it stopped.

    The objective is the weighted area times the best view quality (cosine of incidence)
    each target has so far: a view gains where it sees a target for the first time or
    more squarely than before (a monotone submodular objective, for which greedy choice
    is within 1 - 1/e of the best set).
    """
    best = np.zeros(vis.shape[1], dtype=np.float32)
    chosen: list[int] = []
    reason = f"{cfg.max_views} views (the most asked for)"
    while len(chosen) < cfg.max_views:
        gain = np.maximum(vis - best[None], 0.0).astype(np.float64) @ value
        pick = None
        for k in np.argsort(-gain, kind="stable"):  # feasibility is computed lazily, once per candidate
            if gain[k] < cfg.min_gain_m2:
                break
            if not isinstance(feas.joints(int(k)), str):
                pick = int(k)
                break
        if pick is None:
            best = float(gain.max()) if len(gain) else 0.0
            reason = ("nothing left that a view could add" if best < cfg.min_gain_m2 else
                      f"no reachable, clear view adds {cfg.min_gain_m2 * 1e6:.0f} mm^2 or more (the best unreachable "
                      f"one would add {best * 1e6:.0f} mm^2)")
            break
        chosen.append(pick)
        best = np.maximum(best, vis[pick])
    remaining = float(value[best == 0].sum())
    return chosen, reason, remaining


def _solve_sequence(seq: list[int], feas: _Feasibility) -> np.ndarray | str:
    """(len(seq), 6) joints of the views in this order, solved as a UR move sequence is (the
    first on its best IK branch, each next one nearest the previous: what ``cadless simulate
    --plan`` and any re-solving tool will find), checked for clearance; else why not."""
    try:
        q = plan_robot_poses(feas.cams[seq], feas.cam2flange, table_clearance_m=feas.table_clearance_m).joints_rad
    except UnreachableError as exc:
        return str(exc)
    if feas.checker is not None:
        for i, qi in enumerate(q):
            why = feas.checker.pose_reason(qi) or (feas.checker.motion_reason(q[i - 1], qi) if i else None)
            if why is not None:
                return f"view {i}: {why}"
    return q


def _sequence(chosen: list[int], feas: _Feasibility, start_joints: np.ndarray | None,
              max_solves: int = 8) -> tuple[list[int], list[np.ndarray], list[str]]:
    """The capture order: orders ranked by joint travel between the views' own best IK
    branches (cheap: no IK), exhaustively up to 7 views (else nearest neighbour), and the
    first of them whose sequence solves (:func:`_solve_sequence`) kept; when none of the
    ``max_solves`` best does, the view whose removal solves is dropped, and so on."""
    q_of = {k: np.asarray(feas.joints(k)) for k in chosen}

    def travel(seq: tuple[int, ...]) -> float:
        q = [q_of[k] for k in seq]
        steps = sum(float(np.abs(b - a).max()) for a, b in zip(q, q[1:]))
        return steps + (float(np.abs(q[0] - start_joints).max()) if start_joints is not None else 0.0)

    def orders(views: list[int]) -> list[tuple[int, ...]]:
        if len(views) <= 7:
            return sorted(itertools.permutations(views), key=travel)[:max_solves]
        seq, rest = [], list(views)
        cur = start_joints if start_joints is not None else q_of[rest[0]]
        while rest:
            k = min(rest, key=lambda j: float(np.abs(q_of[j] - cur).max()))
            seq.append(k)
            rest.remove(k)
            cur = q_of[k]
        return [tuple(seq)]

    views, why_last = list(chosen), ""
    while views:
        for seq in orders(views):
            q = _solve_sequence(list(seq), feas)
            if not isinstance(q, str):
                dropped = [f"candidate {k}: not reachable or clear within a move sequence" for k in chosen
                           if k not in seq]
                return list(seq), list(q), dropped
            why_last = q
        views = views[:-1]  # the view chosen last adds the least: drop it first
    return [], [], [f"no order of the chosen views solves as one move sequence ({why_last})"]


def _reason(analysis: GapAnalysis, targets: Targets, new: np.ndarray, cfg: ViewPlanConfig) -> tuple[float, str]:
    """Unweighted workpiece gap area a view adds first, and a line naming its main patch."""
    on_wp = np.array([analysis.patches[int(k)].on == "workpiece" for k in targets.patch], dtype=bool)
    gain = float(targets.area_m2[new & on_wp].sum())
    if not new.any():
        return 0.0, "no new gap in view"
    by_patch = np.bincount(targets.patch[new], weights=(targets.area_m2 * targets.weight)[new],
                           minlength=len(analysis.patches))
    top = analysis.patches[int(np.argmax(by_patch))]
    seen = float(targets.area_m2[new & (targets.patch == int(np.argmax(by_patch)))].sum())
    return gain, f"{top.why}: {seen * 1e6:.0f} of {top.area_m2 * 1e6:.0f} mm^2 in view"


def propose_views(analysis: GapAnalysis, camera: Any, cam2flange: np.ndarray, range_m: tuple[float, float],
                  cfg: ViewPlanConfig = ViewPlanConfig(), checker: CollisionChecker | None = None,
                  start_joints: np.ndarray | None = None) -> ViewProposal:
    """Up to ``cfg.max_views`` reachable views that see the most of the gaps.

    Parameters
    ----------
    analysis : GapAnalysis
    camera : CameraIntrinsics
        The camera of the scan (image size and focal lengths: the field of view).
    cam2flange : (4, 4) float64
        The hand-eye the robot is commanded with.
    range_m : (float, float)
        The sensor's depth range (:func:`cadless.scan.sensor_range.sensor_range_m`).
    cfg : ViewPlanConfig
    checker : CollisionChecker or None
        Refuses views and moves that collide; None checks reachability only.
    start_joints : (6,) float64 or None
        Where the arm is before the first view (the scan's last view), for the order.

    Returns
    -------
    ViewProposal
    """
    cfg = cfg.check()
    targets = gap_targets(analysis, cfg)
    if len(targets) == 0:
        return ViewProposal((), "the scan missed nothing that a view could add", 0, 0, 0.0)
    cams, labels = candidate_views(analysis, targets, range_m[0], cfg)
    occlusion = Occlusion(free_boundary_mesh(analysis.grid), robot_base_mesh())
    vis = visibility(targets, cams, camera, range_m, occlusion, cfg)
    feas = _Feasibility(cams, np.asarray(cam2flange, dtype=np.float64), checker, cfg.table_clearance_m)
    chosen, stop, remaining = _greedy(vis, targets.area_m2 * targets.weight, feas, cfg)
    if not chosen:
        return ViewProposal((), stop, len(cams), feas.checked, remaining)
    kept, joints, dropped = _sequence(chosen, feas, start_joints)
    if dropped:
        stop += f"; dropped (joint move not clear): {'; '.join(dropped)}"
    views, covered = [], np.zeros(len(targets), dtype=bool)
    for k, q in zip(kept, joints):
        new = (vis[k] > 0) & ~covered
        covered |= vis[k] > 0
        gain, why = _reason(analysis, targets, new, cfg)
        views.append(ProposedView(cams[k], UR5E.forward(q), q, gain, why, labels[k]))
        log.info("rescan view %d: %s (%s)", len(views), why, labels[k])
    return ViewProposal(tuple(views), stop, len(cams), feas.checked, remaining)
