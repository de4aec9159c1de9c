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
from cadless.geometry import continuous_rotvecs, invert_transform, rotvec_to_matrix
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.trajectory import CONTACT, Trajectory

#: A "tool pointing down, elbow up" UR5e configuration; the IK of the first waypoint is
#: chosen nearest to it, then each next waypoint nearest to the previous solution.
HOME_JOINTS_RAD = (math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
#: Largest joint change between consecutive contact waypoints before the path is called
#: discontinuous (a configuration flip the controller would not blend), radians.
MAX_JOINT_STEP_RAD = math.radians(30.0)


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
                         joints_start_rad: tuple[float, ...] | np.ndarray = HOME_JOINTS_RAD) -> np.ndarray:
    """Inverse kinematics of every waypoint of a trajectory (TCP target -> flange pose).

    Parameters
    ----------
    traj : Trajectory
        Waypoints in the base frame with rotations and ``tcp2flange``.
    robot : DHRobot
        Kinematic model (joint limits, singularity margins of ``check_reachable``).
    joints_start_rad : (6,) float, radians
        Configuration the first solution is chosen nearest to.

    Returns
    -------
    joints_rad : (N, 6) float64, radians
        One solution per waypoint, each nearest to the previous one.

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
    # All waypoints' IK at once; each is chosen nearest to the last reachable one before it,
    # and a segment entered by a joint move starts from its entry configuration.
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
    bad: list[tuple[int, str]] = []
    for i in np.flatnonzero(~ok | jump):
        if not ok[i]:
            bad.append((int(i), results[i].reason))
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


def _short_list(idx: list[int], limit: int = 6) -> str:
    return "[" + ", ".join(map(str, idx[:limit])) + (", ..." if len(idx) > limit else "") + f"] ({len(idx)})"
