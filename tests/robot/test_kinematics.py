"""Forward and inverse kinematics of the UR5e: known poses and seeded round trips."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cadless.errors import InputError
from cadless.geometry import make_transform
from cadless.robot.kinematics import ROBOTS, UR5E, DHRobot, Reachability, get_robot

D1, D4, D5, D6 = 0.1625, 0.1333, 0.0997, 0.0996
A2, A3 = -0.425, -0.3922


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


def test_round_trip_random_configurations():
    rng = np.random.default_rng(20240607)
    q_true = _random_joints(rng, 200)
    targets = UR5E.forward(q_true)
    lo, hi = np.array(UR5E.joint_limits_rad).T
    for q, flange2base in zip(q_true, targets):
        sols = UR5E.inverse(flange2base)
        assert sols.ndim == 2 and sols.shape[1] == 6 and 1 <= len(sols) <= 8
        assert np.all(sols >= lo) and np.all(sols <= hi)
        # Every solution reproduces the pose.
        for t in UR5E.forward(sols):
            assert np.abs(t[:3, 3] - flange2base[:3, 3]).max() < 1e-9
            assert _rotation_error_rad(t[:3, :3], flange2base[:3, :3]) < 1e-9
        # The original configuration is among them, modulo 2 pi ...
        assert _angle_error(sols, q).min() < 1e-9
        # ... and exactly (nearest first) when it is the reference.
        near = UR5E.inverse(flange2base, joints_near_rad=q)
        assert np.abs(near[0] - q).max() < 1e-9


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
