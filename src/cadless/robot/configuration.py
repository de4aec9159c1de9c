"""Arm configurations along the passes: no flip inside a contact pass.

A contact pass is followed with ``movep`` under force control; the controller moves the
joints continuously from where they are, so the inverse kinematics of consecutive contact
waypoints must stay on one branch (a jump of more than
:data:`~cadless.robot.frames.MAX_JOINT_STEP_RAD` on any joint is a configuration change the
controller cannot blend: typically the wrist passing its singularity, ``sin q5 = 0``, or a
joint at its limit). Chaining every waypoint of a job to the solution nearest to the
previous one lets the arm wander from pass to pass into branches that cannot finish the
next pass.

:func:`resolve_configurations` plans the branch pass by pass, in this order, keeping the
first that gives a pass without a jump (each pass is chained from where the previous one
ended, as the program executes it):

1. the pass as planned, continuing from the previous pass (the travel into it followed
   continuously, as the controller follows a ``movel``: :func:`chain_pass`; a travel along
   which the joints jump needs one of the entries of 3.);
2. the tool turned about its own axis (a round pad works the same at any turn; the wrist
   and the camera move): turns of 15 deg steps, smallest first;
3. entering the pass in another arm configuration: each inverse-kinematics branch of the
   pass's first waypoint, nearest to the previous pass's configuration first (and each
   with the turns of 2.); the travel into the pass becomes a joint move (``movej`` with
   ``qnear``), which may change the configuration in free space;
4. splitting the pass at the jump (each part keeps its approach and retract), and
   resolving the parts in turn.

Only when none works is the job refused, naming the segment and the waypoint. The
branches come from the closed-form UR inverse kinematics
(:meth:`cadless.robot.kinematics.DHRobot.inverse`); nothing here is a search over joint
space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from cadless.errors import UnreachableError
from cadless.robot.frames import (FREE_STEP_M, HOME_JOINTS_RAD, LEG_STEP_M, MAX_JOINT_STEP_RAD, chain_moves,
                                  flange2base_from_tcp, move_steps_m, tcp2base_matrices)
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

#: Turns of the tool about its own axis tried, radians (smallest first, both ways).
TURNS_RAD = tuple(math.radians(a) for a in sorted(range(15, 360, 15), key=lambda a: (min(a, 360 - a), a)))
#: The shortest part a split pass may leave (contact waypoints).
MIN_SPLIT_WAYPOINTS = 3
#: How often one pass may be split.
MAX_SPLITS = 4


@dataclass(frozen=True, eq=False)
class PassPlan:
    """How one pass is executed: its waypoints (possibly turned) and how it is entered."""

    index: np.ndarray          # (K,) waypoint indices of the original trajectory
    rotations: np.ndarray      # (K, 3, 3) tcp2base rotations (turned)
    entry_joints_rad: np.ndarray | None  # (6,) qnear of a joint-space entry, or None (movel from the last pass)
    joints_rad: np.ndarray     # (K, 6) the configuration at each waypoint
    turn_rad: float
    label: str


def rz(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` radians (3x3)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def chain(robot: DHRobot, positions_m: np.ndarray, rotations: np.ndarray, tcp2flange: np.ndarray,
          near_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(joints (K, 6), ok (K,)): each pose's reachable solution nearest to the previous one."""
    if not len(positions_m):
        return np.zeros((0, 6)), np.zeros(0, bool)
    res = robot.check_reachable_chain(flange2base_from_tcp(tcp2base_matrices(positions_m, rotations), tcp2flange),
                                      near_rad)
    ok = np.array([r.ok for r in res])
    return np.array([r.joints_rad if r.ok else np.full(6, np.nan) for r in res]), ok


def chain_pass(robot: DHRobot, positions_m: np.ndarray, rotations: np.ndarray, kind: np.ndarray,
               tcp2flange: np.ndarray, near_rad: np.ndarray, before: tuple[np.ndarray, np.ndarray] | None = None,
               free_step_m: float = FREE_STEP_M, leg_step_m: float = LEG_STEP_M
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joints (K, 6), ok (K,), jump (K,)) of one pass as the program executes it.

    ``before`` (position (3,), rotation (3, 3)) is the waypoint the program is at, in joints
    ``near_rad``: the pass is reached from it by a linear move (``movel``), followed
    continuously (:func:`cadless.robot.frames.chain_moves`). Without it the pass is entered
    by a joint move to its first waypoint's solution nearest ``near_rad`` (from home, or a
    ``movej(get_inverse_kin(pose, qnear=...))`` entry). ``jump`` as in ``chain_moves``
    (element 0 with ``before``: the move into the pass). Radians, metres.
    """
    k = len(positions_m)
    if before is not None:
        pos = np.vstack([before[0][None], positions_m])
        rot = np.concatenate([before[1][None], rotations])
        steps = move_steps_m(np.r_[APPROACH, kind], np.r_[-1, np.zeros(k, np.int64)], free_step_m, leg_step_m)
        q, ok, jump = chain_moves(robot, pos, rot, tcp2flange, steps, np.asarray(near_rad, float))
        return q[1:], ok[1:], jump[1:]
    if not k:
        return np.zeros((0, 6)), np.zeros(0, bool), np.zeros(0)
    f2b = flange2base_from_tcp(tcp2base_matrices(positions_m[:1], rotations[:1]), tcp2flange)[0]
    first = robot.check_reachable(f2b, near_rad)
    if not first.ok:
        return np.full((k, 6), np.nan), np.zeros(k, bool), np.zeros(k)
    steps = move_steps_m(kind, np.zeros(k, np.int64), free_step_m, leg_step_m)
    return chain_moves(robot, positions_m, rotations, tcp2flange, steps, np.asarray(first.joints_rad, float))


def pass_jump(ok: np.ndarray, jump: np.ndarray) -> int | None:
    """Index of the first waypoint of a pass that is unreachable or whose move into it jumps
    (:func:`chain_pass`), or None."""
    bad = np.flatnonzero(~ok | (jump > MAX_JOINT_STEP_RAD))
    return int(bad[0]) if len(bad) else None


def first_jump(joints_rad: np.ndarray, ok: np.ndarray, kind: np.ndarray) -> int | None:
    """Index of the first waypoint that is unreachable or jumps from the previous contact
    waypoint (a configuration change inside the pass), or None."""
    if not ok.all():
        return int(np.flatnonzero(~ok)[0])
    step = np.abs(np.diff(joints_rad, axis=0)).max(axis=1) if len(joints_rad) > 1 else np.zeros(0)
    pair = (kind[1:] == CONTACT) & (kind[:-1] == CONTACT)
    bad = np.flatnonzero(pair & (step > MAX_JOINT_STEP_RAD))
    return int(bad[0]) + 1 if len(bad) else None


def _try(robot: DHRobot, traj: Trajectory, idx: np.ndarray, near: np.ndarray, entry: np.ndarray | None,
         before: tuple[np.ndarray, np.ndarray] | None) -> tuple[PassPlan | None, int | None]:
    """The pass from ``near`` at the waypoint ``before`` (a linear move into it; None: from
    home), or entered at ``entry`` (a joint move), as planned and turned; (plan, None) or
    (None, index of the first jump as planned)."""
    pos, kind = traj.positions_m[idx], traj.kind[idx]
    start = near if entry is None else entry
    prev = before if entry is None else None
    jump_at = None
    for turn in (0.0,) + TURNS_RAD:
        rot = traj.rotations[idx] @ rz(turn)
        q, ok, jump = chain_pass(robot, pos, rot, kind, traj.tcp2flange, start, prev)
        j = pass_jump(ok, jump)
        if j is None:
            return PassPlan(idx, rot, entry, q, turn, traj.labels[int(traj.segment[idx[0]])]), None
        if turn == 0.0:
            jump_at = j
    return None, jump_at


def _entries(robot: DHRobot, traj: Trajectory, idx: np.ndarray, near: np.ndarray) -> np.ndarray:
    """The IK branches of the pass's first waypoint, nearest to ``near`` first."""
    f2b = flange2base_from_tcp(tcp2base_matrices(traj.positions_m[idx[:1]], traj.rotations[idx[:1]]),
                               traj.tcp2flange)[0]
    return robot.inverse(f2b, near)


def plan_pass(robot: DHRobot, traj: Trajectory, idx: np.ndarray, near: np.ndarray,
              before: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[PassPlan | None, int]:
    """A jump-free way through one pass (steps 1-3 of the module docstring), or (None, the
    index within ``idx`` of the first jump as planned). ``before``: the waypoint (position,
    rotation) the program is at in joints ``near`` (None: at home)."""
    plan, jump_at = _try(robot, traj, idx, near, None, before)
    if plan is not None:
        return plan, -1
    for q0 in _entries(robot, traj, idx, near):
        plan, _ = _try(robot, traj, idx, near, q0, None)
        if plan is not None:
            return plan, -1
    return None, int(jump_at if jump_at is not None else 0)


def _split(traj: Trajectory, idx: np.ndarray, at: int) -> list[np.ndarray] | None:
    """The pass's waypoints split before contact waypoint ``idx[at]``: two index arrays into a
    trajectory rebuilt by :func:`_with_splits` (approach/retract added there), or None when a
    part would be shorter than :data:`MIN_SPLIT_WAYPOINTS`."""
    c = idx[traj.kind[idx] == CONTACT]
    k = int(np.searchsorted(c, idx[at]))
    if k < MIN_SPLIT_WAYPOINTS or len(c) - k < MIN_SPLIT_WAYPOINTS:
        return None
    return [c[:k], c[k:]]


def _sub_pass(traj: Trajectory, contacts: np.ndarray, like: np.ndarray) -> Trajectory:
    """One pass of ``contacts`` with an approach and a retract along tool z at the distances and
    speeds of the original pass ``like``."""
    kind = traj.kind[like]
    a, r = like[kind == APPROACH], like[kind == RETRACT]
    c0 = like[kind == CONTACT]
    d_app = float(np.linalg.norm(traj.positions_m[a[-1]] - traj.positions_m[c0[0]])) if len(a) else 0.02
    d_ret = float(np.linalg.norm(traj.positions_m[r[0]] - traj.positions_m[c0[-1]])) if len(r) else 0.02
    v_app = float(traj.speed_m_s[a[-1]]) if len(a) else float(traj.speed_m_s[c0[0]])
    v_ret = float(traj.speed_m_s[r[0]]) if len(r) else v_app
    rot = traj.rotations[contacts]
    pos = np.vstack([traj.positions_m[contacts[0]] - d_app * rot[0][:, 2], traj.positions_m[contacts],
                     traj.positions_m[contacts[-1]] - d_ret * rot[-1][:, 2]])
    speed = np.concatenate([[v_app], traj.speed_m_s[contacts], [v_ret]])
    speed[1] = traj.speed_m_s[c0[0]]   # the touch-down speed of the pass
    force = np.concatenate([[0.0], traj.force_n[contacts], [0.0]])
    kinds = np.concatenate([[APPROACH], np.full(len(contacts), CONTACT), [RETRACT]]).astype(np.int8)
    rots = np.concatenate([rot[:1], rot, rot[-1:]])
    return Trajectory(pos, rots, speed, force, kinds, np.zeros(len(pos), np.int64), traj.tcp2flange,
                      traj.payload_kg, traj.cog_m, ("",))


def resolve_configurations(traj: Trajectory, robot: DHRobot = UR5E,
                           start_rad: tuple[float, ...] | np.ndarray = HOME_JOINTS_RAD
                           ) -> tuple[Trajectory, list[str]]:
    """Make every contact pass executable without a configuration change (module docstring).

    Parameters
    ----------
    traj : Trajectory
    robot : DHRobot
    start_rad : (6,) float, radians
        Where the program starts (the safe home).

    Returns
    -------
    trajectory : Trajectory
        Turned, split and with ``entry_joints_rad`` where a pass is entered by a joint move;
        the same object when nothing had to change.
    notes : list of str
        One line per change (warnings for the user).

    Raises
    ------
    UnreachableError
        Naming the segment and the waypoint, when no way through a pass is found.
    """
    near = np.asarray(start_rad, dtype=np.float64)
    before: tuple[np.ndarray, np.ndarray] | None = None   # where the last pass ended (None: at home)
    plans: list[tuple[Trajectory, PassPlan]] = []
    notes: list[str] = []
    changed = False
    for s, idx in enumerate(traj.segment_indices()):
        if not len(idx):
            continue
        work = [(traj, idx, traj.labels[s], 0)]
        while work:
            src, ix, label, splits = work.pop(0)
            plan, jump = plan_pass(robot, src, ix, near, before)
            if plan is None:
                parts = _split(src, ix, jump) if splits < MAX_SPLITS else None
                if parts is None:
                    g = int(ix[jump]) if src is traj else None
                    where = f"waypoint {g}" if g is not None else "a part of it"
                    raise UnreachableError(
                        f"segment {s} ({label or 'pass'}): {where} is not reachable by the {robot.name} without a "
                        "configuration change inside the pass, in any tool turn or arm configuration, nor by "
                        "splitting the pass (select a smaller area or move the part)")
                notes.append(f"segment {s} ({label or 'pass'}): split where the arm would change configuration")
                subs = [_sub_pass(src, part, ix) for part in parts]
                work = [(sub, np.arange(len(sub)), f"{label}/{k}", splits + 1) for k, sub in enumerate(subs)] + work
                changed = True
                continue
            if plan.turn_rad:
                notes.append(f"segment {s} ({label or 'pass'}): tool turned {math.degrees(plan.turn_rad):.0f} deg "
                             "about its axis to keep the arm in one configuration along the pass")
            if plan.entry_joints_rad is not None:
                notes.append(f"segment {s} ({label or 'pass'}): entered by a joint move in another arm configuration")
            changed = changed or bool(plan.turn_rad) or plan.entry_joints_rad is not None
            plans.append((src, replace(plan, label=label)))
            near = plan.joints_rad[-1]
            before = (src.positions_m[ix[-1]], plan.rotations[-1])
    if not changed:
        return traj, notes
    return _assemble(traj, plans), notes


def _assemble(traj: Trajectory, plans: list[tuple[Trajectory, PassPlan]]) -> Trajectory:
    """One trajectory of the planned passes, in order, one segment each."""
    cols: list[list[np.ndarray]] = [[], [], [], [], [], []]
    entries = []
    for s, (src, p) in enumerate(plans):
        for col, v in zip(cols, (src.positions_m[p.index], p.rotations, src.speed_m_s[p.index],
                                 src.force_n[p.index], src.kind[p.index], np.full(len(p.index), s))):
            col.append(v)
        entries.append(np.full(6, np.nan) if p.entry_joints_rad is None else p.entry_joints_rad)
    return Trajectory(np.vstack(cols[0]), np.concatenate(cols[1]), np.concatenate(cols[2]),
                      np.concatenate(cols[3]), np.concatenate(cols[4]), np.concatenate(cols[5]), traj.tcp2flange,
                      traj.payload_kg, traj.cog_m, tuple(p.label for _, p in plans), None, np.array(entries))
