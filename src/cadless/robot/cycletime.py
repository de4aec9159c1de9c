"""Cycle time of a program as the URScript of :mod:`cadless.robot.urscript` executes it.

The program is read as the controller runs it, move by move (the model of every move):

* ``movel`` (approach, retract, travel between segments; none is blended, ``r`` is 0):
  a trapezoidal speed profile over the straight-line distance with the move's ``v`` and
  ``a``, from rest to rest: ``t = L / v + v / a`` when the move is long enough to reach
  ``v`` (``L >= v^2 / a``), else the triangle ``t = 2 sqrt(L / a)``;
* ``movep`` chains (the contact pass under ``force_mode``): the blends keep the tool
  moving at its speed through the waypoints, so a chain of moves with blend radius > 0
  is one trapezoid over its whole length at the harmonic-mean speed of its steps
  (``L / sum(L_i / v_i)``), from rest (the touch-down) to rest (the last ``movep`` has
  ``r = 0``); a zero blend radius inside the chain is a stop. The path a blend cuts off
  (under 2 r per corner, r <= 2 mm) is ignored;
* ``movej`` (from and back to the safe home, and into a segment entered in another arm
  configuration, :mod:`cadless.robot.configuration`): all joints arrive together, led by
  the joint that turns the most, on a trapezoid with the joint speed and acceleration;
* the touch-stop (``speedl`` along tool z at the touch speed until ``tool_contact``): the
  nominal distance from the approach pose to the first contact waypoint at the touch
  speed, with its ramp at the ``speedl`` acceleration (0.5 m/s^2); the stop and the move
  back to the contact pose (micrometres) are neglected;
* ``sleep(0.2)`` before ``zero_ftsensor`` (the sensor settles): 0.2 s per segment.

The program's first ``movej`` to home is taken as already there (the robot starts at
its safe home); the last one, back home from where the program ended, is counted. A
``movel`` whose orientation changes along it (a travel between faces) is timed by its
translation: the controller scales the rotation to the translation (its own limits on
the tool's angular speed are not modelled). Hand-written: no maintained Python library
models URScript's motion commands; the profile is the one UR documents for ``movel``
and ``movej`` (``a`` and ``v`` of a trapezoid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.robot.frames import HOME_JOINTS_RAD
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.robot.urscript import blend_radii
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

#: ``sleep`` before ``zero_ftsensor`` in every segment of the force-controlled program, seconds.
ZERO_SETTLE_S = 0.2
#: The acceleration of the touch-stop's ``speedl``, m/s^2 (:data:`cadless.robot.urscript._TOUCH_STOP`).
TOUCH_ACCEL_M_S2 = 0.5


def trapezoid_time_s(distance: float, speed: float, accel: float) -> float:
    """Time of a rest-to-rest move of ``distance`` at most ``speed`` with ``accel`` ramps.

    Parameters
    ----------
    distance : float, metres or radians
    speed : float, m/s or rad/s, > 0
    accel : float, m/s^2 or rad/s^2, > 0

    Returns
    -------
    float, seconds
        ``distance / speed + speed / accel`` if the move reaches ``speed``, else
        ``2 sqrt(distance / accel)`` (a triangle); 0 for no distance.
    """
    d = abs(float(distance))
    if d == 0.0:
        return 0.0
    if not (speed > 0 and accel > 0):
        raise ValueError(f"trapezoid_time_s: speed and accel must be > 0, got {speed}, {accel}")
    if d >= speed * speed / accel:
        return d / speed + speed / accel
    return 2.0 * math.sqrt(d / accel)


def movep_chain_time_s(positions_m: np.ndarray, speeds_m_s: np.ndarray, radii_m: np.ndarray,
                       accel_m_s2: float) -> float:
    """Time of ``movep`` through ``positions_m[1:]`` from rest at ``positions_m[0]``.

    Parameters
    ----------
    positions_m : (K, 3) float64, metres
        The start, then the targets of the ``movep`` calls.
    speeds_m_s : (K,) float64, m/s
        ``v`` of the move ending at each point (``[0]`` unused).
    radii_m : (K,) float64, metres
        Blend radius at each point (``[0]`` and ``[-1]`` unused: the chain starts and ends
        at rest); a zero radius inside the chain is a stop.
    accel_m_s2 : float

    Returns
    -------
    float, seconds
    """
    p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return 0.0
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    v = np.asarray(speeds_m_s, dtype=np.float64)[1:]
    stops = np.flatnonzero(np.asarray(radii_m, dtype=np.float64)[1:-1] <= 0) + 1   # step indices after a stop
    total = 0.0
    for part in np.split(np.arange(len(step)), stops):
        length = float(step[part].sum())
        if length > 0:
            total += trapezoid_time_s(length, length / float(np.sum(step[part] / v[part])), accel_m_s2)
    return total


@dataclass(frozen=True)
class MotionParams:
    """The speeds of a program's moves, as the generated URScript uses them (SI).

    Attributes
    ----------
    accel_m_s2 : float
        ``a`` of every ``movel``/``movep``.
    joint_speed_rad_s, joint_accel_rad_s2 : float
        ``v`` and ``a`` of the ``movej`` moves.
    blend_fraction, max_blend_m : float
        The blend radii of the contact ``movep`` (:func:`cadless.robot.urscript.blend_radii`).
    home_joints_rad : (6,) float or None
        The safe home; None: the program has no home moves.
    touch_speed_m_s : float or None
        The touch-stop speed limit (``min(first contact speed, limit)``); None: the
        program has no touch-stop (the dry run moves to the first contact pose with
        ``movel`` at that waypoint's speed).
    speed_factor : float
        Every ``movel``/``movep`` speed of the trajectory is multiplied by it (the dry run;
        its joint speed is given as it is).
    max_speed_m_s : float or None
        ... and capped at it (None: no cap).
    """

    accel_m_s2: float = 0.5
    joint_speed_rad_s: float = 0.5
    joint_accel_rad_s2: float = 0.8
    blend_fraction: float = 0.4
    max_blend_m: float = 0.002
    home_joints_rad: tuple[float, ...] | None = HOME_JOINTS_RAD
    touch_speed_m_s: float | None = 0.010
    speed_factor: float = 1.0
    max_speed_m_s: float | None = None

    def speed(self, v: np.ndarray | float) -> np.ndarray:
        """The speed the program commands for the trajectory's ``v``."""
        out = np.asarray(v, dtype=np.float64) * self.speed_factor
        return out if self.max_speed_m_s is None else np.minimum(out, self.max_speed_m_s)


@dataclass(frozen=True)
class SegmentTime:
    """Time of one segment (pass), seconds.

    Attributes
    ----------
    segment : int
    label : str
    approach_s : float
        From the end of the previous segment (or home) through the approach waypoints.
    touch_s : float
        The sensor's settle and the touch-stop (force program), or the ``movel`` down to
        the first contact pose (dry run).
    contact_s : float
        The contact pass (``movep`` chain).
    retract_s : float
    contact_length_m : float, metres
    """

    segment: int
    label: str
    approach_s: float
    touch_s: float
    contact_s: float
    retract_s: float
    contact_length_m: float

    @property
    def total_s(self) -> float:
        return self.approach_s + self.touch_s + self.contact_s + self.retract_s

    def to_json(self) -> dict[str, Any]:
        return {"segment": self.segment, "label": self.label, "total_s": round(self.total_s, 3),
                "approach_s": round(self.approach_s, 3), "touch_s": round(self.touch_s, 3),
                "contact_s": round(self.contact_s, 3), "retract_s": round(self.retract_s, 3),
                "contact_length_m": round(self.contact_length_m, 4)}


def area_of(label: str) -> str:
    """The area a segment comes from: ``edges`` of ``edges[2]``, ``face front`` of ``face front/1``."""
    return label.split("[")[0].split("/")[0] or "pass"


@dataclass(frozen=True)
class CycleTime:
    """The estimated time of a whole program.

    Attributes
    ----------
    segments : tuple of SegmentTime
    home_return_s : float
        The ``movej`` back to the safe home at the end.
    """

    segments: tuple[SegmentTime, ...]
    home_return_s: float
    definition: str = field(default="")

    @property
    def total_s(self) -> float:
        return sum(s.total_s for s in self.segments) + self.home_return_s

    def by_area(self) -> dict[str, float]:
        """Seconds per area (segments grouped by :func:`area_of` their label), in program order."""
        out: dict[str, float] = {}
        for s in self.segments:
            out[area_of(s.label)] = out.get(area_of(s.label), 0.0) + s.total_s
        return out

    def to_json(self) -> dict[str, Any]:
        """``metrics.json`` ``planning.cycle_time`` (seconds)."""
        return {"total_s": round(self.total_s, 3),
                "contact_s": round(sum(s.contact_s for s in self.segments), 3),
                "home_return_s": round(self.home_return_s, 3),
                "areas_s": {k: round(v, 3) for k, v in self.by_area().items()},
                "segments": [s.to_json() for s in self.segments],
                "definition": self.definition or DEFINITION}


DEFINITION = ("estimated from the program as URScript runs it: movel/movep trapezoids (a, v), blended movep "
              "chains without stops, movej led by the joint that turns most, touch-stop at its speed, 0.2 s "
              "sensor settle per segment; from the safe home and back")


def _movel_chain_s(points: list[np.ndarray], speeds: list[float], accel: float) -> float:
    """Unblended ``movel`` from ``points[0]`` through the rest, each at its speed."""
    return sum(trapezoid_time_s(float(np.linalg.norm(b - a)), v, accel)
               for a, b, v in zip(points[:-1], points[1:], speeds[1:]))


def _movej_s(q0: np.ndarray, q1: np.ndarray, params: MotionParams) -> float:
    if not (np.isfinite(q0).all() and np.isfinite(q1).all()):
        return 0.0
    return trapezoid_time_s(float(np.abs(np.asarray(q1) - np.asarray(q0)).max()), params.joint_speed_rad_s,
                            params.joint_accel_rad_s2)


def _segment_time(si: int, seg: Trajectory, prev_end: np.ndarray | None, q_from: np.ndarray | None,
                  q_first: np.ndarray | None, params: MotionParams, q_via: np.ndarray | None = None) -> SegmentTime:
    """One segment's time; ``prev_end``: where the previous segment ended, left by ``movel``
    (None: reached by ``movej`` from ``q_from`` to ``q_first``, from home or into an entry
    configuration, through the segment's via posture when it has one; without joints that
    move counts 0 s)."""
    c = np.flatnonzero(seg.kind == CONTACT)
    a = np.flatnonzero(seg.kind == APPROACH)
    r = np.flatnonzero(seg.kind == RETRACT)
    p, v = seg.positions_m, params.speed(seg.speed_m_s)
    approach = 0.0
    pts: list[np.ndarray] = [] if prev_end is None else [prev_end]
    if prev_end is None and len(a) and q_from is not None and q_first is not None:
        # The program's movej to the via posture first, then into the entry (urscript._via_lines).
        legs = [q_from, q_via, q_first] if q_via is not None and np.isfinite(q_via).all() else [q_from, q_first]
        approach += sum(_movej_s(x, y, params) for x, y in zip(legs[:-1], legs[1:]))
    pts += [p[k] for k in a]
    approach += _movel_chain_s(pts, [0.0] * (len(pts) - len(a)) + [float(v[k]) for k in a], params.accel_m_s2)
    start = p[a[-1]] if len(a) else (prev_end if prev_end is not None else p[c[0]])
    down = float(np.linalg.norm(p[c[0]] - start))
    if params.touch_speed_m_s is not None:
        vt = min(float(seg.speed_m_s[c[0]]), params.touch_speed_m_s)
        touch = ZERO_SETTLE_S + down / vt + vt / (2 * TOUCH_ACCEL_M_S2)
    else:
        touch = trapezoid_time_s(down, float(v[c[0]]), params.accel_m_s2)
    radii = blend_radii(p[c], params.blend_fraction, params.max_blend_m)
    contact = movep_chain_time_s(p[c], v[c], radii, params.accel_m_s2)
    ret = [p[c[-1]]] + [p[k] for k in r]
    retract = _movel_chain_s(ret, [0.0] + [float(v[k]) for k in r], params.accel_m_s2)
    length = float(np.linalg.norm(np.diff(p[c], axis=0), axis=1).sum()) if len(c) > 1 else 0.0
    return SegmentTime(si, seg.label, approach, touch, contact, retract, length)


def cycle_time(traj: Trajectory, joints_rad: np.ndarray | None = None, params: MotionParams = MotionParams(),
               robot: DHRobot = UR5E) -> CycleTime:
    """The estimated time of the program of ``traj`` (see the module docstring).

    Parameters
    ----------
    traj : Trajectory
        The planned program (base frame).
    joints_rad : (N, 6) float64, radians, optional
        The joints of every waypoint (the collision check's); needed for the ``movej``
        from and back to home (without them those moves count 0 s).
    params : MotionParams
    robot : DHRobot
        For the configuration of the home the program returns to.

    Returns
    -------
    CycleTime
    """
    home = None if params.home_joints_rad is None else np.asarray(params.home_joints_rad, dtype=np.float64)
    q = None if joints_rad is None else np.asarray(joints_rad, dtype=np.float64).reshape(-1, 6)
    rows: list[SegmentTime] = []
    prev_end: np.ndarray | None = None
    q_prev = home
    for si, idx in enumerate(traj.segment_indices()):
        if not traj.contact[idx].any():
            continue
        seg = traj.subset(idx, (traj.labels[si],))
        q_first = None if q is None else q[idx[0]]
        # Reached by movej: the first segment from home, a segment with an entry configuration
        # (robot.configuration) from where the previous one ended; else by movel from there.
        entered = bool(np.isfinite(traj.entry_joint(si)).all())
        by_joint = (not rows and home is not None) or (bool(rows) and entered)
        rows.append(_segment_time(si, seg, None if by_joint else prev_end, q_prev if by_joint else None, q_first,
                                  params, traj.via_joint(si) if entered else None))
        prev_end = traj.positions_m[idx[-1]]
        q_prev = None if q is None else q[idx[-1]]
    back = 0.0
    if rows and home is not None and q is not None and np.isfinite(q[-1]).all():
        sols = robot.inverse(robot.forward(home), q[-1])   # the program's get_inverse_kin(home, qnear=current)
        back = _movej_s(q[-1], sols[0] if len(sols) else home, params)
    return CycleTime(tuple(rows), back)


def program_params(cfg: Any, limits: Any) -> MotionParams:
    """The :class:`MotionParams` of the force-controlled program written with ``cfg``
    (:class:`cadless.robot.urscript.URScriptConfig`) and ``limits`` (:class:`~cadless.robot.safety.SafetyLimits`)."""
    return MotionParams(cfg.accel_m_s2, cfg.joint_speed_rad_s, cfg.joint_accel_rad_s2, cfg.blend_fraction,
                        cfg.max_blend_m, cfg.home_joints_rad, limits.max_approach_speed_m_s)
