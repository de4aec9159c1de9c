"""Forward and inverse kinematics of the UR5e: known poses, and properties (hypothesis) of the
inverse against the forward kinematics, near singularities included.

The property tests run a fixed, derandomized set of examples (as tests/test_fuzz_readers.py);
``CADLESS_FUZZ_EXAMPLES=N`` explores N new random ones.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cadless.errors import InputError
from cadless.geometry import make_transform
from cadless.robot.kinematics import ROBOTS, UR5E, DHRobot, Reachability, get_robot

D1, D4, D5, D6 = 0.1625, 0.1333, 0.0997, 0.0996
A2, A3 = -0.425, -0.3922

_EXPLORE = int(os.environ.get("CADLESS_FUZZ_EXAMPLES", "0"))
PROPERTY = settings(max_examples=_EXPLORE or 150, derandomize=not _EXPLORE, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
#: A cell's safety configuration narrows some joints (the elbow to +-pi is common).
NARROW = dataclasses.replace(UR5E, joint_limits_rad=((-np.pi, np.pi), (-np.pi, 0.0), (-np.pi, np.pi), (-4.0, 1.0),
                                                     (-2 * np.pi, 2 * np.pi), (-0.5, 9.0)))


def _angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Largest per-joint difference modulo 2 pi, radians; broadcasts over leading axes."""
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi).max(axis=-1)


def _rotation_error_rad(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Rotation angle between r_a and r_b from the skew part (exact near 0, unlike arccos)."""
    m = r_a.T @ r_b
    return float(np.linalg.norm([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0)


def _random_joints(rng: np.random.Generator, n: int) -> np.ndarray:
    lo, hi = np.array(UR5E.joint_limits_rad).T
    return rng.uniform(lo, hi, size=(n, 6))


# ---------------------------------------------------------------- forward


def test_forward_at_zero_matches_dh_table():
    flange2base = UR5E.forward(np.zeros(6))
    assert flange2base.shape == (4, 4)
    np.testing.assert_allclose(flange2base[:3, 3], [A2 + A3, -(D4 + D6), D1 - D5], atol=1e-12)
    np.testing.assert_allclose(flange2base[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)
    # Flange z points along base -y, flange y along base +z at the zero pose.
    np.testing.assert_allclose(flange2base[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_forward_known_pose_elbow_up():
    # Shoulder lifted by -pi/2: upper arm and forearm point straight up.
    q = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    flange2base = UR5E.forward(q)
    np.testing.assert_allclose(flange2base[:3, 3], [0.0, -(D4 + D6), D1 - A2 - A3 + D5], atol=1e-12)


def test_forward_batch_matches_single():
    q = _random_joints(np.random.default_rng(1), 20)
    batch = UR5E.forward(q)
    assert batch.shape == (20, 4, 4)
    for qi, ti in zip(q, batch):
        np.testing.assert_allclose(ti, UR5E.forward(qi), atol=1e-15)


def test_link_frames_chain_ends_at_flange():
    q = _random_joints(np.random.default_rng(2), 1)[0]
    frames = UR5E.link_frames(q)
    assert frames.shape == (7, 4, 4)
    np.testing.assert_array_equal(frames[0], np.eye(4))
    np.testing.assert_allclose(frames[6], UR5E.forward(q), atol=1e-15)
    # Frame 1 origin is the shoulder, d1 above the base on the base z axis.
    np.testing.assert_allclose(frames[1][:3, 3], [0.0, 0.0, D1], atol=1e-15)
    assert UR5E.link_frames(np.zeros((3, 6))).shape == (3, 7, 4, 4)


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((2, 7)), [0, 0, 0, 0, 0, np.nan], "abc"])
def test_forward_rejects_bad_joints(bad):
    with pytest.raises(InputError):
        UR5E.forward(bad)


# ---------------------------------------------------------------- inverse


def test_inverse_sorted_by_distance_to_reference():
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.2])
    sols = UR5E.inverse(UR5E.forward(q), joints_near_rad=q)
    assert len(sols) == 8
    dist = np.linalg.norm(sols - q, axis=1)
    assert np.all(np.diff(dist) >= 0)
    np.testing.assert_allclose(sols[0], q, atol=1e-9)


def test_inverse_at_zero_pose_handles_wrist_and_elbow_singularity():
    # q = 0 is stretched (q3 = 0) and wrist singular (q5 = 0): q6 follows the reference.
    sols = UR5E.inverse(UR5E.forward(np.zeros(6)))
    assert np.abs(sols[0]).max() < 1e-7
    q_ref = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    sols = UR5E.inverse(UR5E.forward(np.zeros(6)), joints_near_rad=q_ref)
    np.testing.assert_allclose(UR5E.forward(sols[0]), UR5E.forward(np.zeros(6)), atol=1e-9)
    assert sols[0][5] == pytest.approx(1.0)


def test_inverse_only_returns_solutions_within_limits():
    elbow_limited = dataclasses.replace(UR5E, joint_limits_rad=((-2 * np.pi, 2 * np.pi),) * 2
                                        + ((0.0, np.pi),) + ((-2 * np.pi, 2 * np.pi),) * 3)
    q = np.array([0.5, -1.0, 1.2, -1.5, 1.3, 0.4])
    flange2base = UR5E.forward(q)
    full = UR5E.inverse(flange2base)
    limited = elbow_limited.inverse(flange2base)
    assert 0 < len(limited) < len(full)
    assert np.all(limited[:, 2] >= 0.0) and np.all(limited[:, 2] <= np.pi)
    assert _angle_error(limited, q).min() < 1e-9


def test_inverse_all_turns_lists_every_shift():
    q = np.array([0.5, -1.0, 1.2, -1.5, 1.3, 0.4])
    flange2base = UR5E.forward(q)
    branches = UR5E.inverse(flange2base)
    sols = UR5E.inverse(flange2base, all_turns=True)
    # No angle sits exactly on +-pi here, so each joint has 2 representatives in +-2 pi.
    assert len(sols) == len(branches) * 2**6
    assert len(np.unique(np.round(sols, 9), axis=0)) == len(sols)
    assert np.abs(UR5E.forward(sols)[:, :3, 3] - flange2base[:3, 3]).max() < 1e-9
    assert np.abs(sols - q).max(axis=1).min() < 1e-9


def test_inverse_unreachable_is_empty():
    far = make_transform(translation=(1.2, 0.0, D1))
    assert UR5E.inverse(far).shape == (0, 6)


def test_inverse_rejects_non_rigid_transform():
    with pytest.raises(InputError, match="flange2base"):
        UR5E.inverse(np.diag([2.0, 1.0, 1.0, 1.0]))


# ---------------------------------------------------------------- inverse against forward (properties)


def _conditioning(q: np.ndarray) -> tuple[float, float]:
    """The two smallest factors of the Jacobian determinant ``a2 a3 s3 s5 (a2 c2 + a3 c23 +
    d5 s234)`` that can vanish: ``|sin q5|``, ``|sin q3|`` and the wrist point's distance
    (metres) from the base-shoulder plane."""
    shoulder = A2 * math.cos(q[1]) + A3 * math.cos(q[1] + q[2]) + D5 * math.sin(q[1] + q[2] + q[3])
    f1, f2, _ = sorted([abs(math.sin(q[4])), abs(math.sin(q[2])), abs(shoulder)])
    return f1, f2


def _joint_tolerance(q: np.ndarray) -> float:
    """How well the closed form can recover the joints of ``q``, radians: 1e-9 when well
    conditioned; near a singularity round-off (1e-16 relative) grows as 1 / the vanishing
    factor (measured: 1e-4 rad at |sin q5| = 1e-10, 1e-6 rad at |sin q3| = 1e-12)."""
    return 1e-9 + 1e-13 / max(_conditioning(q)[0], 1e-300)


def _recoverable(robot: DHRobot, q: np.ndarray, tol: float) -> bool:
    """Whether the closed form must find ``q`` to ``tol``: ``q`` more than ``tol`` inside the
    limits (nearer, round-off decides on which side of a limit the solution falls, and one
    outside is dropped)."""
    lo, hi = np.array(robot.joint_limits_rad).T
    return bool(np.all(q - lo > tol) and np.all(hi - q > tol))


@st.composite
def _configurations(draw):
    """(robot, joints within its limits): regular, or 1e-12 .. 1e-2 from a singularity of the
    wrist (q5 at a multiple of pi), the elbow (q3 likewise) or the shoulder (the wrist point
    that far from the base-shoulder plane).

    One singularity at a time: near two at once (the zero pose: a stretched elbow and a
    singular wrist) the wrist's round-off (1e-16 / |sin q5| in q6, hence in q2 + q3 + q4)
    can put the wrist point past the stretched elbow's reach (beyond the 1e-10 slack) and
    lose the branch; ``test_inverse_at_zero_pose_handles_wrist_and_elbow_singularity``
    covers that pose."""
    robot = draw(st.sampled_from([UR5E, NARROW]))
    lo, hi = np.array(robot.joint_limits_rad).T
    q = np.array([draw(st.floats(float(a), float(b))) for a, b in zip(lo, hi)])
    family = draw(st.sampled_from(["regular", "wrist", "elbow", "shoulder"]))
    small = draw(st.sampled_from([-1.0, 1.0])) * 10.0 ** draw(st.floats(-12.0, -2.0))
    if family in ("wrist", "elbow"):
        q[4 if family == "wrist" else 2] = draw(st.sampled_from([-2, -1, 0, 1, 2])) * np.pi + small
    elif family == "shoulder":
        # a2 c2 + a3 c23 = 0 puts the elbow-wrist chain over the shoulder; s234 = sin(small)
        # then leaves the wrist point d5 |sin(small)| from the plane.
        ratio = -A2 * math.cos(q[1]) / A3
        assume(abs(ratio) <= 1.0)
        q[2] = draw(st.sampled_from([-1.0, 1.0])) * math.acos(ratio) - q[1]
        q[3] = -q[1] - q[2] + draw(st.sampled_from([0.0, np.pi])) + small
        q[2:4] = np.pi - np.mod(np.pi - q[2:4], 2 * np.pi)  # the same pose, joints in (-pi, pi]
    assume(np.all(q >= lo) and np.all(q <= hi) and _conditioning(q)[1] >= 1e-2)
    return robot, q


def _assert_reach_the_pose(robot: DHRobot, sols: np.ndarray, flange2base: np.ndarray) -> None:
    """Every solution lies within the limits and reproduces the pose to 1e-9 m and 1e-9 rad.

    A joint up to 1e-9 rad beyond a limit is put on the limit (the solver's slack), which moves
    the flange by up to 1e-9 rad (and 1e-9 m, at the arm's reach of 1 m): 1e-9 more for each
    joint exactly on a limit."""
    lo, hi = np.array(robot.joint_limits_rad).T
    assert np.all(sols >= lo) and np.all(sols <= hi)
    on_limit = np.sum((sols == lo) | (sols == hi), axis=1)
    for t, clamped in zip(robot.forward(sols), on_limit):
        assert np.abs(t[:3, 3] - flange2base[:3, 3]).max() <= 1e-9 * (1 + clamped)
        assert _rotation_error_rad(t[:3, :3], flange2base[:3, :3]) <= 1e-9 * (1 + clamped)


def _nearest_shift(q: np.ndarray, near: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Each joint of ``q`` moved by the multiple of 2 pi nearest ``near`` within the limits; and
    which joints have a second shift within ``tol`` of that distance (a tie up to round-off)."""
    out, tie = np.empty(6), np.zeros(6, bool)
    for j in range(6):
        values = q[j] + 2 * np.pi * np.arange(-3, 4)
        values = values[(values >= lo[j] - 1e-9) & (values <= hi[j] + 1e-9)]
        dist = np.sort(np.abs(values - near[j]))
        out[j] = values[np.argmin(np.abs(values - near[j]))]
        tie[j] = len(dist) > 1 and dist[1] - dist[0] < 2 * tol
    return out, tie


@PROPERTY
@given(_configurations())
def test_inverse_contains_the_original_and_reproduces_the_pose(case):
    robot, q = case
    flange2base = robot.forward(q)
    sols = robot.inverse(flange2base, joints_near_rad=q)
    assert len(sols) <= 8
    _assert_reach_the_pose(robot, sols, flange2base)
    tol = _joint_tolerance(q)
    if _recoverable(robot, q, tol):  # nearest first: the original itself
        assert len(sols) and np.abs(sols[0] - q).max() <= tol
    # Duplicates removed: no two solutions are the same configuration modulo 2 pi.
    pairs = _angle_error(sols[:, None], sols[None])[np.triu_indices(len(sols), 1)]
    assert np.all(pairs > 1e-9)


@PROPERTY
@given(_configurations(), st.data())
def test_inverse_near_another_reference_shifts_each_joint_nearest_it(case, data):
    robot, q = case
    lo, hi = np.array(robot.joint_limits_rad).T
    ref = np.array([data.draw(st.floats(float(a), float(b))) for a, b in zip(lo, hi)])
    flange2base = robot.forward(q)
    sols = robot.inverse(flange2base, joints_near_rad=ref)
    _assert_reach_the_pose(robot, sols, flange2base)
    dist = np.linalg.norm(sols - ref, axis=1)
    assert np.all(np.diff(dist) >= -1e-12)
    if abs(math.sin(q[4])) < 1e-9:
        # At a singular wrist (|sin q5| < 1e-10) q6 is free: it follows the reference. (Between
        # 1e-10 and 1e-9 q6 is solved, to 1e-16 / |sin q5| at best: nothing to compare; a q5
        # on its limit may have been put there from up to 1e-9 rad beyond it.)
        free = (np.abs(np.sin(sols[:, 4])) < 0.5e-10) & (sols[:, 4] != lo[4]) & (sols[:, 4] != hi[4])
        np.testing.assert_allclose(sols[free, 5], ref[5], atol=1e-12)
        return
    tol = _joint_tolerance(q)
    expected, tie = _nearest_shift(q, ref, lo, hi, tol)
    if not _recoverable(robot, expected, tol):
        return
    err = np.where(tie, _angle_error(sols[:, :, None], expected[None, :, None]), np.abs(sols - expected))
    assert err.max(axis=1).min() <= tol


@PROPERTY
@given(_configurations())
def test_inverse_all_turns_contains_the_original(case):
    robot, q = case
    flange2base = robot.forward(q)
    # The original is the reference, for its q6 where the wrist is singular and q6 is free.
    sols = robot.inverse(flange2base, joints_near_rad=q, all_turns=True)
    _assert_reach_the_pose(robot, sols, flange2base)
    assert len(sols) >= len(robot.inverse(flange2base, joints_near_rad=q))
    tol = _joint_tolerance(q)
    if _recoverable(robot, q, tol):
        assert np.abs(sols - q).max(axis=1).min() <= tol


# ---------------------------------------------------------------- reachability


def test_reachable_pose_returns_nearest_solution():
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.2])
    result = UR5E.check_reachable(UR5E.forward(q), joints_near_rad=q + 0.01)
    assert isinstance(result, Reachability)
    assert result.ok and result.reason == ""
    np.testing.assert_allclose(result.joints_rad, q, atol=1e-9)


def test_out_of_reach_pose_names_reach():
    far = make_transform(translation=(1.2, 0.0, D1))
    result = UR5E.check_reachable(far)
    assert not result.ok and result.joints_rad is None
    assert "reach" in result.reason
    assert "1.20 m" in result.reason and "0.85 m" in result.reason


def _shoulder_limited(q1: float) -> DHRobot:
    """UR5e with joint 1 held near q1, so the other shoulder branch is out of limits."""
    return dataclasses.replace(UR5E, joint_limits_rad=((q1 - 0.5, q1 + 0.5),) + UR5E.joint_limits_rad[1:])


def test_wrist_singular_pose_is_flagged():
    q = np.array([0.3, -1.2, 1.4, -1.7, 0.003, 0.2])
    robot = _shoulder_limited(q[0])
    result = robot.check_reachable(UR5E.forward(q), joints_near_rad=q)
    assert not result.ok and result.joints_rad is None
    assert result.reason == "wrist singularity (|sin q5| = 0.003)"
    assert robot.check_reachable(UR5E.forward(q), joints_near_rad=q, min_singularity=0.0).ok


def test_stretched_elbow_is_flagged():
    q = np.array([0.3, -1.2, 0.01, -1.7, -1.5, 0.2])
    result = _shoulder_limited(q[0]).check_reachable(UR5E.forward(q), joints_near_rad=q)
    assert not result.ok
    assert result.reason == "elbow fully stretched (|sin q3| = 0.010)"


def test_singular_nearest_solution_falls_back_to_regular_branch():
    # With full limits the other shoulder branch reaches the same pose away from the
    # singularity; check_reachable returns it rather than failing.
    q = np.array([0.3, -1.2, 0.01, -1.7, -1.5, 0.2])
    flange2base = UR5E.forward(q)
    result = UR5E.check_reachable(flange2base, joints_near_rad=q)
    assert result.ok
    assert abs(math.sin(result.joints_rad[2])) >= 0.05 and abs(math.sin(result.joints_rad[4])) >= 0.05
    np.testing.assert_allclose(UR5E.forward(result.joints_rad), flange2base, atol=1e-9)


def test_shoulder_singularity_is_flagged():
    # a2 c2 + a3 c23 + d5 s234 = 0 puts the wrist point in the base-shoulder plane:
    # pick q2, then q3 with a2 c2 + a3 c23 = 0, then q4 with s234 = 0.
    q2 = -1.0
    q3 = -math.acos(-A2 * math.cos(q2) / A3) - q2
    q = np.array([0.4, q2, q3, -q2 - q3, 1.0, 0.0])
    result = UR5E.check_reachable(UR5E.forward(q), joints_near_rad=q)
    assert not result.ok
    assert result.reason == "shoulder singularity (wrist point 0.000 m from the base-shoulder plane)"
    assert UR5E.check_reachable(UR5E.forward(q), joints_near_rad=q, min_shoulder_m=0.0).ok


def test_pose_reachable_only_outside_limits():
    limited = dataclasses.replace(UR5E, joint_limits_rad=((-0.1, 0.1),) + ((-2 * np.pi, 2 * np.pi),) * 5)
    flange2base = UR5E.forward(np.array([2.0, -1.2, 1.4, -1.7, -1.5, 0.2]))
    result = limited.check_reachable(flange2base)
    assert not result.ok and result.reason == "no IK solution within joint limits"


def test_pose_inside_shoulder_cylinder_is_explained():
    # Wrist point on the base axis: closer than the shoulder offset d4 allows.
    flange2base = make_transform(translation=(0.0, 0.0, 0.5 + D6))
    result = UR5E.check_reachable(flange2base)
    assert not result.ok and "shoulder offset" in result.reason


def test_result_joints_are_read_only():
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.2])
    result = UR5E.check_reachable(UR5E.forward(q))
    with pytest.raises(ValueError):
        result.joints_rad[0] = 1.0


# ---------------------------------------------------------------- registry


def test_registry():
    assert get_robot("UR5e") is UR5E
    assert ROBOTS == {"UR5e": UR5E}
    with pytest.raises(KeyError, match=r"unknown robot model 'UR10'; known: UR5e"):
        get_robot("UR10")


def test_dh_robot_validates_parameters():
    with pytest.raises(InputError, match="d_m"):
        dataclasses.replace(UR5E, d_m=(0.1, 0.2))
    with pytest.raises(InputError, match="joint_limits_rad"):
        dataclasses.replace(UR5E, joint_limits_rad=((1.0, -1.0),) * 6)


def test_inverse_needs_ur_geometry():
    other = DHRobot("other", UR5E.d_m, (0.1,) + UR5E.a_m[1:], UR5E.alpha_rad, UR5E.joint_limits_rad, 1.0)
    other.forward(np.zeros(6))  # forward works for any DH table
    with pytest.raises(InputError, match="UR geometry"):
        other.inverse(np.eye(4))


# ---------------------------------------------------------------- many poses at once


def _special_joints() -> np.ndarray:
    """Configurations at or near every decision of the closed form and of check_reachable."""
    base = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.2])
    rows = []
    for q5 in (0.0, 1e-13, 1e-11, 1e-9, 1e-6, 1e-4, 0.003, 0.05 - 1e-12, 0.05, 0.05 + 1e-12, np.pi, np.pi - 1e-12):
        rows.append(base * [1, 1, 1, 1, 0, 1] + [0, 0, 0, 0, q5, 0])  # wrist (near) singular
    for q3 in (0.0, 1e-12, 1e-7, 0.01, np.pi, np.pi - 1e-9):
        rows.append(base * [1, 1, 0, 1, 1, 1] + [0, 0, q3, 0, 0, 0])  # elbow stretched / folded
    q2 = -1.0
    q3 = -math.acos(-A2 * math.cos(q2) / A3) - q2
    rows.append([0.4, q2, q3, -q2 - q3, 1.0, 0.0])                   # shoulder singular
    rows.append([0.4, q2, q3 + 0.02, -q2 - q3, 1.0, 0.0])            # ... and just off it
    rows += [np.zeros(6), [0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0], [np.pi, 0, 0, 0, 0, np.pi]]
    rows.append([-1e-9, 1e-9, -0.5, 1.0, -1.0, 2 * np.pi])           # at the +-2 pi limit boundaries
    return np.array(rows, dtype=float)


def _pose_sequence(rng: np.random.Generator) -> np.ndarray:
    """Flange poses: a smooth random walk, random jumps, special and unreachable poses, mixed."""
    walk = np.cumsum(rng.normal(scale=0.02, size=(80, 6)), axis=0) + [0.3, -1.2, 1.4, -1.7, -1.5, 0.2]
    poses = list(UR5E.forward(np.vstack([walk, _random_joints(rng, 60), _special_joints()])))
    poses.append(make_transform(translation=(1.2, 0.0, D1)))                     # beyond reach
    poses.append(make_transform(translation=(0.0, 0.0, 0.5 + D6)))               # inside shoulder offset
    poses.append(make_transform(translation=(0.0, 0.0, D1 + 0.84)))              # elbow cannot reach
    poses.append(make_transform(translation=(0.0, D4 - 1e-12, 0.3 + D6)))        # at the offset itself
    poses = np.array(poses)
    mixed = poses[rng.permutation(len(poses))]
    return np.concatenate([poses, mixed, poses[:80][::-1]])


def _reference_chain(robot, poses, start, **kw):
    out, near = [], start
    for pose in poses:
        r = robot.check_reachable(pose, near, **kw)
        out.append(r)
        if r.ok:
            near = r.joints_rad
    return out


def _assert_same_results(got, expected):
    assert len(got) == len(expected)
    for i, (g, e) in enumerate(zip(got, expected)):
        assert (g.ok, g.reason) == (e.ok, e.reason), i
        if e.ok:
            assert np.abs(g.joints_rad - e.joints_rad).max() <= 1e-12, i
            assert not g.joints_rad.flags.writeable
        else:
            assert g.joints_rad is None


def test_principal_solutions_batch_reaches_every_pose():
    rng = np.random.default_rng(11)
    joints = np.vstack([_random_joints(rng, 300), _special_joints()])
    unreachable = [make_transform(translation=t) for t in ((1.2, 0.0, D1), (0.0, 0.0, 0.5 + D6), (0.0, 0.0, D1 + 0.84))]
    poses = np.concatenate([UR5E.forward(joints), _pose_sequence(rng)[-90:], unreachable])
    batch = UR5E.principal_solutions_batch(poses, rng.uniform(-np.pi, np.pi, len(poses)))
    assert batch.shape == (len(poses), 8, 6)
    ok = ~np.isnan(batch[..., 0])
    assert np.all(np.isnan(batch) == ~ok[..., None])  # a branch is all NaN or none
    assert np.all(batch[ok] > -np.pi) and np.all(batch[ok] <= np.pi)
    assert not ok[-3:].any()  # beyond reach, inside the shoulder offset, elbow too short
    reached = UR5E.forward(batch[ok])
    np.testing.assert_allclose(reached, np.broadcast_to(poses[:, None], batch.shape[:2] + (4, 4))[ok], atol=1e-9)
    # Each configuration is one of the branches of its pose, modulo 2 pi.
    assert np.nanmin(_angle_error(batch[:300], joints[:300, None]), axis=1).max() < 1e-9


def test_principal_solutions_batch_uses_q6_free_at_the_wrist_singularity():
    pose = UR5E.forward(np.array([0.3, -1.2, 1.4, -1.7, 0.0, 0.2]))
    batch = UR5E.principal_solutions_batch(np.stack([pose, pose]), [0.7, -2.0])
    # The shoulder branch of the pose (q1 = 0.3) has sin q5 = 0 and takes the given q6; the
    # other one is regular and does not depend on it.
    free = np.abs(batch[0, :, 0] - 0.3) < 1e-9
    assert free.sum() >= 2 and not free.all()
    np.testing.assert_allclose(batch[0, free, 5], 0.7, atol=1e-15)
    np.testing.assert_allclose(batch[1, free, 5], -2.0, atol=1e-15)
    np.testing.assert_array_equal(batch[0, ~free], batch[1, ~free])
    np.testing.assert_allclose(UR5E.forward(batch.reshape(-1, 6)), np.broadcast_to(pose, (16, 4, 4)), atol=1e-9)
    with pytest.raises(InputError, match="flange2base"):
        UR5E.principal_solutions_batch(np.eye(4))
    with pytest.raises(InputError, match="q6_free"):
        UR5E.principal_solutions_batch(np.stack([pose, pose]), [0.0, 1.0, 2.0])


def test_reachable_chain_is_the_loop_of_check_reachable():
    # check_reachable is the chain of one pose, and the chain's windows of guessed references
    # are checked against the loop's rule: the two agree. Along paths with special (singular
    # wrist: q6 follows the last answer) and unreachable poses, and a smooth path whose wrist
    # and base wind through several turns (each 2 pi shift change breaks a window's guess).
    start = np.array([np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.normal(scale=0.01, size=(600, 6)), axis=0) + [0.3, -1.2, 1.4, -1.7, -1.5, 0.2]
    walk[:, 0] += np.linspace(0.0, 3 * np.pi, 600)
    walk[:, 5] -= np.linspace(0.0, 4 * np.pi, 600)
    winding = UR5E.forward(walk)
    for poses, robot, kw in ((_pose_sequence(np.random.default_rng(0)), UR5E, {}),
                             (_pose_sequence(np.random.default_rng(1)), NARROW,
                              {"min_singularity": 0.2, "min_shoulder_m": 0.05}),
                             (_pose_sequence(np.random.default_rng(2)), UR5E,
                              {"min_singularity": 0.0, "min_shoulder_m": 0.0}),
                             (winding, UR5E, {})):
        got = robot.check_reachable_chain(poses, start, **kw)
        _assert_same_results(got, _reference_chain(robot, poses, start, **kw))
        assert 0.3 * len(poses) < sum(r.ok for r in got)


def test_reachable_chain_reports_bad_input_like_the_loop():
    poses = UR5E.forward(_random_joints(np.random.default_rng(7), 5))
    assert UR5E.check_reachable_chain(np.zeros((0, 4, 4))) == []
    bad = poses.copy()
    bad[3, :3, :3] *= 1.1  # not rigid: the loop fails on pose 3 with check_transform's message
    with pytest.raises(InputError) as expected:
        _reference_chain(UR5E, bad, None)
    with pytest.raises(InputError) as got:
        UR5E.check_reachable_chain(bad)
    assert str(got.value) == str(expected.value)
    with pytest.raises(InputError, match="joints_near_rad"):
        UR5E.check_reachable_chain(poses, np.zeros(5))
    with pytest.raises(InputError, match="thresholds"):
        UR5E.check_reachable_chain(poses, min_singularity=-1.0)
    with pytest.raises(InputError, match=r"\(N, 4, 4\)"):
        UR5E.check_reachable_chain(np.eye(4))
    other = DHRobot("other", UR5E.d_m, (0.1,) + UR5E.a_m[1:], UR5E.alpha_rad, UR5E.joint_limits_rad, 1.0)
    with pytest.raises(InputError, match="UR geometry"):
        other.check_reachable_chain(poses)
