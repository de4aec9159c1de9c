"""Plausibility checks against ground truth: the simulator knows the true poses, so a known
pose error must show as that many millimetres of disagreement, and the true poses must pass."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cadless.geometry import rotvec_to_matrix
from cadless.plausibility import (CHECKS, Finding, ImplausibleScanError, Plausibility, PlausibilityConfig,
                                  check_contacts_above_table, check_hand_eye, check_intrinsics,
                                  check_robot_poses, check_static_poses, check_table, check_view_agreement,
                                  depth_noise_m, view_disagreement)
from cadless.poses.robot import robot_camera_poses
from cadless.scan.folder import CameraIntrinsics, FrameLoader, read_scan
from cadless.scan.sensor import D415_MODES
from cadless.scan.simulate import SimConfig, simulate

CFG = PlausibilityConfig()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("plaus") / "scan"
    simulate(out, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="d415", seed=4), progress=False)
    scan = read_scan(out)
    _, depths = FrameLoader(scan).result()
    return scan, robot_camera_poses(scan), depths


def test_the_true_poses_agree_within_the_noise(sim):
    scan, cam2base, depths = sim
    res = view_disagreement(cam2base, scan.camera, depths)
    assert len(res) == 10   # every pair of the 5 views overlaps
    for r in res:
        sigma = float(depth_noise_m(scan.camera, r.depth_m))
        assert r.median_m < max(0.0015, 3 * sigma), r
    f = check_view_agreement(cam2base, scan.camera, depths, CFG)
    assert f.ok and f.figures["worst_ratio_to_limit"] < 0.35, f.figures


def test_a_known_pose_error_shows_as_that_disagreement(sim):
    scan, cam2base, depths = sim
    for shift_m in (0.010, 0.020):
        moved = cam2base.copy()
        moved[2, 2, 3] += shift_m                 # frame 2 raised, the table seen 10/20 mm too high
        pairs = view_disagreement(moved, scan.camera, depths, [(0, 2), (2, 0)])
        for r in pairs:
            assert r.median_m == pytest.approx(shift_m, abs=0.0015), r
    f = check_view_agreement(moved, scan.camera, depths, CFG)
    assert not f.ok and f.figures["worst_frame"] == 2 and "frames [2]" in f.message


def test_views_added_one_by_one_give_the_pairs_and_the_finding_of_all_at_once(sim):
    """A live scan measures the pairs as the frames arrive (ViewPairs): bitwise the same figures,
    for the true poses and for a known error (frame 2 raised 10 mm: refused the same way)."""
    from cadless.plausibility import ViewPairs

    scan, cam2base, depths = sim
    n = len(depths)
    every = [(a, b) for a in range(n) for b in range(n) if a != b]
    for poses in (cam2base, cam2base.copy()):
        if poses is not cam2base:
            poses[2, 2, 3] += 0.010
        views = ViewPairs(scan.camera, CFG.view_samples)
        for i in range(n):
            views.add(depths[i], poses[i])
        assert len(views.measured) == len(every)          # every pair measured while "receiving"
        once = view_disagreement(poses, scan.camera, depths, every, CFG.view_samples)
        assert [views.measured[(r.i, r.j)] for r in once] == once
        a = check_view_agreement(poses, scan.camera, depths, CFG, views=views)
        b = check_view_agreement(poses, scan.camera, depths, CFG)
        assert (a.ok, a.message, a.figures) == (b.ok, b.message, b.figures)
    assert not a.ok and a.figures["worst_frame"] == 2


@pytest.mark.parametrize("edit", ["shift", "duplicate", "hand-eye"])
def test_wrong_poses_are_refused(sim, edit):
    scan, cam2base, depths = sim
    if edit == "shift":
        bad = np.roll(cam2base, 1, axis=0)
    elif edit == "duplicate":
        bad = cam2base.copy()
        bad[1] = bad[0]
    else:
        bad = np.stack([f.flange2base for f in scan.frames])   # cam2flange taken as identity
    f = check_view_agreement(bad, scan.camera, depths, CFG)
    assert not f.ok and f.figures["worst_ratio_to_limit"] > 3, f.figures


def test_static_poses_with_moving_images(sim):
    scan, cam2base, depths = sim
    assert check_static_poses(cam2base, scan.camera, depths, CFG).ok
    same = np.repeat(cam2base[:1], len(cam2base), axis=0)
    f = check_static_poses(same, scan.camera, depths, CFG)
    assert not f.ok and "frames 0 and" in f.message
    # Repeated frames from one pose (noise averaging) are fine: the images agree.
    twice = [depths[0], depths[0].copy()]
    assert check_static_poses(np.stack([cam2base[0], cam2base[0]]), scan.camera, twice, CFG).ok


@pytest.mark.parametrize("mode", list(D415_MODES.values()))
def test_intrinsics_of_the_d415_modes_pass_and_unit_errors_do_not(mode):
    k = mode.intrinsics()
    assert check_intrinsics(k, CFG).ok
    assert check_intrinsics(k.scaled(0.25), CFG).ok           # a scaled image keeps its field of view
    for fx_factor in (0.1, 2.0, 10.0):
        bad = dataclasses.replace(k, fx=k.fx * fx_factor, fy=k.fy * fx_factor)
        f = check_intrinsics(bad, CFG)
        assert not f.ok, (fx_factor, f.figures)
    assert not check_intrinsics(dataclasses.replace(k, cx=0.0), CFG).ok
    # A D415's principal point sits within about 1 % of the centre; 5 % off moved a fuzzed
    # program 4 mm off the part while every view still agreed.
    assert check_intrinsics(dataclasses.replace(k, cx=k.cx + 0.02 * k.width), CFG).ok
    assert not check_intrinsics(dataclasses.replace(k, cx=k.cx - 0.05 * k.width), CFG).ok


def test_intrinsics_of_other_cameras():
    kinect = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, 1000.0, "Kinect")   # 62 x 49 deg
    assert check_intrinsics(kinect, CFG).ok
    assert not check_intrinsics(dataclasses.replace(kinect, fx=52.5, fy=52.5), CFG).ok    # 161 deg


def test_hand_eye_and_robot_poses(sim):
    scan = sim[0]
    assert check_hand_eye(scan, CFG).ok and check_robot_poses(scan).ok
    assert not check_hand_eye(dataclasses.replace(scan, hand_eye_given=False), CFG).ok
    far = scan.cam2flange.copy()
    far[:3, 3] *= 1000                                        # millimetres written as metres
    assert not check_hand_eye(dataclasses.replace(scan, cam2flange=far), CFG).ok
    frames = list(scan.frames)
    f2b = frames[1].flange2base.copy()
    f2b[:3, 3] *= 1000
    frames[1] = dataclasses.replace(frames[1], flange2base=f2b)
    f = check_robot_poses(dataclasses.replace(scan, frames=tuple(frames)))
    assert not f.ok and "frames[1]" in f.message


def test_table_tilt_and_contacts_below_it():
    for deg, ok in ((0.5, True), (2.9, True), (3.5, False), (30.0, False)):
        n = rotvec_to_matrix([math.radians(deg), 0, 0]) @ [0, 0, 1.0]
        assert check_table(n, CFG).ok is ok, deg
    assert check_table(None, CFG).ok
    up = np.array([0, 0, 1.0])
    pts = np.array([[0, -0.5, 0.04], [0.01, -0.5, -0.001]])
    assert check_contacts_above_table(pts, up, 0.0, CFG).ok            # 1 mm under: within the plane's noise
    f = check_contacts_above_table(pts - [0, 0, 0.011], up, 0.0, CFG)
    assert not f.ok and "12.0 mm below" in f.message
    assert check_contacts_above_table(pts - [0, 0, 0.011], -up, 0.0, CFG).ok is False   # normal sign does not matter


def test_findings_refuse_unless_allowed():
    bad = Finding("table-tilt", False, "tilted")
    with pytest.raises(ImplausibleScanError, match=r"implausible scan \(table-tilt\): tilted; .*--allow-implausible "
                                                   r"table-tilt"):
        Plausibility().enforce(bad)
    p = Plausibility(["table-tilt"])
    p.enforce([bad, Finding("hand-eye", True)])
    assert p.to_json()["table-tilt"]["ok"] is False and len(p.warnings) == 1
    assert Plausibility(["all"]).allowed == set(CHECKS)
    with pytest.raises(ValueError, match="unknown check"):
        Plausibility(["tilt"])


def test_robot_reach_bound_covers_the_whole_joint_space():
    """A pose the UR5e can reach is never refused as out of reach (the flange gets 1.125 m far).

    The bound must also stay tight enough to catch millimetres written as metres and
    another robot's base frame (a metre off).
    """
    from cadless.plausibility import ROBOT_REACH_M
    from cadless.robot.kinematics import UR5E

    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (4000, 6))
    q[:, 2] = rng.uniform(-0.3, 0.3, 4000)           # the arm stretched: the far end of the workspace
    far = max(float(np.linalg.norm(UR5E.forward(j)[:3, 3])) for j in q)
    assert 1.08 < far <= ROBOT_REACH_M["UR5e"] < 1.2


def test_odometry_drift_is_refused_when_the_robot_poses_agree_with_the_views(sim):
    """Image-only poses turned frame by frame about a vertical axis near the part (the drift a
    plain table and a rotationally symmetric part allow) are refused when the robot's poses
    agree with the views; within the limits they pass; where the robot's poses are the wrong
    ones (every frame given frame 0's pose), the odometry is kept."""
    from cadless.plausibility import check_odometry_drift

    scan, cam2base, depths = sim
    axis_at = np.array([scan.frames[0].flange2base[0, 3], scan.frames[0].flange2base[1, 3], 0.0])

    def turned(deg_per_frame):
        out = cam2base.copy()
        for k in range(len(out)):
            r = rotvec_to_matrix(np.radians([0.0, 0.0, deg_per_frame * k]))
            out[k, :3, :3] = r @ out[k, :3, :3]
            out[k, :3, 3] = r @ (out[k, :3, 3] - axis_at) + axis_at
        return out

    f = check_odometry_drift(turned(3.0), cam2base, scan.camera, depths, CFG, [0, 1, 2, 3, 4])
    assert not f.ok and "frames [1, 2, 3, 4]" in f.message and f.figures["robot_poses_agree_with_views"], f
    assert f.figures["rms_rotation_deg"] == pytest.approx(math.sqrt(np.mean((3.0 * np.arange(5)) ** 2)), abs=1e-3)
    ok = check_odometry_drift(turned(0.2), cam2base, scan.camera, depths, CFG)
    assert ok.ok and ok.figures["rms_rotation_deg"] < 2.0
    stale = np.repeat(cam2base[:1], len(cam2base), axis=0)      # the robot's poses frozen at frame 0
    kept = check_odometry_drift(cam2base, stale, scan.camera, depths, CFG)
    assert kept.ok and kept.figures["robot_poses_agree_with_views"] is False
    assert "odometry-drift" in CHECKS
