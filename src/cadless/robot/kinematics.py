"""Forward and closed-form inverse kinematics of 6-axis arms described by standard DH.

Frames
------
``base`` is the robot controller's base frame, which for a Universal Robots arm is the
standard-DH frame 0 (*not* ROS ``base_link``, which is rotated 180 degrees about z).
``flange`` is DH frame 6: the tool flange without any TCP offset (ROS ``tool0``).
Every transform is named ``a2b`` and maps coordinates in ``a`` to ``b``.

Standard DH (Denavit-Hartenberg, distal convention): the transform of link ``i`` is
``Rz(q_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)``.

The inverse kinematics is the well-known analytic solution for UR-type arms (Hawkins,
"Analytic inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013): up to 8
solutions from shoulder left/right x wrist up/down x elbow up/down, each then wrapped by
multiples of 2 pi into the joint limits.

Adding a robot is one new :class:`DHRobot` entry in :data:`ROBOTS`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_transform, invert_transform

__all__ = [
    "DEFAULT_MIN_SHOULDER_M",
    "DEFAULT_MIN_SINGULARITY",
    "DHRobot",
    "ROBOTS",
    "Reachability",
    "UR5E",
    "get_robot",
]

#: Default threshold on ``|sin q5|`` (wrist) and ``|sin q3|`` (elbow) below which
#: :meth:`DHRobot.check_reachable` calls a configuration singular (about 2.9 degrees).
DEFAULT_MIN_SINGULARITY = 0.05

#: Default smallest distance (metres) of the wrist point from the plane spanned by the base
#: z axis and the shoulder (joint 2) axis; closer than this is a shoulder singularity.
DEFAULT_MIN_SHOULDER_M = 0.01

_TWO_PI = 2.0 * math.pi
#: ``|sin q5|`` below which q5 is treated as exactly singular and q6 is chosen freely.
_WRIST_SINGULAR_EPS = 1e-10
#: Relative slack accepted on ``|cos q3| <= 1`` and on the shoulder offset condition, so
#: that exactly stretched or exactly shoulder-singular targets still solve.
_SOLVE_SLACK = 1e-10
#: Slack (radians) on joint limits and on duplicate-solution detection.
_ANGLE_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class Reachability:
    """Whether a flange pose can be reached, and if so by which joints.

    Attributes
    ----------
    ok : bool
        True when at least one inverse-kinematics solution lies within the joint limits
        and away from singularities.
    joints_rad : (6,) float64, radians, or None
        The best solution (nearest to the requested joints among the non-singular ones)
        when ``ok``; None otherwise. Read-only.
    reason : str
        ``""`` when ``ok``; otherwise one short human-readable line, for example
        ``"target 0.93 m from shoulder, beyond reach 0.85 m"``,
        ``"no IK solution within joint limits"``,
        ``"wrist singularity (|sin q5| = 0.003)"`` or ``"elbow fully stretched (...)"``.
    """

    ok: bool
    joints_rad: np.ndarray | None
    reason: str


@dataclass(frozen=True)
class DHRobot:
    """A 6-axis serial arm described by standard DH parameters.

    Attributes
    ----------
    name : str
        Model name as written in scan and job files (``"UR5e"``).
    d_m : tuple of 6 float, metres
        DH offsets along the previous z axis.
    a_m : tuple of 6 float, metres
        DH link lengths along the new x axis.
    alpha_rad : tuple of 6 float, radians
        DH link twists about the new x axis.
    joint_limits_rad : tuple of 6 (lo, hi) pairs, radians
        Allowed range of each joint, ``lo < hi``.
    max_reach_m : float, metres
        Advertised reach (flange distance from the shoulder), used to explain failures.

    Notes
    -----
    :meth:`forward` and :meth:`link_frames` work for any DH table. :meth:`inverse` needs the
    UR geometry: ``a1 = a4 = a5 = a6 = 0``, ``d2 = d3 = 0`` and
    ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``.

    Raises
    ------
    InputError
        On construction, if a parameter tuple does not have 6 finite entries or a joint
        limit is not an increasing pair.
    """

    name: str
    d_m: tuple[float, ...]
    a_m: tuple[float, ...]
    alpha_rad: tuple[float, ...]
    joint_limits_rad: tuple[tuple[float, float], ...]
    max_reach_m: float

    def __post_init__(self) -> None:
        for field in ("d_m", "a_m", "alpha_rad"):
            values = getattr(self, field)
            if len(values) != 6 or not all(math.isfinite(float(v)) for v in values):
                raise InputError(f"DHRobot {self.name!r}: {field} must have 6 finite entries, got {values!r}")
        limits = self.joint_limits_rad
        if len(limits) != 6 or not all(len(pair) == 2 and float(pair[0]) < float(pair[1]) for pair in limits):
            raise InputError(
                f"DHRobot {self.name!r}: joint_limits_rad must be 6 (lo, hi) pairs with lo < hi, got {limits!r}"
            )
        if not (math.isfinite(self.max_reach_m) and self.max_reach_m > 0):
            raise InputError(f"DHRobot {self.name!r}: max_reach_m must be a positive number, got {self.max_reach_m}")

    # ------------------------------------------------------------------ forward

    def forward(self, joints_rad: Any) -> np.ndarray:
        """Flange pose in the base frame for the given joint angles.

        Parameters
        ----------
        joints_rad : (6,) or (N, 6) float, radians
            Joint angles q1..q6.

        Returns
        -------
        flange2base : (4, 4) or (N, 4, 4) float64, metres, base frame
            Maps flange coordinates to base coordinates.

        Raises
        ------
        InputError
            If ``joints_rad`` is not (6,) or (N, 6) finite numbers.
        """
        q = _check_joints(joints_rad, "joints_rad", allow_batch=True)
        links = self._link_transforms(np.atleast_2d(q))
        flange2base = links[:, 0]
        for i in range(1, 6):
            flange2base = flange2base @ links[:, i]
        return flange2base[0] if q.ndim == 1 else flange2base

    def link_frames(self, joints_rad: Any) -> np.ndarray:
        """Poses of all DH frames in the base frame: base, then joints 1..6 (the flange).

        Parameters
        ----------
        joints_rad : (6,) or (N, 6) float, radians
            Joint angles q1..q6.

        Returns
        -------
        frame2base : (7, 4, 4) or (N, 7, 4, 4) float64, metres, base frame
            ``frame2base[0]`` is the identity (base), ``frame2base[i]`` is DH frame ``i``
            (the frame after joint ``i``); ``frame2base[6]`` equals :meth:`forward`.

        Raises
        ------
        InputError
            If ``joints_rad`` is not (6,) or (N, 6) finite numbers.
        """
        q = _check_joints(joints_rad, "joints_rad", allow_batch=True)
        links = self._link_transforms(np.atleast_2d(q))
        frames = np.empty((links.shape[0], 7, 4, 4))
        frames[:, 0] = np.eye(4)
        for i in range(6):
            frames[:, i + 1] = frames[:, i] @ links[:, i]
        return frames[0] if q.ndim == 1 else frames

    def _link_transforms(self, q: np.ndarray) -> np.ndarray:
        """(N, 6) joint angles -> (N, 6, 4, 4) DH link transforms ``frame_i2frame_{i-1}``."""
        ct, st = _clean(np.cos(q)), _clean(np.sin(q))
        alpha = np.asarray(self.alpha_rad, dtype=np.float64)
        ca, sa = _clean(np.cos(alpha)), _clean(np.sin(alpha))
        a = np.asarray(self.a_m, dtype=np.float64)
        d = np.asarray(self.d_m, dtype=np.float64)
        m = np.zeros(q.shape + (4, 4))
        m[..., 0, 0] = ct
        m[..., 0, 1] = -st * ca
        m[..., 0, 2] = st * sa
        m[..., 0, 3] = a * ct
        m[..., 1, 0] = st
        m[..., 1, 1] = ct * ca
        m[..., 1, 2] = -ct * sa
        m[..., 1, 3] = a * st
        m[..., 2, 1] = sa
        m[..., 2, 2] = ca
        m[..., 2, 3] = d
        m[..., 3, 3] = 1.0
        return m

    # ------------------------------------------------------------------ inverse

    def inverse(self, flange2base: Any, joints_near_rad: Any = None, *, all_turns: bool = False) -> np.ndarray:
        """All closed-form inverse-kinematics solutions within the joint limits.

        Parameters
        ----------
        flange2base : (4, 4) float, metres, base frame
            Wanted flange pose.
        joints_near_rad : (6,) float, radians, optional
            Reference configuration (usually the current joints). Solutions are sorted by
            Euclidean joint-space distance to it, each joint is wrapped by a multiple of
            2 pi to the value nearest to it, and at a wrist singularity q6 is set to its
            q6. Defaults to all zeros.
        all_turns : bool
            If False (default), return one solution per analytic branch (at most 8). If
            True, also return every other 2 pi shift of each joint that stays within the
            limits (up to 8 * 2**6 solutions with +-2 pi limits).

        Returns
        -------
        joints_rad : (K, 6) float64, radians
            Distinct solutions, nearest to ``joints_near_rad`` first; shape (0, 6) if the
            pose cannot be reached within the joint limits.

        Raises
        ------
        InputError
            If ``flange2base`` is not a rigid 4x4 transform, ``joints_near_rad`` is not 6
            finite numbers, or the robot does not have the UR geometry the closed form
            assumes.
        """
        target2base = check_transform(flange2base, "flange2base")
        near = self._near(joints_near_rad)
        return self._solve(target2base, near, all_turns)

    def check_reachable(
        self,
        flange2base: Any,
        joints_near_rad: Any = None,
        min_singularity: float = DEFAULT_MIN_SINGULARITY,
        min_shoulder_m: float = DEFAULT_MIN_SHOULDER_M,
    ) -> Reachability:
        """Whether the flange pose is reachable within the joint limits, away from singularities.

        Parameters
        ----------
        flange2base : (4, 4) float, metres, base frame
            Wanted flange pose.
        joints_near_rad : (6,) float, radians, optional
            Reference configuration; the reachable solution nearest to it is returned.
        min_singularity : float, dimensionless
            Smallest accepted ``|sin q5|`` (wrist) and ``|sin q3|`` (elbow). 0 disables
            both checks.
        min_shoulder_m : float, metres
            Smallest accepted distance of the wrist point (DH frame 5 origin) from the plane
            of the base z axis and the shoulder axis. 0 disables the check.

        Returns
        -------
        Reachability
            ``ok``, the chosen ``joints_rad`` and, when not ok, the ``reason``. Among the
            solutions (nearest first) the first non-singular one is chosen; if all are
            singular the reason describes the nearest one.

        Raises
        ------
        InputError
            As :meth:`inverse`, or if a threshold is negative.
        """
        target2base = check_transform(flange2base, "flange2base")
        near = self._near(joints_near_rad)
        if not (min_singularity >= 0 and min_shoulder_m >= 0):
            raise InputError(
                f"check_reachable: thresholds must be >= 0, got min_singularity={min_singularity}, "
                f"min_shoulder_m={min_shoulder_m}"
            )
        solutions = self._solve(target2base, near, all_turns=False)
        if len(solutions) == 0:
            return Reachability(False, None, self._explain_unreachable(target2base))
        first_reason = ""
        for q in solutions:
            reason = self._singularity(q, min_singularity, min_shoulder_m)
            if not reason:
                joints = q.copy()
                joints.setflags(write=False)
                return Reachability(True, joints, "")
            first_reason = first_reason or reason
        return Reachability(False, None, first_reason)

    # ------------------------------------------------------------------ internals

    def _near(self, joints_near_rad: Any) -> np.ndarray:
        if joints_near_rad is None:
            return np.zeros(6)
        return _check_joints(joints_near_rad, "joints_near_rad", allow_batch=False)

    def _check_ur_geometry(self) -> None:
        a, d, alpha = self.a_m, self.d_m, self.alpha_rad
        half = math.pi / 2.0
        expected_alpha = (half, 0.0, 0.0, half, -half, 0.0)
        ok = (
            a[0] == 0.0 and a[3] == 0.0 and a[4] == 0.0 and a[5] == 0.0
            and d[1] == 0.0 and d[2] == 0.0
            and all(abs(x - y) < 1e-12 for x, y in zip(alpha, expected_alpha))
        )
        if not ok:
            raise InputError(
                f"robot {self.name!r}: closed-form inverse kinematics needs UR geometry "
                f"(a1=a4=a5=a6=0, d2=d3=0, alpha=(pi/2, 0, 0, pi/2, -pi/2, 0)), got "
                f"a_m={a}, d_m={d}, alpha_rad={alpha}"
            )

    def _solve(self, target2base: np.ndarray, near: np.ndarray, all_turns: bool) -> np.ndarray:
        self._check_ur_geometry()
        principal = self._principal_solutions(target2base, q6_free=float(near[5]))
        limits = np.asarray(self.joint_limits_rad, dtype=np.float64)
        candidates: list[np.ndarray] = []
        for q in principal:
            candidates.extend(_wrap_into_limits(q, near, limits, all_turns))
        if not candidates:
            return np.zeros((0, 6))
        sols = np.array(candidates)
        order = np.argsort(np.linalg.norm(sols - near, axis=1), kind="stable")
        unique: list[np.ndarray] = []
        for q in sols[order]:
            if all(np.abs(q - u).max() > _ANGLE_EPS for u in unique):
                unique.append(q)
        return np.array(unique)

    def _principal_solutions(self, target2base: np.ndarray, q6_free: float) -> list[np.ndarray]:
        """Analytic branches with every angle in (-pi, pi]; limits not applied."""
        _, _, _, d4, d5, d6 = (float(v) for v in self.d_m)
        a2, a3 = float(self.a_m[1]), float(self.a_m[2])
        rot = target2base[:3, :3]
        # Wrist point (frame 5 origin) lies d6 behind the flange along the flange z axis.
        p05 = target2base[:3, 3] - d6 * rot[:, 2]
        r = math.hypot(p05[0], p05[1])
        # q1: the wrist point must sit d4 off the arm plane: sin(q1 - phi) * r = d4.
        if r < abs(d4) * (1.0 - _SOLVE_SLACK) or r == 0.0:
            return []
        phi = math.atan2(p05[1], p05[0])
        offset = math.asin(max(-1.0, min(1.0, d4 / r)))
        solutions: list[np.ndarray] = []
        for q1 in (phi + offset, phi + math.pi - offset):
            base2frame1 = invert_transform(self._link_transforms(np.array([[q1, 0, 0, 0, 0, 0]]))[0, 0])
            flange2frame1 = base2frame1 @ target2base
            r16 = flange2frame1[:3, :3]
            # R16 = Rz(q2+q3+q4) @ Ry(-q5) @ Rz(q6); its last row is (s5 c6, -s5 s6, c5).
            s5_abs = math.hypot(r16[2, 0], r16[2, 1])
            c5 = r16[2, 2]
            for wrist in (1.0, -1.0):
                q5 = math.atan2(wrist * s5_abs, c5)
                if s5_abs < _WRIST_SINGULAR_EPS:
                    q6 = q6_free
                else:
                    q6 = math.atan2(-wrist * r16[2, 1], wrist * r16[2, 0])
                rz234 = r16 @ _rot_z(-q6) @ _rot_y(q5)
                q234 = math.atan2(rz234[1, 0], rz234[0, 0])
                # Frame 4 origin in frame 1: back from the wrist point along z4 = (s234, -c234, 0).
                p15 = flange2frame1[:3, 3] - d6 * r16[:, 2]
                x = p15[0] - d5 * math.sin(q234)
                y = p15[1] + d5 * math.cos(q234)
                c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + _SOLVE_SLACK:
                    continue
                c3 = max(-1.0, min(1.0, c3))
                for elbow in (1.0, -1.0):
                    s3 = elbow * math.sqrt(1.0 - c3 * c3)
                    q3 = math.atan2(s3, c3)
                    q2 = math.atan2(y, x) - math.atan2(a3 * s3, a2 + a3 * c3)
                    q4 = q234 - q2 - q3
                    solutions.append(_wrap_pi(np.array([q1, q2, q3, q4, q5, q6])))
        return solutions

    def _singularity(self, q: np.ndarray, min_singularity: float, min_shoulder_m: float) -> str:
        """Reason string if ``q`` is near a singularity, else ``""``."""
        s5 = abs(math.sin(q[4]))
        if s5 < min_singularity:
            return f"wrist singularity (|sin q5| = {s5:.3f})"
        s3 = abs(math.sin(q[2]))
        if s3 < min_singularity:
            kind = "stretched" if math.cos(q[2]) > 0 else "folded"
            return f"elbow fully {kind} (|sin q3| = {s3:.3f})"
        a2, a3, d5 = float(self.a_m[1]), float(self.a_m[2]), float(self.d_m[4])
        # Jacobian determinant is a2 a3 s3 s5 (a2 c2 + a3 c23 + d5 s234): the last factor is
        # the wrist point's distance from the plane of the base and shoulder axes.
        shoulder = abs(a2 * math.cos(q[1]) + a3 * math.cos(q[1] + q[2]) + d5 * math.sin(q[1] + q[2] + q[3]))
        if shoulder < min_shoulder_m:
            return f"shoulder singularity (wrist point {shoulder:.3f} m from the base-shoulder plane)"
        return ""

    def _explain_unreachable(self, target2base: np.ndarray) -> str:
        d1, d4, d6 = float(self.d_m[0]), float(self.d_m[3]), float(self.d_m[5])
        shoulder_base = np.array([0.0, 0.0, d1])
        distance = float(np.linalg.norm(target2base[:3, 3] - shoulder_base))
        if distance > self.max_reach_m:
            return f"target {distance:.2f} m from shoulder, beyond reach {self.max_reach_m:.2f} m"
        p05 = target2base[:3, 3] - d6 * target2base[:3, 2]
        r = math.hypot(p05[0], p05[1])
        if r < abs(d4):
            return (f"wrist point {r:.3f} m from the base axis, inside the shoulder offset "
                    f"{abs(d4):.3f} m")
        if self._principal_solutions(target2base, q6_free=0.0):
            return "no IK solution within joint limits"
        return "target outside the arm's workspace for this orientation (elbow cannot reach the wrist point)"


def _check_joints(value: Any, name: str, allow_batch: bool) -> np.ndarray:
    try:
        q = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected 6 joint angles (radians), got {value!r}") from None
    shape_ok = q.shape == (6,) or (allow_batch and q.ndim == 2 and q.shape[1] == 6)
    if not shape_ok:
        expected = "(6,) or (N, 6)" if allow_batch else "(6,)"
        raise InputError(f"{name}: expected shape {expected}, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"{name}: joint angles must be finite")
    return q


def _wrap_into_limits(q: np.ndarray, near: np.ndarray, limits: np.ndarray, all_turns: bool) -> list[np.ndarray]:
    """2 pi shifts of each joint of ``q`` within ``limits``: nearest to ``near`` or all."""
    if not all_turns:
        # Closed form of the nearest shift, in plain floats: this runs for all 8 branches of
        # every waypoint of every path, where numpy's per-call overhead dominates.
        out = []
        for j in range(6):
            lo, hi = float(limits[j, 0]), float(limits[j, 1])
            qj, nj = float(q[j]), float(near[j])
            k_lo = math.ceil((lo - _ANGLE_EPS - qj) / _TWO_PI)
            k_hi = math.floor((hi + _ANGLE_EPS - qj) / _TWO_PI)
            if k_lo > k_hi:
                return []
            k = min(max(round((nj - qj) / _TWO_PI), k_lo), k_hi)
            best, best_d = 0.0, math.inf
            for kk in (k - 1, k, k + 1):  # the nearer of the neighbours (ties: lower k)
                if k_lo <= kk <= k_hi:
                    v = min(max(qj + kk * _TWO_PI, lo), hi)
                    if abs(v - nj) < best_d:
                        best, best_d = v, abs(v - nj)
            out.append(best)
        return [np.array(out)]
    options: list[list[float]] = []
    for j in range(6):
        lo, hi = limits[j]
        k_lo = math.ceil((lo - _ANGLE_EPS - q[j]) / _TWO_PI)
        k_hi = math.floor((hi + _ANGLE_EPS - q[j]) / _TWO_PI)
        values = [min(max(q[j] + k * _TWO_PI, lo), hi) for k in range(k_lo, k_hi + 1)]
        if not values:
            return []
        if not all_turns:
            values = [min(values, key=lambda v: abs(v - near[j]))]
        options.append(values)
    return [np.array(combo) for combo in itertools.product(*options)]


def _wrap_pi(q: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return math.pi - np.mod(math.pi - q, _TWO_PI)


def _clean(x: np.ndarray) -> np.ndarray:
    """Snap cos/sin round-off (|x| < 1e-15, e.g. cos(pi/2)) to exact zero."""
    return np.where(np.abs(x) < 1e-15, 0.0, x)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: Universal Robots UR5e, official nominal DH (universal-robots.com, "DH parameters for
#: calculations of kinematics and dynamics"). Joint limits are the controller default of
#: +-2 pi on every joint; many cells configure the elbow (q3) to +-pi as a safety setting,
#: in which case build a variant with ``dataclasses.replace``. Nominal DH can be off by
#: millimetres from a particular robot's calibrated kinematics.
UR5E = DHRobot(
    name="UR5e",
    d_m=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    a_m=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    alpha_rad=(math.pi / 2.0, 0.0, 0.0, math.pi / 2.0, -math.pi / 2.0, 0.0),
    joint_limits_rad=((-_TWO_PI, _TWO_PI),) * 6,
    max_reach_m=0.85,
)

#: Known robot models by the name used in scan and job files.
ROBOTS: dict[str, DHRobot] = {"UR5e": UR5E}


def get_robot(name: str) -> DHRobot:
    """The robot model registered under ``name``.

    Parameters
    ----------
    name : str
        Model name, e.g. ``"UR5e"`` (case-sensitive).

    Returns
    -------
    DHRobot

    Raises
    ------
    KeyError
        If the model is unknown; the message lists the known models.
    """
    try:
        return ROBOTS[name]
    except KeyError:
        raise KeyError(f"unknown robot model {name!r}; known: {', '.join(sorted(ROBOTS))}") from None
