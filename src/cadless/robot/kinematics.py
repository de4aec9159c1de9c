"""Forward and closed-form inverse kinematics of 6-axis arms described by standard DH.

Frames
------
``base`` is the robot controller's base frame, which for a Universal Robots arm is the
standard-DH frame 0 (*not* ROS ``base_link``, which is rotated 180 degrees about z).
``flange`` is DH frame 6: the tool flange without any TCP offset (ROS ``tool0``).
Every transform is named ``a2b`` and maps coordinates in ``a`` to ``b``.

Standard DH (Denavit-Hartenberg, distal convention): the transform of link ``i`` is
``Rz(q_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)``.

Inverse kinematics
------------------
The well-known analytic solution for UR-type arms (Hawkins, "Analytic inverse kinematics
for the Universal Robots UR-5/UR-10 arms", 2013): up to 8 branches from shoulder
left/right x wrist up/down x elbow up/down, each joint then shifted by a multiple of
2 pi into its limits. It is written once, vectorised over poses (:meth:`DHRobot._candidates`);
a single pose is a batch of one, so :meth:`~DHRobot.inverse`, :meth:`~DHRobot.check_reachable`,
:meth:`~DHRobot.check_reachable_chain` and :meth:`~DHRobot.principal_solutions_batch`
cannot disagree. What does not depend on the reference joints (the branches, their
2 pi shift ranges, duplicates, singularity measures) is computed for all poses at once.
Along a chain the reference is the previous pose's answer; the choices are still made a
window of poses at a time, on a guess of their references that is then checked against
that rule, so the result is exactly the pose-by-pose one (:meth:`DHRobot._exact_prefix`).
Hand-written rather than a library: the IK bindings on PyPI
(ikfast's) solve one pose at a time, with neither the joint-limit shifts nor the
singularity reasons reported here.

The rules, stated once:

- a joint's 2 pi shift is the one nearest the reference within the limits; at equal
  distance the lower one (:func:`_nearest_shifts`); a shift up to 1e-9 rad beyond a limit
  counts as within and is put on the limit;
- two branches that agree modulo 2 pi (every joint within 1e-9 rad) are one solution: the
  lower branch index is kept (:meth:`DHRobot._candidates`);
- solutions are ordered by Euclidean joint distance to the reference, equal distances by
  branch index; at an exactly singular wrist (``|sin q5| < 1e-10``) q6 is free and set to
  the reference's q6;
- singularity (``|sin q5|``, ``|sin q3|``, the wrist point's distance from the
  base-shoulder plane) is a property of a branch and measured on it before any shift.

Adding a robot is one new :class:`DHRobot` entry in :data:`ROBOTS`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import RIGID_TOLERANCE, check_transform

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
#: Slack (radians) on joint limits and on duplicate-branch detection.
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
            Distinct solutions (two branches equal modulo 2 pi are one), nearest to
            ``joints_near_rad`` first; shape (0, 6) if the pose cannot be reached within
            the joint limits.

        Raises
        ------
        InputError
            If ``flange2base`` is not a rigid 4x4 transform, ``joints_near_rad`` is not 6
            finite numbers, or the robot does not have the UR geometry the closed form
            assumes.
        """
        target2base = check_transform(flange2base, "flange2base")
        near = self._near(joints_near_rad)
        self._check_ur_geometry()
        cands = self._candidates(target2base[None], near[5:6])
        if all_turns:
            branches = [_every_shift(cands.joints[0, b], cands.k_lo[0, b], cands.k_hi[0, b], cands.lo, cands.hi)
                        for b in range(8) if not math.isnan(cands.joints[0, b, 0])]
            sols = np.concatenate(branches) if branches else np.zeros((0, 6))
            dist = _distance(sols, near)
        else:
            sols = _nearest_shifts(cands.joints[0], cands.k_lo[0], cands.k_hi[0], near, cands.lo, cands.hi)
            sols = sols[~np.isnan(sols[:, 0])]
            dist = _distance(sols, near)
        return sols[np.argsort(dist, kind="stable")]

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
            solutions of :meth:`inverse` (nearest first) the first non-singular one is
            chosen; if all are singular the reason describes the nearest one.

        Raises
        ------
        InputError
            As :meth:`inverse`, or if a threshold is negative.
        """
        target2base = check_transform(flange2base, "flange2base")
        return self._chain(target2base[None], joints_near_rad, min_singularity, min_shoulder_m)[0]

    def check_reachable_chain(
        self,
        flange2base: Any,
        joints_start_rad: Any = None,
        min_singularity: float = DEFAULT_MIN_SINGULARITY,
        min_shoulder_m: float = DEFAULT_MIN_SHOULDER_M,
    ) -> list[Reachability]:
        """:meth:`check_reachable` along a sequence of poses, each nearest to the last solution.

        The results of the loop ``near = joints_start_rad; for each pose:
        r = check_reachable(pose, near); if r.ok: near = r.joints_rad`` (``check_reachable``
        is this method on one pose). The branches of all poses are solved at once, the
        choices a window at a time (:meth:`_exact_prefix`), exactly as pose by pose.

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
            If ``flange2base`` is not (N, 4, 4) numbers or one is not rigid (the first such
            pose, worded as :meth:`check_reachable` words it), ``joints_start_rad`` is not 6
            finite numbers, a threshold is negative, or the robot lacks the UR geometry.
        """
        poses = _check_poses(flange2base)
        return self._chain(poses, joints_start_rad, min_singularity, min_shoulder_m) if len(poses) else []

    def _chain(self, poses: np.ndarray, joints_start_rad: Any, min_singularity: float,
               min_shoulder_m: float) -> list[Reachability]:
        """:meth:`check_reachable_chain` of (N, 4, 4) rigid poses, N >= 1."""
        near = self._near(joints_start_rad)
        if not (min_singularity >= 0 and min_shoulder_m >= 0):
            raise InputError(
                f"check_reachable: thresholds must be >= 0, got min_singularity={min_singularity}, "
                f"min_shoulder_m={min_shoulder_m}"
            )
        self._check_ur_geometry()
        q6_free = float(near[5])
        cands = self._candidates(poses, np.full(len(poses), q6_free))
        regular = cands.regular(min_singularity, min_shoulder_m)
        results: list[Reachability] = []
        width = 8  # poses picked at once: doubles while the guesses hold, halves where one does not
        while len(results) < len(poses):
            i = len(results)
            if cands.free_q6[i] and near[5] != q6_free:  # a singular wrist: q6 follows the reference
                own = self._candidates(poses[i:i + 1], near[5:6])
                done = self._exact_prefix(own, own.regular(min_singularity, min_shoulder_m), 0, 1, poses[i:i + 1],
                                          near, min_singularity, min_shoulder_m)
            else:
                # Up to the next singular wrist after pose i, whose q6 depends on its reference.
                j = min(len(poses), i + width)
                free = np.flatnonzero(cands.free_q6[i + 1:j])
                j = i + 1 + int(free[0]) if len(free) else j
                done = self._exact_prefix(cands, regular, i, j, poses, near, min_singularity, min_shoulder_m)
                width = min(2 * width, 1024) if len(done) == j - i else max(1, width // 2)
            results += done
            reached = [r.joints_rad for r in done if r.ok]
            near = reached[-1] if reached else near
        return results

    def _exact_prefix(self, cands: _Candidates, regular: np.ndarray, i: int, j: int, poses: np.ndarray,
                      near: np.ndarray, min_singularity: float, min_shoulder_m: float) -> list[Reachability]:
        """The chain's results from pose ``i`` on, as many of ``i .. j - 1`` as one guess gives
        (at least one); ``regular`` (N, 8) marks the non-singular branches.

        Every pose's pick is solved nearest ``near`` (the guess: right for the first pose, and
        for the next ones while the path keeps its branch and 2 pi shifts), then again, each
        nearest the guess before it (the chain's rule). Up to the first pose whose two picks
        differ the guesses are the chain's answers exactly, and so is that pose's second pick
        (its reference was right); nothing is approximated.
        """
        joints, ok = self._picks(cands, regular, i, j, near[None])
        ref, m = np.broadcast_to(near, joints.shape), 1
        if j - i > 1:
            last = np.maximum.accumulate(np.where(ok, np.arange(j - i), -1))
            prev = np.concatenate([[-1], last[:-1]])  # the last reachable pose before each
            ref = np.where((prev >= 0)[:, None], joints[np.maximum(prev, 0)], near)
            guess, guess_ok = joints, ok
            joints, ok = self._picks(cands, regular, i, j, ref)
            same = (ok == guess_ok) & np.all((joints == guess) | ~ok[:, None], axis=1)
            m = j - i if same.all() else int(np.argmin(same)) + 1
        joints = joints[:m].copy()
        joints.setflags(write=False)  # each result's joints_rad is a read-only row of it
        return [Reachability(True, joints[k], "") if ok[k] else
                self._failure(cands, i + k, poses[i + k], ref[k], min_singularity, min_shoulder_m) for k in range(m)]

    def _picks(self, cands: _Candidates, regular: np.ndarray, i: int, j: int, ref: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """For poses ``i .. j - 1`` and their references (j - i or 1, 6): the non-singular
        solution nearest the reference (j - i, 6) and whether there is one (j - i,); equal
        distances go to the lower branch."""
        wrapped = _nearest_shifts(cands.joints[i:j], cands.k_lo[i:j], cands.k_hi[i:j], ref[:, None], cands.lo, cands.hi)
        allowed = np.where(regular[i:j], _distance(wrapped, ref[:, None]), math.inf)
        b = np.argmin(allowed, axis=1)  # the first minimum
        rows = np.arange(j - i)
        return wrapped[rows, b], allowed[rows, b] < math.inf

    def principal_solutions_batch(self, flange2base: Any, q6_free: Any = 0.0) -> np.ndarray:
        """The 8 analytic IK branches of many flange poses at once; joint limits not applied.

        The branches :meth:`inverse` starts from, in branch order (shoulder, then wrist,
        then elbow sign: index ``4 i_shoulder + 2 i_wrist + i_elbow``), every angle wrapped
        to (-pi, pi], before duplicates are removed.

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
        return self._branches(target2base, q6)[0]

    # ------------------------------------------------------------------ internals

    def _near(self, joints_near_rad: Any) -> np.ndarray:
        if joints_near_rad is None:
            return np.zeros(6)
        return _check_joints(joints_near_rad, "joints_near_rad", allow_batch=False)

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (6,), hi (6,)) joint limits, radians."""
        limits = np.asarray(self.joint_limits_rad, dtype=np.float64)
        return limits[:, 0], limits[:, 1]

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

    def _branches(self, target2base: np.ndarray, q6_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The closed form: (N, 4, 4) poses -> (N, 8, 6) branches, angles in (-pi, pi], NaN
        where a branch does not exist; and (N,) which poses have an exactly singular wrist
        branch, whose q6 is ``q6_free`` (N,)."""
        d1, _, _, d4, d5, d6 = (float(v) for v in self.d_m)
        a2, a3 = float(self.a_m[1]), float(self.a_m[2])
        n = len(target2base)
        rot, p = target2base[:, None, :3, :3], target2base[:, None, :3, 3]  # (N, 1, 3, 3), (N, 1, 3)
        # Wrist point (frame 5 origin) lies d6 behind the flange along the flange z axis.
        p05 = p[:, 0] - d6 * rot[:, 0, :, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            # q1: the wrist point must sit d4 off the arm plane: sin(q1 - phi) * r = d4.
            r = np.hypot(p05[:, 0], p05[:, 1])
            reach = ~((r < abs(d4) * (1.0 - _SOLVE_SLACK)) | (r == 0.0))
            phi = np.arctan2(p05[:, 1], p05[:, 0])
            offset = np.arcsin(np.clip(d4 / r, -1.0, 1.0))
            q1 = np.stack([phi + offset, phi + math.pi - offset], axis=1)  # (N, 2 shoulder)
            c1, s1 = np.cos(q1)[..., None], np.sin(q1)[..., None]
            # The flange in frame 1 = Rz(q1) Rx(pi/2), d1 up the base z axis: the rows of R16, p16.
            r16 = np.empty((n, 2, 3, 3))
            r16[..., 0, :] = c1 * rot[..., 0, :] + s1 * rot[..., 1, :]
            r16[..., 1, :] = rot[..., 2, :]
            r16[..., 2, :] = s1 * rot[..., 0, :] - c1 * rot[..., 1, :]
            p16 = np.empty((n, 2, 3))
            p16[..., 0] = c1[..., 0] * p[..., 0] + s1[..., 0] * p[..., 1]
            p16[..., 1] = p[..., 2] - d1
            p16[..., 2] = s1[..., 0] * p[..., 0] - c1[..., 0] * p[..., 1]
            # R16 = Rz(q2+q3+q4) @ Ry(-q5) @ Rz(q6); its last row is (s5 c6, -s5 s6, c5).
            s5_abs = np.hypot(r16[..., 2, 0], r16[..., 2, 1])  # (N, 2)
            free = s5_abs < _WRIST_SINGULAR_EPS
            wrist = np.array([1.0, -1.0])  # (N, 2 shoulder, 2 wrist) from here on
            q5 = np.arctan2(wrist * s5_abs[..., None], r16[..., 2, 2, None])
            q6 = np.where(free[..., None], q6_free[:, None, None],
                          np.arctan2(-wrist * r16[..., 2, 1, None], wrist * r16[..., 2, 0, None]))
            # Column 0 of R16 @ Rz(-q6) @ Ry(q5), whose rows 0 and 1 give q2 + q3 + q4.
            c6, s6 = np.cos(q6), np.sin(q6)
            c5, s5 = np.cos(q5), np.sin(q5)
            col = r16[..., :2, 0, None] * c6[..., None, :] - r16[..., :2, 1, None] * s6[..., None, :]
            rz234 = col * c5[..., None, :] - r16[..., :2, 2, None] * s5[..., None, :]  # (N, 2, 2 rows, 2)
            q234 = np.arctan2(rz234[..., 1, :], rz234[..., 0, :])
            # Frame 4 origin in frame 1: back from the wrist point along z4 = (s234, -c234, 0).
            p15 = p16 - d6 * r16[..., :, 2]
            x = p15[..., 0, None] - d5 * np.sin(q234)
            y = p15[..., 1, None] + d5 * np.cos(q234)
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            elbow_ok = reach[:, None, None] & (np.abs(c3) <= 1.0 + _SOLVE_SLACK)
            c3 = np.clip(c3, -1.0, 1.0)[..., None]  # (N, 2, 2, 1 elbow)
            s3 = np.array([1.0, -1.0]) * np.sqrt(1.0 - c3 * c3)
            q = np.empty((n, 2, 2, 2, 6))
            q[..., 0] = q1[:, :, None, None]
            q[..., 2] = np.arctan2(s3, c3)
            q[..., 1] = np.arctan2(y, x)[..., None] - np.arctan2(a3 * s3, a2 + a3 * c3)
            q[..., 3] = q234[..., None] - q[..., 1] - q[..., 2]
            q[..., 4] = q5[..., None]
            q[..., 5] = q6[..., None]
            q = _wrap_pi(q)
        q[~elbow_ok] = np.nan
        return q.reshape(n, 8, 6), np.any(free & reach[:, None], axis=1)

    def _candidates(self, target2base: np.ndarray, q6_free: np.ndarray) -> _Candidates:
        """The branches of (N, 4, 4) poses with all that does not depend on the reference joints.

        A branch is dropped (NaN) when a joint has no 2 pi shift within the limits, or when
        it equals an earlier usable branch modulo 2 pi (every joint within 1e-9 rad: the
        two solutions coincide, as both wrist branches at ``sin q5 = 0`` or both elbow
        branches at ``sin q3 = 0`` do); the lower branch index is kept.
        """
        joints, free_q6 = self._branches(target2base, q6_free)
        lo, hi = self._limits()
        with np.errstate(invalid="ignore"):
            k_lo = np.ceil((lo - _ANGLE_EPS - joints) / _TWO_PI)
            k_hi = np.floor((hi + _ANGLE_EPS - joints) / _TWO_PI)
            exists = ~np.isnan(joints[..., 0])  # (N, 8)
            usable = exists & np.all(k_lo <= k_hi, axis=2)
            gap = np.abs(joints[:, _FIRST] - joints[:, _SECOND])  # (N, 28 pairs, 6), angles in (-pi, pi]: gap <= 2 pi
            same = np.all(np.minimum(gap, _TWO_PI - gap) <= _ANGLE_EPS, axis=2) & usable[:, _FIRST]
        duplicate = same.astype(np.int8) @ _SECOND_OF_PAIR > 0  # (N, 8): equal to an earlier usable branch
        joints = np.where((usable & ~duplicate)[..., None], joints, np.nan)
        a2, a3, d5 = float(self.a_m[1]), float(self.a_m[2]), float(self.d_m[4])
        q2, q3, q4 = joints[..., 1], joints[..., 2], joints[..., 3]
        # The Jacobian determinant is a2 a3 s3 s5 (a2 c2 + a3 c23 + d5 s234): the last factor is
        # the wrist point's distance from the plane of the base and shoulder axes.
        shoulder = np.abs(a2 * np.cos(q2) + a3 * np.cos(q2 + q3) + d5 * np.sin(q2 + q3 + q4))
        return _Candidates(joints, lo, hi, k_lo, k_hi, exists.any(axis=1), free_q6, np.abs(np.sin(joints[..., 4])),
                           np.abs(np.sin(q3)), shoulder, np.cos(q3) > 0)

    def _failure(self, cands: _Candidates, i: int, pose: np.ndarray, near: np.ndarray, min_singularity: float,
                 min_shoulder_m: float) -> Reachability:
        """Why pose ``i`` of ``cands`` has no non-singular solution: the singularity of the
        solution nearest ``near``, or why there is none."""
        wrapped = _nearest_shifts(cands.joints[i], cands.k_lo[i], cands.k_hi[i], near, cands.lo, cands.hi)
        dist = _distance(wrapped, near)
        if np.all(np.isnan(dist)):
            return Reachability(False, None, self._explain_unreachable(pose, bool(cands.exists[i])))
        b = int(np.nanargmin(dist))
        s5, s3, shoulder = float(cands.sin5[i, b]), float(cands.sin3[i, b]), float(cands.shoulder[i, b])
        if s5 < min_singularity:
            return Reachability(False, None, f"wrist singularity (|sin q5| = {s5:.3f})")
        if s3 < min_singularity:
            kind = "stretched" if cands.stretched[i, b] else "folded"
            return Reachability(False, None, f"elbow fully {kind} (|sin q3| = {s3:.3f})")
        return Reachability(False, None, f"shoulder singularity (wrist point {shoulder:.3f} m from the "
                                         "base-shoulder plane)")

    def _explain_unreachable(self, target2base: np.ndarray, any_branch: bool) -> str:
        """Why a pose has no solution; ``any_branch``: a branch exists, joint limits aside."""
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
        if any_branch:
            return "no IK solution within joint limits"
        return "target outside the arm's workspace for this orientation (elbow cannot reach the wrist point)"


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
#: The 28 pairs of branches (first < second), and which branch is the second of each (28, 8).
_FIRST, _SECOND = np.triu_indices(8, 1)
_SECOND_OF_PAIR = (_SECOND[:, None] == np.arange(8)).astype(np.int8)


@dataclass(frozen=True, eq=False)
class _Candidates:
    """The IK branches of N poses, and what about them does not depend on the reference.

    Attributes
    ----------
    joints : (N, 8, 6) float64, radians in (-pi, pi]
        Branch solutions; NaN where a branch does not exist, has a joint that no 2 pi
        shift brings within the limits, or duplicates an earlier branch.
    lo, hi : (6,) float64, radians
        The robot's joint limits.
    k_lo, k_hi : (N, 8, 6) float64
        The lowest and highest multiple of 2 pi that keep each joint within its limits.
    exists : (N,) bool
        Some branch exists, joint limits aside (for the reason when none is usable).
    free_q6 : (N,) bool
        A branch has an exactly singular wrist: its q6 is the ``q6_free`` it was solved with.
    sin5, sin3, shoulder : (N, 8) float64
        ``|sin q5|``, ``|sin q3|`` and the wrist point's distance (metres) from the
        base-shoulder plane: the factors of the Jacobian determinant that can vanish.
    stretched : (N, 8) bool
        ``cos q3 > 0`` (an elbow singularity is stretched, else folded).
    """

    joints: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    k_lo: np.ndarray
    k_hi: np.ndarray
    exists: np.ndarray
    free_q6: np.ndarray
    sin5: np.ndarray
    sin3: np.ndarray
    shoulder: np.ndarray
    stretched: np.ndarray

    def regular(self, min_singularity: float, min_shoulder_m: float) -> np.ndarray:
        """(N, 8) bool: the branch exists and is away from every singularity."""
        with np.errstate(invalid="ignore"):
            return (self.sin5 >= min_singularity) & (self.sin3 >= min_singularity) & (self.shoulder >= min_shoulder_m)


def _nearest_shifts(q: np.ndarray, k_lo: np.ndarray, k_hi: np.ndarray, near: np.ndarray,
                    lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Each joint of ``q`` (..., 6) shifted by the multiple of 2 pi within ``k_lo .. k_hi``
    that brings it nearest to ``near`` (6,), clamped to the limits ``lo``, ``hi`` (6,).

    The tie rule: of two shifts at equal distance, the lower one. The nearest shift is
    ``floor(x)`` or ``floor(x) + 1`` with ``x = (near - q) / 2 pi`` (the distance is convex
    in the shift), each clipped to the allowed range. NaN in, NaN out.
    """
    below = np.floor((near - q) / _TWO_PI)
    above = np.minimum(np.maximum(below + 1.0, k_lo), k_hi)  # np.clip costs more than these two
    below = np.minimum(np.maximum(below, k_lo), k_hi)
    at_below = np.minimum(np.maximum(q + below * _TWO_PI, lo), hi)
    at_above = np.minimum(np.maximum(q + above * _TWO_PI, lo), hi)
    return np.where(np.abs(at_above - near) < np.abs(at_below - near), at_above, at_below)


def _every_shift(q: np.ndarray, k_lo: np.ndarray, k_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(M, 6): every combination of each joint's 2 pi shifts within the limits (the last joint
    varies fastest)."""
    options = [np.clip(q[j] + np.arange(k_lo[j], k_hi[j] + 1.0) * _TWO_PI, lo[j], hi[j]) for j in range(6)]
    return np.array(list(itertools.product(*options)), dtype=np.float64).reshape(-1, 6)


def _distance(joints: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Euclidean joint-space distance (...,) of ``joints`` (..., 6) to ``near`` (6,)."""
    delta = joints - near
    return np.sqrt(np.add.reduce(delta * delta, axis=-1))


def _check_poses(value: Any) -> np.ndarray:
    """``value`` as (N, 4, 4) rigid float64 transforms (a copy), or the InputError of
    ``check_transform`` for the first pose that is not rigid."""
    try:
        poses = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("flange2base: expected (N, 4, 4) numbers") from None
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InputError(f"flange2base: expected shape (N, 4, 4), got {poses.shape}")
    # check_transform's test (np.allclose's formula on the last row), for all poses at once;
    # check_transform words the error of a pose that fails it.
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.all(np.isfinite(poses), axis=(1, 2))
        r = np.where(finite[:, None, None], poses[:, :3, :3], np.eye(3))
        ortho_err = np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max(axis=(1, 2))
        rigid = (finite & np.all(np.abs(poses[:, 3] - _LAST_ROW) <= 1e-9 + 1e-5 * _LAST_ROW, axis=1)
                 & (ortho_err <= RIGID_TOLERANCE) & (np.abs(np.linalg.det(r) - 1.0) <= RIGID_TOLERANCE))
    for i in np.flatnonzero(~rigid):
        check_transform(poses[i], "flange2base")
    return poses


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


def _wrap_pi(q: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return math.pi - np.mod(math.pi - q, _TWO_PI)


def _clean(x: np.ndarray) -> np.ndarray:
    """Snap cos/sin round-off (|x| < 1e-15, e.g. cos(pi/2)) to exact zero."""
    return np.where(np.abs(x) < 1e-15, 0.0, x)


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
