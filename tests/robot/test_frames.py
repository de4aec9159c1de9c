"""Robot frames (camera -> flange -> base, TCP) round trips and the reachability check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cadless.errors import UnreachableError
from cadless.geometry import invert_transform, make_transform, rotation_angle_rad, rotvec_to_matrix
from cadless.robot.frames import (
    HOME_JOINTS_RAD,
    cam2base_from,
    check_reachable_path,
    continuous_rotvecs,
    flange2base_from_tcp,
    poses_to_ur,
    rotations_from_tool_z,
    tcp2base_from_flange,
    ur_to_matrix,
)
from cadless.robot.kinematics import UR5E
from cadless.toolpath.types import ToolPath, Trajectory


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
    traj = Trajectory((_path([[0, -0.47, 0.04], [0.01, -0.47, 0.04]], [0, 0, -1.0]),), tcp2flange)
    q = check_reachable_path(traj)
    for qi, p in zip(q, traj.segments[0].positions_m):
        tcp2base = UR5E.forward(qi) @ tcp2flange
        np.testing.assert_allclose(tcp2base[:3, 3], p, atol=1e-9)
        np.testing.assert_allclose(tcp2base[:3, 2], [0, 0, -1], atol=1e-9)
    assert np.abs(q[0] - HOME_JOINTS_RAD).max() < math.pi


def test_unreachable_waypoints_are_listed_with_reasons():
    traj = Trajectory((_path([[0, -0.47, 0.04], [0, -1.5, 0.04], [0, -1.6, 0.04]], [0, 0, -1.0]),),
                      make_transform(None, (0, 0, 0.1)))
    with pytest.raises(UnreachableError, match=r"2 of 3 waypoints .*waypoints \[1, 2\] \(2\): target 1\.\d\d m from shoulder"):
        check_reachable_path(traj)
