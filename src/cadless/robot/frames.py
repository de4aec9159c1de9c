"""Robot frames: camera -> flange -> base, the tool's TCP, and reachability of a trajectory.

Every transform is named ``a2b`` (``p_b = a2b @ p_a``):

* ``cam2base = flange2base @ cam2flange`` (hand-eye calibration on the flange);
* ``tcp2base = flange2base @ tcp2flange``, so the flange pose the robot must reach for a
  TCP target is ``flange2base = tcp2base @ inv(tcp2flange)``;
* a TCP orientation is a ``tcp2base`` rotation whose third column is the tool z axis
  (into the surface); UR poses ``p[x, y, z, rx, ry, rz]`` carry it as a rotation vector.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from cadless.errors import UnreachableError
from cadless.geometry import continuous_rotvecs, invert_transform, matrix_to_rotvec, rotvec_to_matrix
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.trajectory import CONTACT, Trajectory

#: A "tool pointing down, elbow up" UR5e configuration; the IK of the first waypoint is
#: chosen nearest to it, then each next waypoint nearest to the previous solution.
HOME_JOINTS_RAD = (math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
#: Largest joint change between consecutive contact waypoints before the path is called
#: discontinuous (a configuration flip the controller would not blend), radians.
MAX_JOINT_STEP_RAD = math.radians(30.0)
#: Sampling of a ``movel`` as the executed chain follows it: the TCP step of a free move (half
#: the default 10 mm clearance: what the collision check samples) and of the legs along tool z
#: next to the surface (half the 2 mm contact clearance), metres.
FREE_STEP_M = 0.005
LEG_STEP_M = 0.001


def cam2base_from(flange2base: np.ndarray, cam2flange: np.ndarray) -> np.ndarray:
    """``cam2base = flange2base @ cam2flange``; (4, 4) or (N, 4, 4)."""
    return np.asarray(flange2base) @ np.asarray(cam2flange)


def flange2base_from_tcp(tcp2base: np.ndarray, tcp2flange: np.ndarray) -> np.ndarray:
    """The flange pose that puts the TCP at ``tcp2base``: ``tcp2base @ inv(tcp2flange)``."""
    return np.asarray(tcp2base) @ invert_transform(tcp2flange)


def tcp2base_from_flange(flange2base: np.ndarray, tcp2flange: np.ndarray) -> np.ndarray:
    """``tcp2base = flange2base @ tcp2flange``; (4, 4) or (N, 4, 4)."""
    return np.asarray(flange2base) @ np.asarray(tcp2flange)


def poses_to_ur(positions_m: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """UR poses ``[x, y, z, rx, ry, rz]`` (metres, continuous rotation vectors in radians), (N, 6)."""
    rv = continuous_rotvecs(rotations)
    return np.hstack([np.asarray(positions_m).reshape(-1, 3), rv])


def ur_to_matrix(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector rad) -> 4x4 ``a2b``."""
    p = np.asarray(pose, dtype=np.float64).reshape(6)
    m = np.eye(4)
    m[:3, :3] = rotvec_to_matrix(p[3:])
    m[:3, 3] = p[:3]
    return m


def tcp2base_matrices(positions_m: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(N, 4, 4) ``tcp2base`` from positions (N, 3) and rotations (N, 3, 3)."""
    n = len(positions_m)
    m = np.tile(np.eye(4), (n, 1, 1))
    m[:, :3, :3] = rotations
    m[:, :3, 3] = positions_m
    return m


def check_reachable_path(traj: Trajectory, robot: DHRobot = UR5E,
                         joints_start_rad: tuple[float, ...] | np.ndarray = HOME_JOINTS_RAD,
                         as_executed: bool = False) -> np.ndarray:
    """Inverse kinematics of every waypoint of a trajectory (TCP target -> flange pose).

    Parameters
    ----------
    traj : Trajectory
        Waypoints in the base frame with rotations and ``tcp2flange``.
    robot : DHRobot
        Kinematic model (joint limits, singularity margins of ``check_reachable``).
    joints_start_rad : (6,) float, radians
        Configuration the first solution is chosen nearest to (the home).
    as_executed : bool
        Chain the waypoints as the program executes them (see Returns).

    Returns
    -------
    joints_rad : (N, 6) float64, radians
        One solution per waypoint, each nearest to the previous one; with ``as_executed``,
        as the program executes (:func:`executed_chain`: the first waypoint and each
        joint-move entry nearest to the start or the entry, every linear move from there
        followed continuously, as the collision check and a controller follow it).

    Raises
    ------
    UnreachableError
        Listing the unreachable waypoints (global indices, as in ``trajectory.json``) and
        why (beyond reach, joint limits, singularity, or a configuration flip between two
        contact waypoints).
    """
    flange2base = flange2base_from_tcp(tcp2base_matrices(traj.positions_m, traj.rotations), traj.tcp2flange)
    near = np.asarray(joints_start_rad, dtype=np.float64)
    n = len(flange2base)
    if n == 0:
        return np.zeros((0, 6))
    if as_executed:   # executed_chain: every linear move followed continuously
        joints, ok, _ = executed_chain(robot, traj.positions_m, traj.rotations, traj.kind, traj.segment,
                                       traj.entry_joints_rad, traj.tcp2flange, near)
        results = [None] * n
    else:   # all waypoints' IK at once; each nearest to the last reachable one before it, and a
        # segment entered by a joint move from its entry configuration
        results = []
        for lo, hi, entry in chain_blocks(traj):
            start = entry if entry is not None else (results[-1].joints_rad if results and results[-1].ok else near)
            results += robot.check_reachable_chain(flange2base[lo:hi], start)
        ok = np.array([r.ok for r in results], dtype=bool)
        joints = np.full((n, 6), np.nan)
        if ok.any():
            joints[ok] = [r.joints_rad for r in results if r.ok]
    # The configuration each waypoint was chosen nearest to (the start, before the first).
    last_ok = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
    prev = np.concatenate([[-1], last_ok[:-1]])
    ref = np.where((prev >= 0)[:, None], joints[np.maximum(prev, 0)], near)
    step = np.abs(joints - ref).max(axis=1)
    kind = traj.kind
    contact_pair = np.zeros(n, dtype=bool)
    contact_pair[1:] = (kind[1:] == CONTACT) & (kind[:-1] == CONTACT)
    jump = ok & contact_pair & (step > MAX_JOINT_STEP_RAD)
    for i in np.flatnonzero(~ok):
        if results[i] is None:
            results[i] = robot.check_reachable(flange2base[i], ref[i])
    bad: list[tuple[int, str]] = []
    for i in np.flatnonzero(~ok | jump):
        if not ok[i]:
            bad.append((int(i), results[i].reason or "not reachable along the move into it"))
        else:
            bad.append((int(i), f"joint jump of {math.degrees(float(step[i])):.0f} deg from the previous "
                                "waypoint (configuration change)"))
    if bad:
        reasons: dict[str, tuple[str, list[int]]] = {}
        for i, why in bad:  # group by the kind of reason; show the first one's numbers
            reasons.setdefault(re.sub(r"\d+(\.\d+)?", "#", why), (why, []))[1].append(i)
        parts = [f"waypoints {_short_list(v)}: {why}" for why, v in list(reasons.values())[:4]]
        more = "" if len(reasons) <= 4 else f"; and {len(reasons) - 4} other reasons"
        raise UnreachableError(f"{len(bad)} of {len(flange2base)} waypoints not reachable by the {robot.name} "
                               f"(segment of the first: {int(traj.segment[bad[0][0]])}): " + "; ".join(parts) + more)
    return joints


def chain_blocks(traj: Trajectory) -> list[tuple[int, int, np.ndarray | None]]:
    """Waypoint ranges ``[lo, hi)`` chained from one configuration (:func:`entry_blocks` of a
    trajectory)."""
    return entry_blocks(traj.segment, traj.entry_joints_rad)


def entry_blocks(segment: np.ndarray, entry_joints_rad: np.ndarray | None) -> list[tuple[int, int, np.ndarray | None]]:
    """Waypoint ranges ``[lo, hi)`` chained from one configuration: a new one starts at every
    segment entered by a joint move (its row of ``entry_joints_rad`` finite, then given),
    else None. ``segment``: (N,) non-decreasing segment numbers."""
    n = len(segment)
    if entry_joints_rad is None or n == 0:
        return [(0, n, None)]
    entry = np.asarray(entry_joints_rad, dtype=np.float64)
    firsts = {int(np.searchsorted(segment, s)): s for s in range(len(entry))
              if np.isfinite(entry[s]).all() and np.any(segment == s)}
    cuts = sorted({0, *firsts, n})
    return [(a, b, entry[firsts[a]] if a in firsts else None) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def joint_moves(segment: np.ndarray, entry_joints_rad: np.ndarray | None) -> np.ndarray:
    """(N,) bool: the waypoints reached by a joint move (the first of each segment entered so)."""
    out = np.zeros(len(segment), bool)
    for lo, _, entry in entry_blocks(segment, entry_joints_rad):
        out[lo] = entry is not None
    return out


def _slerp(r0: np.ndarray, r1: np.ndarray, t: np.ndarray) -> np.ndarray:
    rv = matrix_to_rotvec(r0.T @ r1)
    return np.array([r0 @ rotvec_to_matrix(ti * rv) for ti in t]).reshape(-1, 3, 3)


def sample_movel(p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray, step_m: float,
                 tool_reach_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Samples of a Cartesian move (excluding its start, including its end): (K, 3) positions,
    (K, 3, 3) rotations.

    The count makes the TCP move at most ``step_m`` per sample, and a point
    ``tool_reach_m`` from the TCP at most ``step_m`` for the rotation.
    """
    angle = float(np.linalg.norm(matrix_to_rotvec(r0.T @ r1)))
    n = max(1, int(math.ceil(max(float(np.linalg.norm(p1 - p0)), angle * tool_reach_m) / step_m)))
    t = np.arange(1, n + 1) / n
    return p0 + t[:, None] * (p1 - p0), _slerp(r0, r1, t)


def move_steps_m(kind: np.ndarray, segment: np.ndarray, free_step_m: float = FREE_STEP_M,
                 leg_step_m: float = LEG_STEP_M) -> np.ndarray:
    """(N,) metres: the sampling step of the move into each waypoint (0: a move between two
    contact waypoints, followed waypoint by waypoint; ``leg_step_m``: the legs into and out of
    a pass within its segment; ``free_step_m``: approach, retract and travel)."""
    n = len(kind)
    out = np.full(n, free_step_m)
    if n > 1:
        same = segment[1:] == segment[:-1]
        c1, c0 = kind[1:] == CONTACT, kind[:-1] == CONTACT
        out[1:] = np.where(same & c1 & c0, 0.0, np.where(same & (c1 | c0), leg_step_m, free_step_m))
    return out


def chain_moves(robot: DHRobot, positions_m: np.ndarray, rotations: np.ndarray, tcp2flange: np.ndarray,
                steps_m: np.ndarray, first_joints_rad: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joints a controller ends at when it moves linearly from waypoint to waypoint,
    starting at waypoint 0 in ``first_joints_rad``.

    Each move is sampled (:func:`sample_movel`, ``steps_m[i]``; 0: the waypoint alone) and
    every sample solved nearest to the one before (a controller follows a ``movel``
    continuously in the configuration it is in); the waypoint's joints are its last sample's.

    Parameters
    ----------
    positions_m : (N, 3) float64, metres, base frame
    rotations : (N, 3, 3) float64, ``tcp2base``
    tcp2flange : (4, 4) float64
    steps_m : (N,) float64, metres (``steps_m[0]`` unused)
    first_joints_rad : (6,) float64, radians

    Returns
    -------
    joints_rad : (N, 6) float64, radians (NaN where unreachable)
    ok : (N,) bool
        The waypoint is reachable.
    jump_rad : (N,) float64, radians
        Largest joint step between consecutive samples of the move into each waypoint (a
        configuration change along the move when above :data:`MAX_JOINT_STEP_RAD`; inf
        when a sample is unreachable).
    """
    n = len(positions_m)
    joints, ok, jump = np.full((n, 6), np.nan), np.zeros(n, bool), np.zeros(n)
    if n == 0:
        return joints, ok, jump
    joints[0], ok[0] = first_joints_rad, True
    ps, rs, owner = [], [], []
    for i in range(1, n):
        if steps_m[i] > 0:
            p, r = sample_movel(positions_m[i - 1], rotations[i - 1], positions_m[i], rotations[i], float(steps_m[i]))
        else:
            p, r = positions_m[i:i + 1], rotations[i:i + 1]
        ps.append(p), rs.append(r), owner.append(np.full(len(p), i))
    if n > 1:
        f2b = flange2base_from_tcp(tcp2base_matrices(np.vstack(ps), np.concatenate(rs)), tcp2flange)
        res = robot.check_reachable_chain(f2b, first_joints_rad)
        own = np.concatenate(owner)
        good = np.array([r.ok for r in res])
        q = np.array([r.joints_rad if r.ok else np.full(6, np.nan) for r in res])
        # each step from the last reachable sample before it (the chain continues from there)
        last = np.r_[-1, np.maximum.accumulate(np.where(good, np.arange(len(q)), -1))[:-1]]
        ref = np.where((last >= 0)[:, None], q[np.maximum(last, 0)], first_joints_rad)
        step = np.where(good, np.abs(q - ref).max(axis=1), 0.0)
        ends = np.r_[np.flatnonzero(own[1:] != own[:-1]), len(own) - 1]
        joints[1:] = q[ends]
        ok[1:] = good[ends]
        jump[1:] = np.maximum.reduceat(np.where(good, step, np.inf), np.r_[0, ends[:-1] + 1])
    return joints, ok, jump


def executed_chain(robot: DHRobot, positions_m: np.ndarray, rotations: np.ndarray, kind: np.ndarray,
                   segment: np.ndarray, entry_joints_rad: np.ndarray | None, tcp2flange: np.ndarray,
                   start_rad: np.ndarray, free_step_m: float = FREE_STEP_M, leg_step_m: float = LEG_STEP_M
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joints (N, 6), ok (N,), jump (N,)) of a program as the controller executes it.

    The first waypoint and the first waypoint of every segment entered by a joint move
    (``entry_joints_rad``) are the solutions nearest to the start (the home) or to the entry
    (``movej(get_inverse_kin(pose, qnear=...))``); from there every move is followed
    continuously (:func:`chain_moves`): approach, retract and travel sampled every
    ``free_step_m``, the legs next to the surface every ``leg_step_m``, contact waypoints
    one by one. Angles in radians, steps in metres.
    """
    n = len(positions_m)
    joints, ok, jump = np.full((n, 6), np.nan), np.zeros(n, bool), np.zeros(n)
    steps = move_steps_m(kind, segment, free_step_m, leg_step_m)
    f2b = flange2base_from_tcp(tcp2base_matrices(positions_m, rotations), tcp2flange)
    for lo, hi, entry in entry_blocks(segment, entry_joints_rad):
        near = entry if entry is not None else (joints[lo - 1] if lo and ok[lo - 1] else np.asarray(start_rad, float))
        first = robot.check_reachable(f2b[lo], near)
        if not first.ok:
            continue
        joints[lo:hi], ok[lo:hi], jump[lo:hi] = chain_moves(robot, positions_m[lo:hi], rotations[lo:hi], tcp2flange,
                                                            steps[lo:hi], np.asarray(first.joints_rad, float))
    return joints, ok, jump


def _short_list(idx: list[int], limit: int = 6) -> str:
    return "[" + ", ".join(map(str, idx[:limit])) + (", ..." if len(idx) > limit else "") + f"] ({len(idx)})"
