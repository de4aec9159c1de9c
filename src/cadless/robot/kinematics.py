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
from cadless.geometry import RIGID_TOLERANCE, check_transform, invert_transform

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
#: Batched inverse kinematics (:meth:`DHRobot.check_reachable_chain`) agrees with the
#: per-pose solver to round-off (numpy's and ``math``'s atan2/asin/hypot may differ in the
#: last bit), amplified near singularities: about 1e-13 rad where ``|sin q3|`` and
#: ``|sin q5|`` exceed 0.03, 3e-11 rad down to 1e-3. It leaves a pose to the per-pose
#: solver when a decision (a singularity threshold, a tie between two 2 pi shifts or two
#: solutions) is closer than _DECISION_MARGIN to flipping, ...
_DECISION_MARGIN = 1e-9
#: ... or a joint is within this many turns of the edge of its 2 pi shifts' range, ...
_BOUNDARY_MARGIN = 1e-10
#: ... or two branches agree to _DUPLICATE_MARGIN (radians, modulo 2 pi): the per-pose
#: solver deduplicates them, and which copy it keeps is a tie; ...
_DUPLICATE_MARGIN = 1e-8
#: ... or ``|d4 / r|`` or ``|cos q3|`` is within _DEGENERATE_MARGIN of 1, or ``|sin q5|``
#: of a branch is below _DEGENERATE_WRIST: near the shoulder offset, a stretched elbow or
#: a singular wrist round-off grows without bound (and at an exactly singular wrist q6
#: follows the previous pose); ...
_DEGENERATE_MARGIN = 1e-6
_DEGENERATE_WRIST = 1e-3
#: ... or the chosen solution has ``|sin q3|`` or ``|sin q5|`` below _CONDITIONED_SIN, or
#: its wrist point within _CONDITIONED_SHOULDER_M of the base-shoulder plane, so that the
#: two agree to 1e-12 rad (the defaults reject such solutions as singular anyway).
_CONDITIONED_SIN = 0.04
_CONDITIONED_SHOULDER_M = 0.005
#: Joint ranges wider than this many turns are left to the per-pose solver.
_MAX_TURNS = 16
#: Index grids for picking one 2 pi shift per branch and joint.
_ROWS, _COLS = np.indices((8, 6))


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

    def principal_solutions_batch(self, flange2base: Any, q6_free: Any = 0.0) -> np.ndarray:
        """The 8 analytic IK branches of many flange poses at once; joint limits not applied.

        Vectorised twin of the per-pose closed form used by :meth:`inverse`: same branch
        order (shoulder, then wrist, then elbow sign: index ``4 i_shoulder + 2 i_wrist +
        i_elbow``), same slack on the reach conditions, and every angle wrapped to
        (-pi, pi]. Results agree with the per-pose solution to round-off (numpy and
        ``math`` trigonometry may differ in the last bit), amplified near singularities:
        about 1e-13 rad where ``|sin q3|`` and ``|sin q5|`` exceed 0.03.

        Parameters
        ----------
        flange2base : (N, 4, 4) float, metres, base frame
            Wanted flange poses (rigid; only shape and finiteness are checked here).
        q6_free : float or (N,) float, radians
            q6 used where the wrist is exactly singular (``|sin q5| < 1e-10``), where q6
            is free; usually the current q6.

        Returns
        -------
        joints_rad : (N, 8, 6) float64, radians
            Branch solutions; a branch that does not exist for a pose (wrist point inside
            the shoulder offset, or elbow unable to reach) is all NaN.

        Raises
        ------
        InputError
            If ``flange2base`` is not (N, 4, 4) finite numbers, ``q6_free`` does not
            broadcast to (N,) finite numbers, or the robot does not have the UR geometry.
        """
        self._check_ur_geometry()
        target2base = _check_transform_batch(flange2base, "flange2base")
        try:
            q6 = np.broadcast_to(np.asarray(q6_free, dtype=np.float64), (len(target2base),))
        except (TypeError, ValueError):
            raise InputError(f"q6_free: expected a number or {len(target2base)} numbers, got {q6_free!r}") from None
        if not np.all(np.isfinite(q6)):
            raise InputError("q6_free: must be finite")
        return self._principal_batch(target2base, q6)[0]

    def check_reachable_chain(
        self,
        flange2base: Any,
        joints_start_rad: Any = None,
        min_singularity: float = DEFAULT_MIN_SINGULARITY,
        min_shoulder_m: float = DEFAULT_MIN_SHOULDER_M,
    ) -> list[Reachability]:
        """:meth:`check_reachable` along a sequence of poses, each nearest to the last solution.

        Gives the results of the loop ``near = joints_start_rad; for each pose:
        r = check_reachable(pose, near); if r.ok: near = r.joints_rad`` (the same ``ok``
        and ``reason``, joints equal to within 1e-12 rad), but solves the analytic
        branches of all poses at once (:meth:`principal_solutions_batch`) and keeps only
        the choice among them in the loop. A pose whose choice sits within round-off of a
        decision (a wrist at or near its singularity, where q6 follows ``near``, a tie
        between two 2 pi shifts or two solutions, a threshold) or that has no acceptable
        solution (for the reason) is solved by :meth:`check_reachable` itself.

        Parameters
        ----------
        flange2base : (N, 4, 4) float, metres, base frame
            Wanted flange poses, in path order.
        joints_start_rad : (6,) float, radians, optional
            Reference configuration of the first pose; defaults to all zeros.
        min_singularity, min_shoulder_m : float
            As :meth:`check_reachable`.

        Returns
        -------
        list of Reachability
            One per pose, as :meth:`check_reachable` returns it.

        Raises
        ------
        InputError
            If ``flange2base`` is not (N, 4, 4) numbers, and otherwise as
            :meth:`check_reachable` raises for the first offending pose.
        """
        poses = _pose_sequence(flange2base)
        n = len(poses)
        if n == 0:
            return []
        try:  # what check_reachable rejects on its first call is reported by it, below
            near = self._near(joints_start_rad)
            self._check_ur_geometry()
            fast = min_singularity >= 0 and min_shoulder_m >= 0
        except InputError:
            fast = False
        if not fast:
            return self._chain_scalar(poses, joints_start_rad, min_singularity, min_shoulder_m)

        limits = np.asarray(self.joint_limits_rad, dtype=np.float64)
        lo, hi = limits[:, 0], limits[:, 1]
        if not (np.all(np.isfinite(limits)) and np.all(hi - lo < _MAX_TURNS * _TWO_PI)):
            return self._chain_scalar(poses, joints_start_rad, min_singularity, min_shoulder_m)

        principal, scalar = self._principal_batch(np.where(np.isfinite(poses), poses, 0.0), np.zeros(n))
        scalar |= ~_clearly_rigid(poses)
        k_lo, k_hi, usable, ambiguous = _turn_ranges(principal, lo, hi)
        scalar |= ambiguous
        good = ~scalar
        shifted, off, unusable = _shifted_branches(principal[good], k_lo[good], k_hi[good], usable[good], lo, hi)
        slot = np.cumsum(good) - 1

        results: list[Reachability] = []
        for i in range(n):
            joints = None
            if good[i]:
                m = slot[i]
                joints = self._choose(shifted[m], off[m], unusable[m], near, min_singularity, min_shoulder_m)
            if joints is None:
                r = self.check_reachable(poses[i], near, min_singularity, min_shoulder_m)
            else:
                joints.setflags(write=False)
                r = Reachability(True, joints, "")
            results.append(r)
            if r.ok:
                near = np.asarray(r.joints_rad)
        return results

    def _choose(self, shifted: np.ndarray, off: np.ndarray, unusable: np.ndarray, near: np.ndarray,
                min_singularity: float, min_shoulder_m: float) -> np.ndarray | None:
        """The :meth:`check_reachable` choice among one pose's branches, or None.

        ``shifted`` (S, 8, 6) holds every 2 pi shift of every joint of every branch,
        clamped to the limits, ``off`` (S, 8, 6) is 0 where the shift is within the
        limits and inf where not, and ``unusable`` (8,) is inf for branches with a joint
        no shift brings into the limits. Mirrors :meth:`check_reachable`: per joint the
        shift nearest to ``near`` (ties: the lower shift, as ``_wrap_into_limits``), the
        stable sort by distance to ``near`` and the first non-singular solution. None
        when no branch qualifies or a decision is within round-off; the caller then asks
        :meth:`check_reachable`.
        """
        d = np.abs(shifted - near) + off
        wrapped = shifted[d.argmin(axis=0), _ROWS, _COLS]  # first minimum: ties go to the lower shift
        delta = wrapped - near
        dist = np.sqrt(np.einsum("ij,ij->i", delta, delta)) + unusable
        order = np.argsort(dist, kind="stable")
        for pos, b in enumerate(order):
            if not dist[b] < math.inf:
                return None
            sol = wrapped[b]
            s5, s3, shoulder = self._singularity_measures(sol)
            if (abs(s5 - min_singularity) < _DECISION_MARGIN or abs(s3 - min_singularity) < _DECISION_MARGIN
                    or abs(shoulder - min_shoulder_m) < _DECISION_MARGIN):
                return None
            if s5 < min_singularity or s3 < min_singularity or shoulder < min_shoulder_m:
                continue
            if min(s5, s3) < _CONDITIONED_SIN or shoulder < _CONDITIONED_SHOULDER_M:
                return None
            if pos + 1 < len(order) and not dist[order[pos + 1]] - dist[b] >= _DECISION_MARGIN:
                return None
            if len(d) > 1:  # a tie between the two nearest shifts of a joint
                nearest = np.partition(d[:, b], 1, axis=0)
                if np.any(nearest[1] - nearest[0] < _DECISION_MARGIN):
                    return None
            return sol.copy()
        return None

    def _chain_scalar(self, poses: np.ndarray, near: Any, min_singularity: float,
                      min_shoulder_m: float) -> list[Reachability]:
        """Reference loop of :meth:`check_reachable_chain` (also its path for invalid input)."""
        results = []
        for pose in poses:
            r = self.check_reachable(pose, near, min_singularity, min_shoulder_m)
            results.append(r)
            if r.ok:
                near = r.joints_rad
        return results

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

    def _principal_batch(self, target2base: np.ndarray, q6_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4, 4) poses -> (N, 8, 6) branches as :meth:`_principal_solutions` (NaN: none).

        Also returns an (N,) mask of poses near a degenerate case (wrist point at the
        shoulder offset, wrist or elbow nearly singular), where round-off is amplified or
        a branch may exist on one side of the slack and not the other.
        """
        _, _, _, d4, d5, d6 = (float(v) for v in self.d_m)
        a2, a3 = float(self.a_m[1]), float(self.a_m[2])
        n = len(target2base)
        rot = target2base[:, :3, :3]
        p05 = target2base[:, :3, 3] - d6 * rot[:, :, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.hypot(p05[:, 0], p05[:, 1])
            reach = ~((r < abs(d4) * (1.0 - _SOLVE_SLACK)) | (r == 0.0))
            ratio = d4 / r
            degenerate = ~(np.abs(ratio) < 1.0 - _DEGENERATE_MARGIN)
            phi = np.arctan2(p05[:, 1], p05[:, 0])
            offset = np.arcsin(np.clip(ratio, -1.0, 1.0))
            q1 = np.stack([phi + offset, phi + math.pi - offset], axis=1)  # (N, 2)
            q_link = np.zeros((2 * n, 6))
            q_link[:, 0] = q1.reshape(-1)
            frame12base = self._link_transforms(q_link)[:, 0].reshape(n, 2, 4, 4)
            base2frame1 = np.zeros_like(frame12base)
            r1t = np.swapaxes(frame12base[..., :3, :3], -1, -2)
            base2frame1[..., :3, :3] = r1t
            base2frame1[..., :3, 3] = -(r1t @ frame12base[..., :3, 3:4])[..., 0]
            base2frame1[..., 3, 3] = 1.0
            flange2frame1 = base2frame1 @ target2base[:, None]  # (N, 2, 4, 4)
            r16 = flange2frame1[..., :3, :3]
            s5_abs = np.hypot(r16[..., 2, 0], r16[..., 2, 1])  # (N, 2)
            degenerate |= reach & np.any(s5_abs < _DEGENERATE_WRIST, axis=1)
            wrist = np.array([1.0, -1.0])  # (N, 2 shoulder, 2 wrist) from here on
            q5 = np.arctan2(wrist * s5_abs[..., None], r16[..., 2, 2, None])
            q6 = np.where(s5_abs[..., None] < _WRIST_SINGULAR_EPS, q6_free[:, None, None],
                          np.arctan2(-wrist * r16[..., 2, 1, None], wrist * r16[..., 2, 0, None]))
            # Column 0 of R16 @ Rz(-q6) @ Ry(q5), whose rows 0 and 1 give q2 + q3 + q4.
            c6, s6 = np.cos(q6), np.sin(q6)
            c5, s5 = np.cos(q5), np.sin(q5)
            col = r16[..., :, 0, None] * c6[..., None, :] - r16[..., :, 1, None] * s6[..., None, :]
            rz234 = col * c5[..., None, :] - r16[..., :, 2, None] * s5[..., None, :]  # (N, 2, 3, 2)
            q234 = np.arctan2(rz234[..., 1, :], rz234[..., 0, :])
            p15 = flange2frame1[..., :3, 3] - d6 * r16[..., :, 2]
            x = p15[..., 0, None] - d5 * np.sin(q234)
            y = p15[..., 1, None] + d5 * np.cos(q234)
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            elbow_ok = reach[:, None, None] & (np.abs(c3) <= 1.0 + _SOLVE_SLACK)
            degenerate |= np.any(np.abs(np.abs(c3) - 1.0) < _DEGENERATE_MARGIN, axis=(1, 2))
            c3 = np.clip(c3, -1.0, 1.0)[..., None]  # (N, 2, 2, 1 elbow)
            s3 = np.array([1.0, -1.0]) * np.sqrt(1.0 - c3 * c3)
            q3 = np.arctan2(s3, c3)
            q2 = np.arctan2(y, x)[..., None] - np.arctan2(a3 * s3, a2 + a3 * c3)
            q4 = q234[..., None] - q2 - q3
            shape = q2.shape  # (N, 2, 2, 2)
            q = np.stack([np.broadcast_to(q1[:, :, None, None], shape), q2, q3, q4,
                          np.broadcast_to(q5[..., None], shape), np.broadcast_to(q6[..., None], shape)], axis=-1)
            q = _wrap_pi(q)
        q[~np.broadcast_to(elbow_ok[..., None], shape)] = np.nan
        return q.reshape(n, 8, 6), degenerate

    def _singularity_measures(self, q: np.ndarray) -> tuple[float, float, float]:
        """``|sin q5|``, ``|sin q3|`` and the wrist point's distance (metres) from the
        base-shoulder plane: the factors of the Jacobian determinant that can vanish."""
        a2, a3, d5 = float(self.a_m[1]), float(self.a_m[2]), float(self.d_m[4])
        s5 = abs(math.sin(q[4]))
        s3 = abs(math.sin(q[2]))
        # Jacobian determinant is a2 a3 s3 s5 (a2 c2 + a3 c23 + d5 s234): the last factor is
        # the wrist point's distance from the plane of the base and shoulder axes.
        shoulder = abs(a2 * math.cos(q[1]) + a3 * math.cos(q[1] + q[2]) + d5 * math.sin(q[1] + q[2] + q[3]))
        return s5, s3, shoulder

    def _singularity(self, q: np.ndarray, min_singularity: float, min_shoulder_m: float) -> str:
        """Reason string if ``q`` is near a singularity, else ``""``."""
        s5, s3, shoulder = self._singularity_measures(q)
        if s5 < min_singularity:
            return f"wrist singularity (|sin q5| = {s5:.3f})"
        if s3 < min_singularity:
            kind = "stretched" if math.cos(q[2]) > 0 else "folded"
            return f"elbow fully {kind} (|sin q3| = {s3:.3f})"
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


def _pose_sequence(flange2base: Any) -> np.ndarray:
    """(N, 4, 4) float64 of the poses (not yet checked to be rigid)."""
    try:
        poses = np.array(flange2base, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("flange2base: expected (N, 4, 4) numbers") from None
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InputError(f"flange2base: expected shape (N, 4, 4), got {poses.shape}")
    return poses


def _turn_ranges(principal: np.ndarray, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For (N, 8, 6) branches: the range ``k_lo .. k_hi`` (N, 8, 6) of 2 pi shifts that keep
    each joint within its limits (as :func:`_wrap_into_limits`), which branches are usable
    (N, 8), and which poses (N,) sit within round-off of a decision (a shift at a limit, no
    usable branch, two branches equal modulo 2 pi: which copy survives is a tie)."""
    with np.errstate(invalid="ignore"):
        x_lo = (lo - _ANGLE_EPS - principal) / _TWO_PI
        x_hi = (hi + _ANGLE_EPS - principal) / _TWO_PI
        k_lo, k_hi = np.ceil(x_lo), np.floor(x_hi)
        exists = ~np.isnan(principal[..., 0])
        usable = exists & np.all(k_lo <= k_hi, axis=2)
        boundary = ((np.abs(x_lo - np.rint(x_lo)) < _BOUNDARY_MARGIN)
                    | (np.abs(x_hi - np.rint(x_hi)) < _BOUNDARY_MARGIN))
    ambiguous = np.any(exists[:, :, None] & boundary, axis=(1, 2))
    ambiguous |= ~np.any(usable, axis=1)
    first, second = np.triu_indices(8, 1)
    gap = np.abs(principal[:, first] - principal[:, second])  # angles in (-pi, pi]: gap <= 2 pi
    circular = np.minimum(gap, _TWO_PI - gap).max(axis=2)
    ambiguous |= np.any(usable[:, first] & usable[:, second] & (circular < _DUPLICATE_MARGIN), axis=1)
    return k_lo, k_hi, usable, ambiguous


def _shifted_branches(principal: np.ndarray, k_lo: np.ndarray, k_hi: np.ndarray, usable: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every 2 pi shift of every joint of every branch of M poses, clamped to the limits as
    :func:`_wrap_into_limits` does (M, S, 8, 6), with inf where a shift leaves them (M, S, 8,
    6) and where a branch is unusable (M, 8); the nearest configuration only picks among them."""
    turns = np.arange(k_lo[usable].min(), k_hi[usable].max() + 1.0) if usable.any() else np.zeros(1)
    turns = turns[:, None, None, None]  # (S, 1, 1, 1)
    shifted = np.minimum(np.maximum(principal[None] + turns * _TWO_PI, lo), hi)  # (S, M, 8, 6)
    off = np.where((turns >= k_lo) & (turns <= k_hi), 0.0, np.inf)
    return np.moveaxis(shifted, 0, 1), np.moveaxis(off, 0, 1), np.where(usable, 0.0, np.inf)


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


def _check_transform_batch(value: Any, name: str) -> np.ndarray:
    """``value`` as (N, 4, 4) finite float64 (a copy), or InputError; rigidity is not checked."""
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected (N, 4, 4) numbers") from None
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise InputError(f"{name}: expected shape (N, 4, 4), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{name}: matrices have non-finite entries")
    return m


def _clearly_rigid(m: np.ndarray) -> np.ndarray:
    """(N,) mask of (N, 4, 4) matrices that ``check_transform`` accepts with room to spare.

    The others may still pass; :meth:`DHRobot.check_reachable` decides (and words the error).
    """
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.all(np.isfinite(m), axis=(1, 2))
        last_row = np.abs(m[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1) <= 1e-10
        r = m[:, :3, :3]
        ortho_err = np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(np.where(np.isfinite(r), r, 0.0))
        tol = 0.5 * RIGID_TOLERANCE
        return finite & last_row & (ortho_err <= tol) & (np.abs(det - 1.0) <= tol)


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
