"""Robot frames (camera -> flange -> base, TCP) round trips and the reachability check."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from cadless.errors import UnreachableError
from cadless.geometry import (
    continuous_rotvecs,
    invert_transform,
    make_transform,
    rotation_angle_rad,
    rotations_from_tool_z,
    rotvec_to_matrix,
)
from cadless.robot.frames import (
    HOME_JOINTS_RAD,
    MAX_JOINT_STEP_RAD,
    _short_list,
    cam2base_from,
    check_reachable_path,
    flange2base_from_tcp,
    poses_to_ur,
    tcp2base_from_flange,
    tcp2base_matrices,
    ur_to_matrix,
)
from cadless.robot.kinematics import UR5E
from cadless.toolpath.types import ToolPath, reference_x
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory


def _random_rigid(rng):
    r = rotvec_to_matrix(rng.normal(size=3))
    return make_transform(r, rng.normal(scale=0.3, size=3))


def test_tcp_flange_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        tcp2flange, flange2base = _random_rigid(rng), _random_rigid(rng)
        tcp2base = tcp2base_from_flange(flange2base, tcp2flange)
        np.testing.assert_allclose(flange2base_from_tcp(tcp2base, tcp2flange), flange2base, atol=1e-12)
        np.testing.assert_allclose(invert_transform(tcp2base) @ tcp2base, np.eye(4), atol=1e-12)


def test_camera_chain():
    rng = np.random.default_rng(1)
    cam2flange, flange2base = _random_rigid(rng), _random_rigid(rng)
    p_cam = rng.normal(size=3)
    p_base = cam2base_from(flange2base, cam2flange) @ np.append(p_cam, 1)
    np.testing.assert_allclose(p_base, flange2base @ (cam2flange @ np.append(p_cam, 1)))


def test_rotations_from_tool_z_are_proper_and_keep_z():
    rng = np.random.default_rng(2)
    z = rng.normal(size=(50, 3))
    z[:, 0] *= 0.3
    r = rotations_from_tool_z(z, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.einsum("nij,nik->njk", r, r), np.tile(np.eye(3), (50, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(r[:, :, 2], z / np.linalg.norm(z, axis=1, keepdims=True))
    assert np.all(r[:, 0, 0] > 0)  # tool x toward base +x


def test_ur_pose_round_trip_as_rotations():
    rng = np.random.default_rng(3)
    rots = np.array([rotvec_to_matrix(rng.normal(size=3)) for _ in range(30)])
    rots[:5] = [rotvec_to_matrix([math.pi - 1e-4, 0, 0.001 * i]) for i in range(5)]  # near pi
    poses = poses_to_ur(np.zeros((30, 3)), rots)
    for p, r in zip(poses, rots):
        assert rotation_angle_rad(ur_to_matrix(p)[:3, :3], r) < 1e-6
    rv = continuous_rotvecs(rots[:5])
    assert np.all(np.linalg.norm(np.diff(rv, axis=0), axis=1) < 0.01)


def _path(points, tool_z):
    points = np.asarray(points, float)
    z = np.tile(tool_z, (len(points), 1))
    rot = rotations_from_tool_z(z, [1.0, 0.0, 0.0])
    return ToolPath(points, -z, np.full(len(points), 0.02), np.full(len(points), 10.0),
                    np.zeros(len(points), np.int8), rot)


def test_reachable_path_uses_ik_through_the_tcp_offset():
    tcp2flange = make_transform(None, (0, 0, 0.1))
    traj = Trajectory.from_passes([_path([[0, -0.47, 0.04], [0.01, -0.47, 0.04]], [0, 0, -1.0])], tcp2flange)
    q = check_reachable_path(traj)
    for qi, p in zip(q, traj.positions_m):
        tcp2base = UR5E.forward(qi) @ tcp2flange
        np.testing.assert_allclose(tcp2base[:3, 3], p, atol=1e-9)
        np.testing.assert_allclose(tcp2base[:3, 2], [0, 0, -1], atol=1e-9)
    assert np.abs(q[0] - HOME_JOINTS_RAD).max() < math.pi


def test_unreachable_waypoints_are_listed_with_reasons():
    traj = Trajectory.from_passes([_path([[0, -0.47, 0.04], [0, -1.5, 0.04], [0, -1.6, 0.04]], [0, 0, -1.0])],
                      make_transform(None, (0, 0, 0.1)))
    with pytest.raises(UnreachableError, match=r"2 of 3 waypoints .*waypoints \[1, 2\] \(2\): target 1\.\d\d m from shoulder"):
        check_reachable_path(traj)



def _reference_check_reachable_path(traj, robot=UR5E, joints_start_rad=HOME_JOINTS_RAD):
    """check_reachable_path as it was before batching: one check_reachable per waypoint."""
    flange2base = flange2base_from_tcp(tcp2base_matrices(traj.positions_m, traj.rotations), traj.tcp2flange)
    near = np.asarray(joints_start_rad, dtype=np.float64)
    joints = np.zeros((len(flange2base), 6))
    bad = []
    for i, f2b in enumerate(flange2base):
        r = robot.check_reachable(f2b, near)
        if not r.ok:
            bad.append((i, r.reason))
            joints[i] = np.nan
            continue
        q = np.asarray(r.joints_rad)
        if (i > 0 and traj.kind[i] == CONTACT and traj.kind[i - 1] == CONTACT
                and np.abs(q - near).max() > MAX_JOINT_STEP_RAD):
            bad.append((i, f"joint jump of {math.degrees(np.abs(q - near).max()):.0f} deg from the previous "
                           "waypoint (configuration change)"))
        joints[i] = q
        near = q
    if bad:
        reasons = {}
        for i, why in bad:
            reasons.setdefault(re.sub(r"\d+(\.\d+)?", "#", why), (why, []))[1].append(i)
        parts = [f"waypoints {_short_list(v)}: {why}" for why, v in list(reasons.values())[:4]]
        more = "" if len(reasons) <= 4 else f"; and {len(reasons) - 4} other reasons"
        raise UnreachableError(f"{len(bad)} of {len(flange2base)} waypoints not reachable by the {robot.name} "
                               f"(segment of the first: {int(traj.segment[bad[0][0]])}): " + "; ".join(parts) + more)
    return joints


def _raster_path(rng, centre, tool_z, n_lines=8, n_points=30):
    u = np.linspace(-0.03, 0.03, n_points)
    pts = np.vstack([np.column_stack([u[:: 1 if j % 2 == 0 else -1], np.full(n_points, 0.005 * j), np.zeros(n_points)])
                     for j in range(n_lines)]) + centre
    pts += rng.normal(scale=1e-4, size=pts.shape)
    z = np.asarray(tool_z, float) + rng.normal(scale=0.02, size=(len(pts), 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    rot = rotations_from_tool_z(z, reference_x(z.mean(axis=0)))
    kind = np.zeros(len(pts), np.int8)
    kind[0], kind[-1] = APPROACH, RETRACT
    return ToolPath(pts, -z, np.full(len(pts), 0.02), np.full(len(pts), 10.0), kind, rot)


def test_reachable_path_equals_the_per_waypoint_loop():
    rng = np.random.default_rng(21)
    segments = (_raster_path(rng, [0.0, -0.5, 0.05], [0, 0, -1.0]),                  # tool down on a box top
                _raster_path(rng, [0.2, -0.4, 0.2], [0.3, -0.2, -1.0]),              # tilted
                _raster_path(rng, [-0.35, -0.3, 0.1], [-1.0, 0.0, -0.1], n_lines=4))  # side face
    traj = Trajectory.from_passes(segments, make_transform(None, (0, 0, 0.12)))
    for start in (HOME_JOINTS_RAD, np.zeros(6), np.array([-1.0, -2.0, -1.5, 0.5, 1.5, 3.0])):
        q = check_reachable_path(traj, joints_start_rad=start)
        assert q.shape == (len(traj), 6)
        assert np.abs(q - _reference_check_reachable_path(traj, joints_start_rad=start)).max() <= 1e-12
    empty = Trajectory.from_passes((), make_transform(None, (0, 0, 0.12)))
    assert check_reachable_path(empty).shape == (0, 6)


def test_reachable_path_failures_match_the_per_waypoint_loop():
    rng = np.random.default_rng(22)
    good = _raster_path(rng, [0.0, -0.5, 0.05], [0, 0, -1.0], n_lines=2, n_points=10)
    # Far points (beyond reach) between reachable ones, and contact waypoints whose tool
    # axis swings through horizontal, so that the nearest solution jumps (a configuration
    # change), and points whose wrist point lies on the base axis.
    far = _path([[0, -1.5, 0.04], [0.01, -1.5, 0.04], [0, -0.47, 0.04]], [0, 0, -1.0])
    swing = np.array([[0, 0, -1.0], [1.0, 0, 0.3], [0, 0, -1.0], [-1.0, 0.2, 0.0], [0, 0, -1.0]])
    pts = np.array([[0.1, -0.45, 0.1]] * len(swing))
    jump = ToolPath(pts, -swing, np.full(len(swing), 0.02), np.full(len(swing), 10.0),
                    np.zeros(len(swing), np.int8), rotations_from_tool_z(swing, [0.0, 1.0, 0.0]))
    inside = _path([[0.0, 0.0, 0.5], [0.0, 0.0, 0.45]], [0, 0, -1.0])
    for segments in ((good, far, jump, inside, good), (jump, good), (far, far, inside, jump)):
        traj = Trajectory.from_passes(segments, make_transform(None, (0, 0, 0.1)))
        with pytest.raises(UnreachableError) as expected:
            _reference_check_reachable_path(traj)
        with pytest.raises(UnreachableError) as got:
            check_reachable_path(traj)
        assert str(got.value) == str(expected.value)
    assert "joint jump" in str(expected.value) and "beyond reach" in str(expected.value)
    assert "shoulder offset" in str(expected.value)
