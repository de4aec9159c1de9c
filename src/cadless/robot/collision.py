"""Collision-checked motion: every move of the program against the cell model, travel re-routed.

A program's moves, as the URScript executes them (:mod:`cadless.robot.urscript`):

* ``contact``: between two contact waypoints (``movep`` under force control), and the
  touch-stop down to the first and the retract from the last one (along tool z). The
  pad's contact layer (:attr:`cadless.robot.cellmodel.ToolGeometry.pad_m`) may touch the
  workpiece here; the rest of the tool, the links and the camera may not, nor the pad the
  table or anything else (clearance at least ``contact_clearance_m``).
* ``free``: approach, retract and travel (``movel``, Cartesian: positions linear,
  orientation slerped) and the moves from and to the safe home (``movej``: joints
  linear). Nothing may come closer than ``min_clearance_m`` to the scene.

Each move is sampled at a step derived from the clearance asked for (half of it, for the
fastest-moving point of the arm: per joint, a bound on how far its outboard robot, tool
and camera reach from its axis, :func:`joint_levers_m`), not at a fixed count; every
sample's inverse kinematics is the solution nearest to the previous one, as the
controller's would be, and the joints at each waypoint are where that sampled move ends
(:func:`cadless.robot.frames.executed_chain`): a controller follows a ``movel``
continuously in the configuration it is in, so each pass is checked in the configuration
it is executed in. A ``movel`` along which the joints jump between two samples (more than
:data:`~cadless.robot.frames.MAX_JOINT_STEP_RAD`) is a failing move. All samples of all
moves are measured in one batched call of
:meth:`cadless.robot.cellmodel.CellModel.clearance`.

:func:`check_and_repair` re-plans a pass that meets the scene (tool turns and joint-move
entries in each inverse-kinematics branch, chosen with the collision check), trims what
is still too close, turns a ``movel`` that changes configuration into a joint move,
routes a colliding joint move through a via posture, and re-routes a colliding travel: up
to a height clear of the scene's top, over, and down (the integrator's usual way), at
increasing heights; only when no route is found the job is refused with
:class:`CollisionError` naming the segment, the move and the body.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from cadless.errors import StageError
from cadless.robot.cellmodel import BODIES, OBJECTS, CellModel, ToolGeometry, cell_model
from cadless.robot.configuration import chain, chain_pass, pass_jump, rz
from cadless.robot.frames import (HOME_JOINTS_RAD, MAX_JOINT_STEP_RAD, executed_chain, flange2base_from_tcp,
                                  joint_moves, sample_movel, tcp2base_matrices)
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory


log = logging.getLogger(__name__)


class CollisionError(StageError):
    """No collision-free motion was found (names the segment, the move and the body).

    Attributes
    ----------
    body : str or None
        The body (:data:`cadless.robot.cellmodel.BODIES`) that came too close, when the
        refusal is a clearance one; None otherwise (unreachable, a joint jump).
    """

    def __init__(self, message: str, body: str | None = None):
        super().__init__(message)
        self.body = body


@dataclass(frozen=True)
class CollisionConfig:
    """What the motion check asks for (SI units).

    Attributes
    ----------
    min_clearance_m : float, metres
        Clearance of every free move (approach, retract, travel, home), whole robot.
    contact_clearance_m : float, metres
        Clearance of links, camera, and the tool against anything but the workpiece,
        during contact passes.
    lift_extra_m : tuple of float, metres
        Extra heights tried, in order, above the lowest clear travel height.
    home_joints_rad : (6,) float, radians, or None
        The safe home the program starts and ends at (``movej``); None: no home moves.
    """

    min_clearance_m: float = 0.010
    contact_clearance_m: float = 0.002
    lift_extra_m: tuple[float, ...] = (0.0, 0.05, 0.10, 0.20)
    home_joints_rad: tuple[float, ...] | None = HOME_JOINTS_RAD


@dataclass(frozen=True, eq=False)
class Motion:
    """Waypoints as flat arrays (base frame) and the joints of each.

    Attributes
    ----------
    positions_m : (N, 3) float64, metres
    rotations : (N, 3, 3) float64, ``tcp2base``
    kind : (N,) int8 (contact, approach, retract)
    segment : (N,) int64
    joints_rad : (N, 6) float64, radians
    joint_move : (N,) bool or None
        Waypoints reached by a joint move (``movej``: a segment entered in another arm
        configuration) rather than a linear one.
    via_rad : (N, 6) float64, radians, or None
        For a waypoint reached by a joint move: the configuration the move passes through
        first (two joint moves, ``movej(via)`` then into the waypoint); NaN: none.
    """

    positions_m: np.ndarray
    rotations: np.ndarray
    kind: np.ndarray
    segment: np.ndarray
    joints_rad: np.ndarray
    joint_move: np.ndarray | None = None
    via_rad: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class MoveReport:
    """The clearance of every move of a program.

    Attributes
    ----------
    clearance_m : (N + 1,) float64, metres
        Smallest clearance (sphere model, its error already subtracted) along the move
        that ends at waypoint ``i`` (``[0]``: from home to the first waypoint); for the
        move back home: ``[N]``.
    body, obj : (N + 1,) int
        The closest body (:data:`BODIES`) and object (:data:`OBJECTS`) of each move.
    contact_move : (N + 1,) bool
        Whether the move is a contact move (its clearance excludes tool and workpiece).
    closest_m : (N + 1, 3) float64, metres, base frame
        TCP position at the sample of smallest clearance of each move.
    leg : (N + 1,) bool
        Free moves along tool z next to the surface (into the pose above the first
        contact, out of the pose above the last): held to the contact clearance, as
        the pass itself (the wrist is as low there as over the surface).
    flip : (N + 1,) bool or None
        Linear moves along which the joints jump (a configuration change a controller
        cannot follow in a ``movel``); their clearance is -inf.
    """

    clearance_m: np.ndarray
    body: np.ndarray
    obj: np.ndarray
    contact_move: np.ndarray
    closest_m: np.ndarray
    leg: np.ndarray | None = None
    flip: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def worst(self, free: bool) -> int:
        """Index of the move of smallest clearance among free (or contact) moves; -1 if none."""
        near = self.contact_move | (self.leg if self.leg is not None else False)
        sel = np.flatnonzero(near != free)
        return int(sel[np.argmin(self.clearance_m[sel])]) if len(sel) else -1

    def to_json(self) -> dict:
        """Summary for ``metrics.json`` (metres)."""
        out: dict = {}
        for name, free in (("free", True), ("contact", False)):
            i = self.worst(free)
            if i >= 0:
                out[f"min_{name}_clearance_m"] = round(float(self.clearance_m[i]), 5)
                out[f"closest_{name}"] = {"move": i, "body": BODIES[int(self.body[i])],
                                          "object": OBJECTS[int(self.obj[i])],
                                          "tcp_m": [round(float(v), 5) for v in self.closest_m[i]]}
        out["home_return_clearance_m"] = round(float(self.clearance_m[-1]), 5)
        out["definition"] = ("smallest distance of the robot, tool and camera (sphere model, its error "
                             "subtracted) to the table, workpiece, scene and keep-out boxes along each move; "
                             "contact moves exclude the tool against the workpiece")
        return {**out, **self.extra}


def _ik_chain(cell: CellModel, positions_m: np.ndarray, rotations: np.ndarray, tcp2flange: np.ndarray,
              near_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(joints (K, 6), ok (K,)) along poses, each nearest to the previous solution."""
    return chain(cell.robot, positions_m, rotations, tcp2flange, near_rad)


def joint_levers_m(cell: CellModel) -> np.ndarray:
    """(6,) metres: for each joint, a bound on the distance of any sphere of the robot, tool
    and camera (its centre plus radius) that the joint moves from the joint's axis.

    Joint ``j`` turns about the z axis through the origin of DH frame ``j - 1``; a sphere on
    frame ``k >= j`` lies within ``|c| + r`` of frame ``k``'s origin, which is within the
    links ``j .. k`` (each ``sqrt(a^2 + d^2)``) of frame ``j - 1``'s. A joint move of
    ``dq`` moves no point of the robot by more than ``sum_j lever_j |dq_j|``.
    """
    link = np.hypot(np.asarray(cell.robot.a_m, float), np.asarray(cell.robot.d_m, float))   # frame m-1 -> m
    reach = np.linalg.norm(cell.spheres.centers_m, axis=1) + cell.spheres.radii_m
    out = np.zeros(6)
    for j in range(1, 7):
        moved = cell.spheres.frame >= j
        if moved.any():
            k = cell.spheres.frame[moved]
            out[j - 1] = float((reach[moved] + np.array([link[j - 1:kk].sum() for kk in k])).max())
    return out


def axis_distances_m(cell: CellModel, joints_rad: np.ndarray) -> np.ndarray:
    """(K, 6) metres: per configuration and joint, the largest distance of a sphere the joint
    moves (its centre plus radius) from the joint's axis."""
    q = np.atleast_2d(joints_rad)
    frames = cell.robot.link_frames(q)                      # (K, 7, 4, 4)
    c = cell.sphere_centers(q)                               # (K, S, 3)
    r = cell.spheres.radii_m
    out = np.zeros((len(q), 6))
    for j in range(1, 7):
        moved = np.flatnonzero(cell.spheres.frame >= j)
        if not len(moved):
            continue
        v = c[:, moved] - frames[:, j - 1, None, :3, 3]
        z = frames[:, j - 1, None, :3, 2]
        radial = v - np.sum(v * z, axis=2, keepdims=True) * z
        out[:, j - 1] = (np.linalg.norm(radial, axis=2) + r[moved]).max(axis=1)
    return out


def _densify_joints(q0: np.ndarray, q: np.ndarray, step_m: float, levers_m: np.ndarray,
                    cell: CellModel | None = None) -> np.ndarray:
    """Joint samples from ``q0`` through ``q`` (K, 6), linear in joint space between them, no
    point of the robot moving more than ``step_m`` per sample (excluding ``q0``).

    A joint move of ``dq`` moves no point by more than ``sum_j lever_j |dq_j|``; with
    ``cell`` the lever of each step is the robot's own distance from each axis at the step's
    start (:func:`axis_distances_m`) plus the most it can change on the way (the bound of
    ``levers_m``, :func:`joint_levers_m`), else ``levers_m`` itself.
    """
    pts = np.vstack([q0, q])
    dq = np.abs(np.diff(pts, axis=0))
    lever = np.broadcast_to(levers_m, dq.shape)
    finite = np.isfinite(pts).all(axis=1)
    if cell is not None and finite.all():
        grow = dq @ levers_m
        lever = np.minimum(axis_distances_m(cell, pts[:-1]) + grow[:, None], levers_m)
    counts = np.einsum("ij,ij->i", np.nan_to_num(dq), lever)
    out = []
    for a, b, reach in zip(pts[:-1], pts[1:], counts):
        n = max(1, int(math.ceil(float(reach) / step_m))) if np.isfinite(b).all() else 1
        t = np.arange(1, n + 1) / n
        out.append(a + t[:, None] * (b - a))
    return np.vstack(out)


class MoveSampler:
    """Collects the samples of many moves, measures them in one call, and gives each move's worst.

    Attributes
    ----------
    cell : CellModel
    tcp2flange : (4, 4) float64
    cfg : CollisionConfig
    cache : dict
        Results of moves measured before (by the move's own inputs: its kind, end poses and
        start joints), shared over the rounds of :func:`check_and_repair`, where most moves
        stay as they were; a move found there is neither sampled nor measured again.
    """

    def __init__(self, cell: CellModel, tcp2flange: np.ndarray, cfg: CollisionConfig,
                 cache: dict | None = None) -> None:
        self.cell, self.tcp2flange, self.cfg = cell, tcp2flange, cfg
        self.joints: list[np.ndarray] = []
        self.tcp: list[np.ndarray] = []
        self.contact: list[np.ndarray] = []
        self.owner: list[np.ndarray] = []
        self.unreachable: set[int] = set()
        self.flips: set[int] = set()           # moves whose joints jump between two samples
        self.cache = {} if cache is None else cache
        self.levers_m = joint_levers_m(cell)
        self.keys: dict[int, bytes] = {}       # move -> its cache key (measured here)
        self.ends: dict[int, np.ndarray] = {}  # move -> joints at its end (Cartesian moves)
        self.known: dict[int, tuple] = {}      # move -> its cached result

    def _lookup(self, move: int, *parts: object) -> tuple | None:
        key = b"|".join(p.tobytes() if isinstance(p, np.ndarray) else str(p).encode() for p in parts)
        hit = self.cache.get(key)
        if hit is not None:
            self.known[move] = hit
        else:
            self.keys[move] = key
        return hit

    def step_m(self, contact: bool) -> float:
        return _step_m(self.cfg, contact)

    def add_movel(self, move: int, p0: np.ndarray, r0: np.ndarray, q0: np.ndarray, p1: np.ndarray,
                  r1: np.ndarray, contact: bool) -> np.ndarray:
        """Add a Cartesian move; returns the joints at its end (NaN if unreachable)."""
        hit = self._lookup(move, "l", contact, p0, r0, q0, p1, r1)
        if hit is not None:
            return hit[4]
        step = self.step_m(contact)
        ps, rs = sample_movel(p0, r0, p1, r1, step)
        q, ok = _ik_chain(self.cell, ps, rs, self.tcp2flange, q0)
        if ok.all() and np.abs(np.diff(np.vstack([q0, q]), axis=0)).max() > MAX_JOINT_STEP_RAD:
            self.flips.add(move)   # a controller would stop (or flip the arm) there
        if not ok.all():
            self.unreachable.add(move)
            q = q[ok] if ok.any() else np.zeros((0, 6))
            ps = ps[ok]
        end = q[-1] if len(q) and ok[-1] else np.full(6, np.nan)
        self.ends[move] = end
        if len(q):
            dense = _densify_joints(q0, q, step, self.levers_m, self.cell)
            self._add(move, dense, contact)
        return end

    def add_movej(self, move: int, q0: np.ndarray, q1: np.ndarray) -> None:
        """Add a joint-space move."""
        if self._lookup(move, "j", q0, q1) is None:
            self._add(move, _densify_joints(q0, q1[None], self.step_m(False), self.levers_m, self.cell), False)

    def add_via(self, move: int, q0: np.ndarray, via: np.ndarray, q1: np.ndarray) -> None:
        """Add two joint-space moves, ``q0`` to ``via`` to ``q1``, as one move."""
        if self._lookup(move, "v", q0, via, q1) is None:
            self._add(move, _densify_joints(q0, np.vstack([via, q1]), self.step_m(False), self.levers_m, self.cell),
                      False)

    def add_configs(self, move: int, q: np.ndarray, contact: bool) -> None:
        """Add configurations as they are (contact waypoints, already closely spaced)."""
        q = np.atleast_2d(q)
        if self._lookup(move, "c", contact, q) is None:
            self._add(move, q, contact)

    def _add(self, move: int, q: np.ndarray, contact: bool) -> None:
        self.joints.append(q)
        self.contact.append(np.full(len(q), contact))
        self.owner.append(np.full(len(q), move))

    def measure(self, n_moves: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(clearance, body, obj, closest TCP) per move; clearance -inf for an unreachable move."""
        clear = np.full(n_moves, np.inf)
        body = np.zeros(n_moves, int)
        obj = np.zeros(n_moves, int)
        closest = np.full((n_moves, 3), np.nan)
        if self.joints:
            q = np.vstack(self.joints)
            owner = np.concatenate(self.owner)
            c, b, o = self.cell.clearance(q, np.concatenate(self.contact))
            c = c - self.cell.model_error_m
            order = np.lexsort((c, owner))
            first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
            mv = owner[first]
            clear[mv], body[mv], obj[mv] = c[first], b[first], o[first]
            fl = self.cell.robot.forward(q[first])
            closest[mv] = (fl @ self.tcp2flange)[:, :3, 3]
        for m in self.unreachable | self.flips:
            clear[m] = -np.inf
        for m, key in self.keys.items():
            self.cache[key] = (clear[m], body[m], obj[m], closest[m].copy(), self.ends.get(m), m in self.flips)
        for m, (c, b, o, t, _, flip) in self.known.items():
            clear[m], body[m], obj[m], closest[m] = c, b, o, t
            if flip:
                self.flips.add(m)
        return clear, body, obj, closest


def home_nearest(cell: CellModel, home_rad: np.ndarray, near_rad: np.ndarray) -> np.ndarray:
    """The configuration of the home's flange pose nearest to ``near_rad`` (what the
    program's last ``movej(get_inverse_kin(home pose, qnear=current joints))`` reaches)."""
    sols = cell.robot.inverse(cell.robot.forward(home_rad), near_rad)
    return sols[0] if len(sols) else np.asarray(home_rad, float)


def check_motion(motion: Motion, cell: CellModel, tcp2flange: np.ndarray,
                 cfg: CollisionConfig = CollisionConfig(), cache: dict | None = None) -> MoveReport:
    """Measure every move of a program (see the module docstring).

    Parameters
    ----------
    motion : Motion
        The waypoints in execution order with their joints.
    cell : CellModel
    tcp2flange : (4, 4) float64
    cfg : CollisionConfig
    cache : dict, optional
        Moves measured before (:class:`MoveSampler`); updated.

    Returns
    -------
    MoveReport
        Move ``i`` ends at waypoint ``i`` (move 0 from home, move ``N`` back home).
    """
    n = len(motion.positions_m)
    sampler = MoveSampler(cell, tcp2flange, cfg, cache)
    kind, seg = motion.kind, motion.segment
    is_contact_move = np.zeros(n + 1, bool)
    home = None if cfg.home_joints_rad is None else np.asarray(cfg.home_joints_rad, float)
    if n and home is not None:
        sampler.add_movej(0, home, motion.joints_rad[0])
    leg = np.zeros(n + 1, bool)
    for i in range(1, n):
        a, b = kind[i - 1], kind[i]
        same = seg[i] == seg[i - 1]
        contact = same and (b == CONTACT or a == CONTACT)
        is_contact_move[i] = contact
        # The legs along tool z next to the surface: into the pose above the first contact,
        # out of the pose above the last one.
        leg[i] = same and ((b == APPROACH and i + 1 < n and kind[i + 1] == CONTACT and seg[i + 1] == seg[i])
                           or (a == RETRACT and i >= 2 and kind[i - 2] == CONTACT))
        if contact and a == CONTACT and b == CONTACT:
            sampler.add_configs(i, motion.joints_rad[i], True)
        elif motion.joint_move is not None and motion.joint_move[i]:
            via = None if motion.via_rad is None else motion.via_rad[i]
            if via is not None and np.isfinite(via).all():
                sampler.add_via(i, motion.joints_rad[i - 1], via, motion.joints_rad[i])
            else:
                sampler.add_movej(i, motion.joints_rad[i - 1], motion.joints_rad[i])
        else:
            sampler.add_movel(i, motion.positions_m[i - 1], motion.rotations[i - 1], motion.joints_rad[i - 1],
                              motion.positions_m[i], motion.rotations[i], contact)
    if n and home is not None:
        sampler.add_movej(n, motion.joints_rad[-1], home_nearest(cell, home, motion.joints_rad[-1]))
    clear, body, obj, closest = sampler.measure(n + 1)
    clear[~np.isfinite(clear) & (clear > 0)] = cell.cutoff_m
    flip = np.zeros(n + 1, bool)
    flip[sorted(sampler.flips)] = True
    return MoveReport(clear, body, obj, is_contact_move, closest, leg, flip)


@dataclass(frozen=True, eq=False)
class Waypoints:
    """A program as flat arrays (base frame): what the repair reads and writes.

    Attributes
    ----------
    positions_m : (N, 3) float64, metres
    rotations : (N, 3, 3) float64
    speed_m_s : (N,) float64
    force_n : (N,) float64
    kind : (N,) int8
    segment : (N,) int64, non-decreasing from 0
    labels : tuple of str, one per segment
    entry_joints_rad : (S, 6) float64 or None
        Per segment, the configuration it is entered in by a joint move (NaN: a linear move
        from the previous segment); see :attr:`cadless.trajectory.Trajectory.entry_joints_rad`.
    via_joints_rad : (S, 6) float64 or None
        Per segment, a configuration the program moves to by a joint move before its entry
        (NaN: none); see :attr:`cadless.trajectory.Trajectory.via_joints_rad`.
    """

    positions_m: np.ndarray
    rotations: np.ndarray
    speed_m_s: np.ndarray
    force_n: np.ndarray
    kind: np.ndarray
    segment: np.ndarray
    labels: tuple[str, ...]
    entry_joints_rad: np.ndarray | None = None
    via_joints_rad: np.ndarray | None = None

    def take(self, index: np.ndarray) -> Waypoints:
        return Waypoints(self.positions_m[index], self.rotations[index], self.speed_m_s[index],
                         self.force_n[index], self.kind[index], self.segment[index], self.labels,
                         self.entry_joints_rad, self.via_joints_rad)

    def via(self, segment: int) -> np.ndarray | None:
        """The via configuration before ``segment``'s entry, or None."""
        if self.via_joints_rad is None or not np.isfinite(self.via_joints_rad[segment]).all():
            return None
        return self.via_joints_rad[segment]

    def entry(self, segment: int) -> np.ndarray | None:
        """The joint-move entry configuration of ``segment``, or None."""
        if self.entry_joints_rad is None or not np.isfinite(self.entry_joints_rad[segment]).all():
            return None
        return self.entry_joints_rad[segment]


def _describe(w: Waypoints, report: MoveReport, move: int) -> str:
    n = len(w.positions_m)
    body, obj = BODIES[int(report.body[move])], OBJECTS[int(report.obj[move])]
    if report.contact_move[move] and body == "tool" and obj == "workpiece":
        body = "tool (behind the pad's contact layer)"   # only the pad may touch the part
    if move == 0:
        where = "the move from home to the first pass"
    elif move >= n:
        where = "the move from the last pass back home"
    else:
        s0, s1 = int(w.segment[move - 1]), int(w.segment[move])
        l0, l1 = w.labels[s0] or f"segment {s0}", w.labels[s1] or f"segment {s1}"
        where = (f"the travel from segment {s0} ({l0}) to segment {s1} ({l1})" if s0 != s1
                 else f"segment {s1} ({l1}), waypoint {move}")
    c = report.clearance_m[move]
    if report.flip is not None and report.flip[move]:
        what = (f"changes the arm configuration along the move (a joint jump of more than "
                f"{math.degrees(MAX_JOINT_STEP_RAD):.0f} deg: a controller would stop or flip the arm)")
    else:
        what = "is not reachable by the robot" if not np.isfinite(c) else \
            f"brings the {body} within {1e3 * c:.1f} mm of the {obj}"
    return f"{where} {what}"


def _body_at(report: MoveReport, move: int) -> str | None:
    """The body :func:`_describe` names for ``move`` (None: unreachable or a joint jump)."""
    if (report.flip is not None and report.flip[move]) or not np.isfinite(report.clearance_m[move]):
        return None
    return BODIES[int(report.body[move])]


def _failing(report: MoveReport, cfg: CollisionConfig) -> np.ndarray:
    near = report.contact_move | (report.leg if report.leg is not None else False)
    need = np.where(near, cfg.contact_clearance_m, cfg.min_clearance_m)
    return np.flatnonzero(report.clearance_m < need - 1e-9)


def _lift_height(cell: CellModel, q: np.ndarray, p_tcp: np.ndarray, cfg: CollisionConfig) -> float:
    """TCP height at which the robot in configuration ``q`` (same orientation) clears the
    scene's top by the clearance: how far the robot reaches below its TCP, above the top."""
    c = cell.sphere_centers(q[None])[0]
    below = float(p_tcp[2] - (c[:, 2] - cell.spheres.radii_m).min())
    return cell.top_m + cfg.min_clearance_m + cell.model_error_m + max(below, 0.0)


def _with_lifts(base: Waypoints, levels: dict[int, int], tcp2flange: np.ndarray, cell: CellModel,
                cfg: CollisionConfig) -> tuple[Waypoints, np.ndarray, np.ndarray]:
    """``base`` with the travel into base waypoint ``j`` lifted for every ``j`` in ``levels``:
    up from ``j - 1`` (same orientation), over at one height, down to ``j`` (gap 0: only the
    descent to the first waypoint; gap N: only the rise from the last one), at the lowest
    clear height plus ``cfg.lift_extra_m[level]``.

    Returns the waypoints, and per waypoint its base index (-1 if inserted) and its gap
    (-1 if a base waypoint).
    """
    n = len(base.positions_m)
    joints = _joints(cell, base, tcp2flange, cfg) if levels else np.zeros((n, 6))
    order: list[tuple[int, int, np.ndarray | None, int]] = []   # (base index, gap, position, kind)
    for j in range(n + 1):
        if j in levels:
            ends = [i for i in (j - 1, j) if 0 <= i < n]
            z = max(_lift_height(cell, joints[i], base.positions_m[i], cfg) for i in ends) + cfg.lift_extra_m[levels[j]]
            if j - 1 >= 0 and z > base.positions_m[j - 1, 2] + 1e-6:
                order.append((j - 1, j, np.r_[base.positions_m[j - 1, :2], z], RETRACT))
            if j < n and z > base.positions_m[j, 2] + 1e-6:
                order.append((j, j, np.r_[base.positions_m[j, :2], z], APPROACH))
        if j < n:
            order.append((j, -1, None, int(base.kind[j])))
    src = np.array([o[0] for o in order], int)
    gap = np.array([o[1] for o in order], int)
    pos = np.array([o[2] if o[2] is not None else base.positions_m[o[0]] for o in order]).reshape(-1, 3)
    travel = np.array([base.speed_m_s[min(o[1], n - 1)] if o[1] >= 0 else base.speed_m_s[o[0]] for o in order])
    built = Waypoints(pos, base.rotations[src], travel, np.where(gap >= 0, 0.0, base.force_n[src]),
                      np.array([o[3] for o in order], np.int8), base.segment[src], base.labels,
                      base.entry_joints_rad, base.via_joints_rad)
    return built, np.where(gap >= 0, -1, src), gap


#: Heights above the scene's top tried for a via over a joint move's ends, metres.
VIA_HEIGHTS_M = (0.10, 0.20)


def _via_candidates(cell: CellModel, a: np.ndarray, b: np.ndarray, home: np.ndarray,
                    cfg: CollisionConfig) -> list[np.ndarray]:
    """Configurations to route a joint move from ``a`` to ``b`` through, most natural first:
    above the end ``b`` and above the start ``a`` (the flange raised to :data:`VIA_HEIGHTS_M`
    over the scene's top, same orientation, the branch of that end), the home (each joint
    the 2 pi turn of its value nearest to ``a``, to ``b``, to their mean; the elbow within
    +-180 deg), then the arm
    upright (shoulder -90 deg, elbow straight) over the base angle of ``b``, of ``a`` and
    between, the wrist as at ``b``. Radians."""
    out = []
    for h in VIA_HEIGHTS_M:
        for q in (b, a):
            f2b = cell.robot.forward(q)
            low = float(cell.robot.link_frames(q[None])[0, 1:, 2, 3].min())   # the arm's lowest joint
            f2b[2, 3] += max(0.0, cell.top_m + cfg.min_clearance_m + h - low)
            sols = cell.robot.inverse(f2b, q)
            if len(sols):
                out.append(sols[0])
    mid = (a + b) / 2
    out += _elbow_within([home + 2 * np.pi * np.round((ref - home) / (2 * np.pi)) for ref in (a, b, mid)])
    for q1 in (b[0], a[0], mid[0]):
        out.append(np.r_[q1, -np.pi / 2, 0.0, b[3:]])
    return out


def _clear_via(cell: CellModel, a: np.ndarray, b: np.ndarray, cfg: CollisionConfig) -> np.ndarray | None:
    """The first of :func:`_via_candidates` through which both joint moves (``a`` to it, it to
    ``b``) keep the whole robot ``cfg.min_clearance_m`` from the scene, or None."""
    home = np.asarray(cfg.home_joints_rad if cfg.home_joints_rad is not None else HOME_JOINTS_RAD, float)
    limits = np.asarray(cell.robot.joint_limits_rad, float)
    levers = joint_levers_m(cell)
    for via in _via_candidates(cell, a, b, home, cfg):
        if np.any(via < limits[:, 0]) or np.any(via > limits[:, 1]):
            continue
        path = _densify_joints(a, np.vstack([via, b]), _step_m(cfg, False), levers, cell)
        c, _, _ = cell.clearance(path)
        if float(c.min()) - cell.model_error_m >= cfg.min_clearance_m:
            return via
    return None


def _route_by_vias(base: Waypoints, built: Waypoints, joints: np.ndarray, bad: np.ndarray, report: MoveReport,
                   cell: CellModel, cfg: CollisionConfig, tried: set[bytes]) -> tuple[Waypoints, list[str]] | None:
    """``base`` with a via configuration (:func:`_clear_via`) for each failing joint move into a
    pass that has one; None when none was found (each move is searched once, by its ends)."""
    jm = joint_moves(built.segment, built.entry_joints_rad)
    vias = None
    notes = []
    for i in map(int, bad):
        if not (0 < i < len(built.positions_m) and jm[i]) or report.flip[i]:
            continue
        key = joints[i - 1].tobytes() + joints[i].tobytes()
        if key in tried:
            continue
        tried.add(key)
        via = _clear_via(cell, joints[i - 1], joints[i], cfg)
        log.debug("via for the joint move into waypoint %d (segment %d): %s", i, int(built.segment[i]),
                  "none clear" if via is None else np.round(via, 3))
        if via is None:
            continue
        s = int(built.segment[i])
        if vias is None:
            vias = (np.full((len(base.labels), 6), np.nan) if base.via_joints_rad is None
                    else np.array(base.via_joints_rad, dtype=np.float64))
        vias[s] = via
        notes.append(f"segment {s} ({base.labels[s] or 'pass'}): the joint move into it goes through a posture "
                     "clear of the scene")
    return None if vias is None else (replace(base, via_joints_rad=vias), notes)


def _to_joint_move(base: Waypoints, built: Waypoints, joints: np.ndarray, gap: int, entered: set[int]) -> bool:
    """Whether the travel into base waypoint ``gap`` is a linear move into the first waypoint
    of a segment not yet given a joint-move entry here (one it can be given)."""
    if not 0 < gap < len(base.positions_m) or base.segment[gap] == base.segment[gap - 1]:
        return False
    s = int(base.segment[gap])
    first = int(np.searchsorted(built.segment, s))
    return s not in entered and base.entry(s) is None and bool(np.isfinite(joints[first]).all())


def _with_entry(base: Waypoints, built: Waypoints, joints: np.ndarray, gap: int) -> Waypoints:
    """``base`` with the segment starting at base waypoint ``gap`` entered by a joint move in the
    configuration the program has there now (its first waypoint in ``built``)."""
    s = int(base.segment[gap])
    entries = (np.full((len(base.labels), 6), np.nan) if base.entry_joints_rad is None
               else np.array(base.entry_joints_rad, dtype=np.float64))
    entries[s] = joints[int(np.searchsorted(built.segment, s))]
    return replace(base, entry_joints_rad=entries)


def _done(label: str, labels: set[str]) -> bool:
    """Whether ``label`` or a pass it was cut from (``face left`` of ``face left/1``) is in ``labels``."""
    parts = label.split("/")
    return any("/".join(parts[:k]) in labels for k in range(1, len(parts) + 1))


def _segment_after(i: int, base: Waypoints, base_of: np.ndarray, gap_of: np.ndarray) -> int:
    """The base segment a free move ending at built waypoint ``i`` leads into (-1: none, the
    move back home)."""
    j = _gap_of_move(i, base_of, gap_of, len(base.positions_m))
    return int(base.segment[j]) if 0 <= j < len(base.positions_m) else -1


def _gap_of_move(i: int, base_of: np.ndarray, gap_of: np.ndarray, n_base: int) -> int:
    """The base gap (travel into base waypoint ``j``) that a free move ending at ``i`` belongs to."""
    n = len(base_of)
    if i >= n:
        return int(gap_of[n - 1]) if n and gap_of[n - 1] >= 0 else n_base
    if gap_of[i] >= 0:
        return int(gap_of[i])
    if i > 0 and gap_of[i - 1] >= 0:
        return int(gap_of[i - 1])
    return int(base_of[i])


def _area(label: str) -> str:
    """The area a pass comes from: ``edges`` of ``edges[2]`` (``face front`` of ``face front/1``)."""
    return label.split("[")[0].split("/")[0]


def _area_keeps_a_pass(w: Waypoints, keep: np.ndarray, seg: int) -> bool:
    """Whether another pass of the same area as ``seg`` keeps at least two contact waypoints."""
    area = _area(w.labels[seg])
    for other, label in enumerate(w.labels):
        if other != seg and _area(label) == area:
            if ((w.segment == other) & (w.kind == CONTACT) & keep).sum() >= 2:
                return True
    return False


def _rebuild_passes(w: Waypoints, keep_contact: np.ndarray) -> tuple[Waypoints, list[str]]:
    """The passes with the contact waypoints not kept removed: a pass split by removed ones
    becomes several passes, each with its approach and retract at the original distance."""
    rows: list[tuple] = []
    labels: list[str] = []
    entries: list[np.ndarray] = []
    vias: list[np.ndarray] = []
    notes: list[str] = []
    for s in range(len(w.labels)):
        idx = np.flatnonzero(w.segment == s)
        c = idx[w.kind[idx] == CONTACT]
        if not len(c):
            continue
        a = idx[w.kind[idx] == APPROACH]
        r = idx[w.kind[idx] == RETRACT]
        d_app = float(np.linalg.norm(w.positions_m[a[-1]] - w.positions_m[c[0]])) if len(a) else 0.02
        d_ret = float(np.linalg.norm(w.positions_m[r[0]] - w.positions_m[c[-1]])) if len(r) else 0.02
        v_app = float(w.speed_m_s[a[-1]]) if len(a) else float(w.speed_m_s[c[0]])
        v_ret = float(w.speed_m_s[r[0]]) if len(r) else v_app
        v_touch = float(w.speed_m_s[c[0]])
        kept = keep_contact[c]
        label = w.labels[s]
        if not kept.all():
            notes.append(f"segment {s} ({label or 'pass'}): {int((~kept).sum())} of {len(c)} contact waypoints "
                         "dropped where the robot would meet the scene")
        runs = np.split(c[kept], np.flatnonzero(np.diff(np.flatnonzero(kept)) > 1) + 1) if kept.any() else []
        runs = [run for run in runs if len(run) >= 2]
        for k, run in enumerate(runs):
            seg = len(labels)
            labels.append(label if len(runs) == 1 else f"{label}/{k}")
            entry = w.entry(s) if k == 0 else None   # the pieces after the first continue linearly
            entries.append(np.full(6, np.nan) if entry is None else entry)
            via = w.via(s) if k == 0 else None
            vias.append(np.full(6, np.nan) if via is None else via)
            z0, z1 = w.rotations[run[0]][:, 2], w.rotations[run[-1]][:, 2]
            rows.append((w.positions_m[run[0]] - d_app * z0, w.rotations[run[0]], v_app, 0.0, APPROACH, seg))
            for j, i in enumerate(run):
                speed = v_touch if j == 0 else float(w.speed_m_s[i])
                rows.append((w.positions_m[i], w.rotations[i], speed, float(w.force_n[i]), CONTACT, seg))
            rows.append((w.positions_m[run[-1]] - d_ret * z1, w.rotations[run[-1]], v_ret, 0.0, RETRACT, seg))
    if not rows:
        return Waypoints(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0), np.zeros(0, np.int8),
                         np.zeros(0, np.int64), ()), notes
    cols = list(zip(*rows))
    entry_rows = np.array(entries) if w.entry_joints_rad is not None else None
    via_rows = np.array(vias) if w.via_joints_rad is not None else None
    return Waypoints(np.array(cols[0]), np.array(cols[1]), np.array(cols[2]), np.array(cols[3]),
                     np.array(cols[4], np.int8), np.array(cols[5], np.int64), tuple(labels), entry_rows,
                     via_rows), notes


#: Turns of the tool about its own axis tried on a pass that meets the scene (a round pad
#: works the same at any turn; the camera and the wrist move).
TOOL_TURNS_RAD = tuple(math.radians(a) for a in (90, 180, 270, 45, 135, 225, 315))


def _turn_passes(w: Waypoints, segments: list[int], tcp2flange: np.ndarray, cell: CellModel,
                 cfg: CollisionConfig, joint_move: bool = False) -> tuple[Waypoints, list[str]]:
    """Re-plan each of ``segments`` in the way through it that leaves the fewest of its
    configurations too close to the scene: each turn about tool z of :data:`TOOL_TURNS_RAD`,
    each entered as it is (continuing from the previous pass, or its joint-move entry) and in
    every inverse-kinematics branch of its first waypoint by a joint move (``movej``; ties:
    a clear joint move, then the largest clearance; a new joint move only where it is
    better). A segment nothing improves is left as it is. ``joint_move``: only joint-move
    entries (the linear move into the pass changes the arm's configuration on the way).
    Segments are re-planned in order, each from where the one before it now ends."""
    entries = (np.full((len(w.labels), 6), np.nan) if w.entry_joints_rad is None
               else np.array(w.entry_joints_rad, dtype=np.float64))
    cur = replace(w, rotations=w.rotations.copy(), entry_joints_rad=entries)
    notes = []
    start = np.asarray(cfg.home_joints_rad if cfg.home_joints_rad is not None else HOME_JOINTS_RAD, float)
    q_all, ok_all = chained_joints(cell, cur, tcp2flange, start, cfg)
    for seg in sorted(segments):
        idx = np.flatnonzero(w.segment == seg)
        best = _best_way(cur, idx, q_all, ok_all, start, tcp2flange, cell, cfg, joint_move)
        if best is None:
            continue
        angle, entry, r = best
        if angle != 0.0:
            cur.rotations[idx] = r
            notes.append(f"segment {seg} ({w.labels[seg] or 'pass'}): tool turned {math.degrees(angle):.0f} deg "
                         "about its axis to keep the robot clear of the scene")
        if entry is not None and not np.array_equal(entry, entries[seg]):
            entries[seg] = entry
            notes.append(f"segment {seg} ({w.labels[seg] or 'pass'}): entered by a joint move in the arm "
                         "configuration that keeps the robot clear of the scene")
        if seg != max(segments):   # the later passes start where this one now ends
            q_all, ok_all = chained_joints(cell, cur, tcp2flange, start, cfg)
    return replace(cur, entry_joints_rad=entries if np.isfinite(entries).any() else None), notes


#: Contact waypoints of a pass scored per candidate way through it (:func:`_best_way`); the
#: chosen way is then verified on all of them.
SCORED_WAYPOINTS = 48
#: Inverse-kinematics branches of a pass's entry tried with the tool turned: those that
#: scored best unturned.
TURNED_BRANCHES = 2


def _elbow_within(sols: np.ndarray) -> list[np.ndarray]:
    """Inverse-kinematics solutions with the elbow turned into (-pi, pi] (the same pose; an elbow
    past 180 deg folds the forearm back through the upper arm on the way there), duplicates
    removed."""
    out: list[np.ndarray] = []
    for q in sols:
        q = q.copy()
        q[2] = math.pi - (math.pi - q[2]) % (2 * math.pi)
        if not any(np.allclose(q, o, atol=1e-9) for o in out):
            out.append(q)
    return out


def _sparse(kind: np.ndarray) -> np.ndarray:
    """Indices of a pass kept for scoring: every non-contact waypoint and about
    :data:`SCORED_WAYPOINTS` contact waypoints, evenly, the first and last included."""
    c = np.flatnonzero(kind == CONTACT)
    stride = max(1, int(math.ceil(len(c) / SCORED_WAYPOINTS)))
    keep = np.zeros(len(kind), bool)
    keep[kind != CONTACT] = True
    keep[c[::stride]] = True
    if len(c):
        keep[c[-1]] = True
    return np.flatnonzero(keep)


def _best_way(w: Waypoints, idx: np.ndarray, q_all: np.ndarray, ok_all: np.ndarray, start: np.ndarray,
              tcp2flange: np.ndarray, cell: CellModel, cfg: CollisionConfig, joint_move: bool = False
              ) -> tuple[float, np.ndarray | None, np.ndarray] | None:
    """(turn, entry joints or None, rotations) of the best way through the pass ``idx``
    (:func:`_turn_passes`), or None when it is the pass as it is (``joint_move``: only
    the joint-move entries compete).

    Each candidate is scored on :func:`_sparse` waypoints (a contact waypoint every few
    millimetres: the arm's configuration changes little between them); the best ones are
    then verified, in order, on the whole pass (no jump between contact waypoints)."""
    prev = int(idx[0]) - 1
    q_prev = q_all[prev] if prev >= 0 and ok_all[prev] else start
    before = (w.positions_m[prev], w.rotations[prev]) if prev >= 0 and ok_all[prev] else None
    entry0 = w.entry(int(w.segment[idx[0]]))
    sub = _sparse(w.kind[idx])
    pos, kind = w.positions_m[idx], w.kind[idx]
    levers = joint_levers_m(cell)
    steps = (_step_m(cfg, False), _step_m(cfg, True))
    scored, current = [], None
    for angle in (0.0,) + TOOL_TURNS_RAD:
        if scored and min(t[0][0] for t in scored) == 0 and any(t[0][0] == 0 and not t[8] for t in scored):
            break   # a way with nothing too close and no new joint move: none can be better
        r = w.rotations[idx] @ rz(angle)
        f2b = flange2base_from_tcp(tcp2base_matrices(pos[:1], r[:1]), tcp2flange)[0]
        ways = [entry0] + _elbow_within(cell.robot.inverse(f2b, q_prev))
        if angle != 0.0:   # turned: only the branches that scored best unturned (a turn moves the wrist)
            best_q = [t[7] for t in sorted(scored, key=lambda t: (t[0], t[1])) if t[8]][:TURNED_BRANCHES]
            ways = [entry0] + [q for q in ways[1:] if any(np.abs(q[:5] - b[:5]).max() < 1.0 for b in best_q)]
        for k, entry in enumerate(ways):
            if joint_move and k == 0:
                continue
            near, frm = (q_prev, before) if entry is None else (entry, None)
            q, ok, jump = chain_pass(cell.robot, pos[sub], r[sub], kind[sub], tcp2flange, near, frm, *steps)
            if pass_jump(ok, jump) is not None:   # unreachable, or the arm would flip
                continue
            c, _, _ = cell.clearance(q, kind[sub] == CONTACT)
            c = c - cell.model_error_m
            score = (int((c < cfg.contact_clearance_m).sum()), 0, -float(c.min()))
            if angle == 0.0 and k == 0:
                current = score
            scored.append((score, len(scored), angle, entry, r, near, frm, q[0], k > 0))
    scored.sort(key=lambda t: (t[0], t[1]))
    # Among the best (fewest configurations too close), a new joint move clear as it is first.
    for j, t in enumerate(scored):
        if t[0][0] > scored[0][0][0]:
            break
        if t[8]:
            cj, _, _ = cell.clearance(_densify_joints(q_prev, t[7][None], steps[0], levers, cell))
            scored[j] = ((t[0][0], int(float(cj.min()) - cell.model_error_m < cfg.min_clearance_m), t[0][2]),
                         *t[1:])
    scored.sort(key=lambda t: (t[0], t[1]))
    log.debug("segment %d: as it is %s, best %s", int(w.segment[idx[0]]), current,
              scored[0][0] if scored else None)
    n_scored = int((kind[sub] == CONTACT).sum())
    for score, _, angle, entry, r, near, frm, _, _ in scored:
        if not joint_move and current is not None and score >= current:
            return None
        if not joint_move and score[0] >= n_scored:
            return None   # nothing of the pass clear this way: leave it to the trimming, as it is
        _, ok, jump = chain_pass(cell.robot, pos, r, kind, tcp2flange, near, frm, *steps)
        if pass_jump(ok, jump) is None:
            return angle, entry, r
    return None


@dataclass(frozen=True, eq=False)
class Repaired:
    """The outcome of :func:`check_and_repair`.

    Attributes
    ----------
    waypoints : Waypoints
        The program with re-routed travel (and trimmed passes).
    joints_rad : (N, 6) float64, radians
    report : MoveReport
        Clearance of every move of ``waypoints``.
    notes : list of str
        What was changed, one line each (warnings for the user).
    """

    waypoints: Waypoints
    joints_rad: np.ndarray
    report: MoveReport
    notes: list[str]


def _joints(cell: CellModel, w: Waypoints, tcp2flange: np.ndarray, cfg: CollisionConfig) -> np.ndarray:
    start = np.asarray(cfg.home_joints_rad if cfg.home_joints_rad is not None else HOME_JOINTS_RAD, float)
    q, ok = chained_joints(cell, w, tcp2flange, start, cfg)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise CollisionError(f"collision check: waypoint {i} (segment {int(w.segment[i])}, "
                             f"{w.labels[int(w.segment[i])] or 'pass'}) is not reachable by the {cell.robot.name}")
    return q


def motion_of(w: Waypoints, joints_rad: np.ndarray) -> Motion:
    """The :class:`Motion` of a program with its joints: joint moves at the segments' entries,
    through their via configurations."""
    jm = joint_moves(w.segment, w.entry_joints_rad)
    via = None
    if w.via_joints_rad is not None:
        via = np.full((len(w.positions_m), 6), np.nan)
        for i in np.flatnonzero(jm):
            via[i] = w.via_joints_rad[int(w.segment[i])]
    return Motion(w.positions_m, w.rotations, w.kind, w.segment, joints_rad, jm, via)


def chained_joints(cell: CellModel, w: Waypoints, tcp2flange: np.ndarray, start_rad: np.ndarray,
                   cfg: CollisionConfig = CollisionConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(joints (N, 6), ok (N,)) of a program as it executes (:func:`cadless.robot.frames.executed_chain`):
    from home or a segment's joint-move entry, every linear move followed continuously at the
    collision check's own sampling, so that a move's checked samples end where the next one starts."""
    q, ok, _ = executed_chain(cell.robot, w.positions_m, w.rotations, w.kind, w.segment, w.entry_joints_rad,
                              tcp2flange, start_rad, _step_m(cfg, False), _step_m(cfg, True))
    return q, ok


def _step_m(cfg: CollisionConfig, contact: bool) -> float:
    """Sampling step of a move (half the clearance asked for, at least 1 mm), metres."""
    need = cfg.contact_clearance_m if contact else cfg.min_clearance_m
    return max(need, 0.002) / 2


#: A contact pass trimmed by the collision check keeps pieces at least this long (metres of
#: path), else it is left out (or the area refused): the default pad's radius; a shorter
#: remnant works less than the pad covers standing still.
MIN_REMNANT_M = 0.020


def _kept_length_m(positions_m: np.ndarray, contact: np.ndarray, keep: np.ndarray) -> float:
    """Path length (metres) of the longest run of kept consecutive contact waypoints."""
    idx = np.flatnonzero(contact)
    if len(idx) < 2:
        return 0.0
    kept = keep[idx]
    best = 0.0
    run = 0.0
    for a, b, ka, kb in zip(idx[:-1], idx[1:], kept[:-1], kept[1:]):
        run = run + float(np.linalg.norm(positions_m[b] - positions_m[a])) if (ka and kb) else 0.0
        best = max(best, run)
    return best


#: Turns of the tool about its own axis tried when explaining a refused pass
#: (:func:`no_turn_clears`): every 15 deg, as :mod:`cadless.robot.configuration`.
EXPLAIN_TURNS_DEG = tuple(range(0, 360, 15))


def no_turn_clears(cell: CellModel, position_m: np.ndarray, rotation: np.ndarray, tcp2flange: np.ndarray,
                   cfg: CollisionConfig) -> str:
    """One clause saying why a contact pose cannot be cleared by turning the tool, or ``""``.

    Every turn of :data:`EXPLAIN_TURNS_DEG` about tool z and every inverse-kinematics
    branch of the pose is measured (a round pad works the same at any turn; the wrist and
    the camera move). When none keeps the robot ``cfg.contact_clearance_m`` clear, the
    clause names the body that stays closest in the best of them, how far, at which turn,
    and the TCP's height above the table (a side face lower than the wrist's housing is
    round the tool axis: wrist 3 is coaxial with it, whatever the turn).
    """
    best = (-math.inf, 0.0, 0, 0)
    for deg in EXPLAIN_TURNS_DEG:
        r = rotation @ rz(math.radians(deg))
        f2b = flange2base_from_tcp(tcp2base_matrices(position_m[None], r[None]), tcp2flange)[0]
        sols = cell.robot.inverse(f2b, np.asarray(HOME_JOINTS_RAD, float))
        if not len(sols):
            continue
        c, b, o = cell.clearance(np.asarray(sols), np.ones(len(sols), bool))
        k = int(np.argmax(c))
        if c[k] - cell.model_error_m > best[0]:
            best = (float(c[k]) - cell.model_error_m, float(deg), int(b[k]), int(o[k]))
    if best[0] >= cfg.contact_clearance_m or not math.isfinite(best[0]):
        return ""
    height = ""
    if cell.table_plane is not None:
        height = f"; the TCP is {1e3 * float(position_m @ cell.table_plane[:3] + cell.table_plane[3]):.0f} mm above the table"
    return (f"no turn of the tool about its axis (every 15 deg, each arm configuration) clears it: at best "
            f"({best[1]:.0f} deg) the {BODIES[best[2]]} stays within {1e3 * best[0]:.1f} mm of the "
            f"{OBJECTS[best[3]]}{height}")


def _trim_contacts(base: Waypoints, built: Waypoints, base_of: np.ndarray, report: MoveReport,
                   in_contact: list[int], notes: list[str], explain=None) -> Waypoints:
    """``base`` without the contact waypoints of the failing contact moves (their passes
    split); a pass left with nothing is left out if its area keeps another, else refused
    (``explain(move)``: a clause on why, :func:`no_turn_clears`)."""
    keep = np.ones(len(base.positions_m), bool)
    for i in in_contact:
        k = i if built.kind[i] == CONTACT else i - 1    # the contact end of the move
        keep[base_of[k]] = False
    for seg in np.unique(base.segment[~keep]):
        c = (base.segment == seg) & (base.kind == CONTACT)
        if _kept_length_m(base.positions_m, c, keep) < MIN_REMNANT_M:
            first = next(i for i in in_contact if built.segment[i] == seg)
            why = _describe(built, report, first)
            if not _area_keeps_a_pass(base, keep, int(seg)):
                more = explain(first) if explain is not None else ""
                raise CollisionError(f"collision check: {why}; no part of this pass is clear of the scene (refused)"
                                     + (f"; {more}" if more else ""), _body_at(report, first))
            notes.append(f"{why}: the pass is left out (the area's other passes are clear)")
    out, more = _rebuild_passes(base, keep | (base.kind != CONTACT))
    notes += more
    if not len(out.positions_m):
        raise CollisionError("collision check: " + _describe(built, report, in_contact[0])
                             + "; no contact waypoint is left clear of the scene", _body_at(report, in_contact[0]))
    return out


def _lift_travel(base: Waypoints, built: Waypoints, base_of: np.ndarray, gap_of: np.ndarray, joints: np.ndarray,
                 bad: np.ndarray, report: MoveReport, levels: dict[int, int], entered: set[int],
                 cfg: CollisionConfig, notes: list[str]) -> Waypoints:
    """One more lift level for the travel of each failing free move (``levels``, updated); a
    linear travel into a pass that no lift clears becomes a joint move (``entered``,
    updated). Returns the base waypoints (with the new entries).

    Raises
    ------
    CollisionError
        When a travel is lifted to the last level and cannot become a joint move.
    """
    for i in sorted({_gap_of_move(int(i), base_of, gap_of, len(base.positions_m)) for i in bad}):
        levels[i] = levels.get(i, -1) + 1
        if levels[i] < len(cfg.lift_extra_m):
            continue
        if not _to_joint_move(base, built, joints, i, entered):
            worst = int(bad[np.argmin(report.clearance_m[bad])])
            raise CollisionError("collision check: " + _describe(built, report, worst)
                                 + ", and no route over the scene was found "
                                 f"(lifted up to {1e3 * cfg.lift_extra_m[-1]:.0f} mm above the clear height)",
                                 _body_at(report, worst))
        base = _with_entry(base, built, joints, i)   # a linear travel no lift clears: a joint move
        s = int(base.segment[i])
        notes.append(f"segment {s} ({base.labels[s] or 'pass'}): entered by a joint move (no linear travel "
                     "over the scene is clear)")
        entered.add(s)
        levels.pop(i)
    return base


def check_and_repair(w: Waypoints, tcp2flange: np.ndarray, cell: CellModel,
                     cfg: CollisionConfig = CollisionConfig(), max_rounds: int = 16) -> Repaired:
    """Check every move of a program and repair what collides (see the module docstring).

    Contact waypoints where anything but the tool on the workpiece would meet the scene
    (a pad reaching the table at the foot of a side face) are dropped and their pass
    split; a travel, home or approach move that comes too close is lifted over the scene
    at the lowest clear height (then 50, 100, 200 mm higher).

    Parameters
    ----------
    w : Waypoints
    tcp2flange : (4, 4) float64
    cell : CellModel
    cfg : CollisionConfig
    max_rounds : int
        Check-and-repair rounds before giving up.

    Returns
    -------
    Repaired

    Raises
    ------
    CollisionError
        When no route is found, naming the segment(s), the move and the body; or when no
        contact waypoint is left.
    """
    notes: list[str] = []
    base = w
    levels: dict[int, int] = {}
    turned: set[str] = set()    # labels of the passes re-planned (turned, entered in another configuration)
    tried: set[bytes] = set()   # joint moves a via was searched for
    entered: set[int] = set()   # segments given a joint-move entry for a configuration change on the way
    measured: dict = {}   # moves measured in an earlier round (most stay as they were)
    for _ in range(max_rounds):
        built, base_of, gap_of = _with_lifts(base, levels, tcp2flange, cell, cfg)
        joints = _joints(cell, built, tcp2flange, cfg)
        report = check_motion(motion_of(built, joints), cell, tcp2flange, cfg, measured)
        bad = _failing(report, cfg)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("collision check round: %d failing move(s): %s", len(bad),
                      "; ".join(_describe(built, report, int(i)) for i in bad[:3]))
        if not len(bad):
            if levels:
                notes.append(f"{len(levels)} travel move(s) re-routed over the scene")
            return Repaired(built, joints, report, notes)
        in_contact = [int(i) for i in bad if report.contact_move[i]]
        segs = sorted(s for s in {int(built.segment[i]) for i in in_contact} if not _done(base.labels[s], turned))
        if segs:
            base, more = _turn_passes(base, segs, tcp2flange, cell, cfg)
            notes += more
            turned |= {base.labels[s] for s in segs}
            levels = {}
            continue
        if in_contact:   # the pieces keep their pass's turn (their labels extend its label)
            base = _trim_contacts(base, built, base_of, report, in_contact, notes,
                                  lambda i: _explain(cell, built, report, i, tcp2flange, cfg))
            levels = {}
            continue
        flips = sorted({_segment_after(int(i), base, base_of, gap_of) for i in bad if report.flip[i]} - entered)
        flips = [s for s in flips if s >= 0]
        if flips:   # a linear move the arm cannot follow: into the next pass by a joint move instead
            base, more = _turn_passes(base, flips, tcp2flange, cell, cfg, joint_move=True)
            notes += more
            entered |= set(flips)
            continue
        routed = _route_by_vias(base, built, joints, bad, report, cell, cfg, tried)
        if routed is not None:   # a joint move into a pass goes through a posture clear of the scene
            base, more = routed
            notes += more
            continue
        base = _lift_travel(base, built, base_of, gap_of, joints, bad, report, levels, entered, cfg, notes)
    worst = int(bad[np.argmin(report.clearance_m[bad])])
    raise CollisionError(f"collision check: {_describe(built, report, worst)}, still after {max_rounds} rounds of "
                         "repair (turning the tool, trimming passes, lifting travel)", _body_at(report, worst))


def _explain(cell: CellModel, w: Waypoints, report: MoveReport, move: int, tcp2flange: np.ndarray,
             cfg: CollisionConfig) -> str:
    """:func:`no_turn_clears` at the contact waypoint of a failing contact move ``move``
    (a robot body, not the tool on the part: a turn does not move the round tool)."""
    if BODIES[int(report.body[move])] == "tool" and OBJECTS[int(report.obj[move])] == "workpiece":
        return ""
    k = move if w.kind[min(move, len(w.kind) - 1)] == CONTACT else move - 1
    k = min(max(k, 0), len(w.positions_m) - 1)
    return no_turn_clears(cell, w.positions_m[k], w.rotations[k], tcp2flange, cfg)


@dataclass(frozen=True, eq=False)
class CellScene:
    """What the run knows of the cell besides the workpiece (all optional).

    Attributes
    ----------
    table_plane : (4,) float64 or None
        ``n . p + d = 0`` in the base frame (``metrics.json`` ``table_plane``).
    scene_points_m : (M, 3) float64, metres, base frame, or None
        The fused model's vertices (``model.ply``).
    cam2flange : (4, 4) float64 or None
    keepout_boxes_m : (K, 2, 3) float64, metres, base frame, or None
    """

    table_plane: np.ndarray | None = None
    scene_points_m: np.ndarray | None = None
    cam2flange: np.ndarray | None = None
    keepout_boxes_m: np.ndarray | None = None


def waypoints_of(traj: Trajectory) -> Waypoints:
    """The :class:`Waypoints` of a planned trajectory."""
    return Waypoints(traj.positions_m, traj.rotations, traj.speed_m_s, traj.force_n, traj.kind.astype(np.int8),
                     traj.segment.astype(np.int64), tuple(traj.labels), traj.entry_joints_rad, traj.via_joints_rad)


def trajectory_of(w: Waypoints, like: Trajectory, clearance_m: np.ndarray | None = None) -> Trajectory:
    """A :class:`cadless.trajectory.Trajectory` of ``w`` with the tool (``tcp2flange``,
    payload) of ``like`` and the clearance of the move into each waypoint."""
    return Trajectory(w.positions_m, w.rotations, w.speed_m_s, w.force_n, w.kind, w.segment, like.tcp2flange,
                      like.payload_kg, like.cog_m, w.labels, clearance_m, w.entry_joints_rad, w.via_joints_rad)


def repair_trajectory(traj: Trajectory, workpiece_points_m: np.ndarray, scene: CellScene | None = None,
                      tool: ToolGeometry = ToolGeometry(), cfg: CollisionConfig = CollisionConfig()
                      ) -> tuple[Trajectory, Repaired]:
    """Collision-check a planned trajectory and repair it (:func:`check_and_repair`).

    Parameters
    ----------
    traj : cadless.trajectory.Trajectory
    workpiece_points_m : (N, 3) float64, metres, base frame
    scene : CellScene, optional
        Table, fused scene, camera and keep-out boxes; without it the scene is the
        workpiece alone (no table).
    tool : ToolGeometry
        The tool's cylinder and pad layer (job ``tool: radius_mm, length_mm, pad_mm``).
    cfg : CollisionConfig

    Returns
    -------
    trajectory : cadless.trajectory.Trajectory
        The repaired waypoints.
    repaired : Repaired
        Its joints, per-move clearance and the notes of what changed.

    Raises
    ------
    CollisionError
        Naming the segment, the move and the body, when no repair works.
    """
    sc = scene or CellScene()
    cell = cell_model(workpiece_points_m, traj.tcp2flange, scene_points_m=sc.scene_points_m,
                      table_plane=sc.table_plane, cam2flange=sc.cam2flange, keepout_boxes_m=sc.keepout_boxes_m,
                      tool=tool)
    rep = check_and_repair(waypoints_of(traj), traj.tcp2flange, cell, cfg)
    n = len(rep.waypoints.positions_m)
    return trajectory_of(rep.waypoints, traj, rep.report.clearance_m[:n]), rep
