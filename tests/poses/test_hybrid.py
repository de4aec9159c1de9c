"""Pose sources ``hybrid`` and ``auto``: robot prior + multi-view self-calibration.

Ground truth: the simulator knows the true camera poses and depth-scale bias, so the
placement error of every measured depth sample (where the pipeline puts it vs where the
surface really is) is exact, whatever the depth noise.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.errors import ConfigError, ScanFormatError
from cadless.geometry import invert_transform, matrix_to_rotvec
from cadless.poses.calibration import CalibrationConfig, select_pairs
from cadless.poses.hybrid import HybridConfig, hybrid_camera_poses
from cadless.poses.source import POSE_SOURCES, camera_poses
from cadless.scan.folder import FrameLoader, read_scan
from cadless.scan.simulate import SimConfig, simulate


def placement_error_m(cam2base, factor, truth, depths, camera, per_frame=400, radius_m=0.15):
    """Mean distance between where the poses put measured depth samples and the true surface.

    Over the samples whose true position lies within ``radius_m`` (horizontally) of the
    workpiece and above the floor: the region the program works in.
    """
    rng = np.random.default_rng(0)
    true = np.array([f["cam2base"] for f in truth["frames"]])
    bias = truth["errors"]["depth_scale_bias"]
    centre = np.array(truth["workpiece"]["workpiece2base"])[:2, 3]
    errs = []
    for k, d in enumerate(depths):
        v, u = np.nonzero(d)
        z = d[v, u] / camera.depth_scale
        q = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], 1)
        p_true = (q / (1 + bias)) @ true[k][:3, :3].T + true[k][:3, 3]
        near = (np.linalg.norm(p_true[:, :2] - centre, axis=1) < radius_m) & (p_true[:, 2] > -0.01)
        pick = np.flatnonzero(near)
        pick = rng.choice(pick, size=min(per_frame, len(pick)), replace=False)
        p_est = (q[pick] / factor) @ cam2base[k][:3, :3].T + cam2base[k][:3, 3]
        errs.append(np.linalg.norm(p_est - p_true[pick], axis=1))
    return float(np.mean(np.concatenate(errs)))


def _load(path):
    scan = read_scan(path)
    colors, depths = FrameLoader(scan).result()
    truth = json.loads((path / "truth" / "truth.json").read_text())
    return scan, colors, depths, truth


@pytest.fixture(scope="module")
def harsh(harsh_views):
    scan, colors, depths, truth = _load(harsh_views)
    return scan, colors, depths, truth, hybrid_camera_poses(scan, colors, depths)


def test_hybrid_removes_the_systematic_error(harsh):
    scan, colors, depths, truth, res = harsh
    robot = np.stack([scan.cam2base(i) for i in range(len(scan))])
    e_robot = placement_error_m(robot, 1.0, truth, depths, scan.camera)
    e_hybrid = placement_error_m(res.cam2base, res.depth_scale_factor, truth, depths, scan.camera)
    assert e_robot > 0.8e-3                       # 0.8 mm / 0.15 deg hand-eye, 0.3 % depth scale
    assert e_hybrid < 0.35 * e_robot, (e_robot, e_hybrid)
    cal = res.info["calibration"]
    assert res.applied and cal["applied"] and cal["status"] == "recalibrate"
    assert cal["disagreement_rms_m"]["after"] < cal["disagreement_rms_m"]["before"]
    # The rotation error is observable from these views: recovered to 0.03 deg.
    x_true = np.array(truth["cam2flange_true"])
    err = invert_transform(x_true) @ res.cam2flange
    assert math.degrees(np.linalg.norm(matrix_to_rotvec(err[:3, :3]))) < 0.03
    # cam2base = flange2base @ (a small per-frame robot correction) @ the one hand-eye.
    for k, f in enumerate(scan.frames):
        rel = invert_transform(f.flange2base @ res.cam2flange) @ res.cam2base[k]
        assert np.linalg.norm(rel[:3, 3]) < 0.0005
    assert res.camera.depth_scale == pytest.approx(scan.camera.depth_scale * res.depth_scale_factor)
    json.dumps(res.info)  # JSON-ready for metrics.json


def test_the_posterior_is_honest_about_each_direction(harsh):
    """Along every direction the error of the estimate is within 4 sigma of its stated uncertainty."""
    scan, colors, depths, truth, res = harsh
    from cadless.poses.calibration import self_calibrate
    from cadless.poses.consistency import depth_view

    views = [depth_view(d, scan.camera, color=c) for d, c in zip(depths, colors)]
    f2b = np.stack([f.flange2base for f in scan.frames])
    cal = self_calibrate(f2b, scan.cam2flange, views)
    obs = cal.observability
    x_true = np.array(truth["cam2flange_true"])
    c_true = x_true @ invert_transform(scan.cam2flange)
    vec = lambda c, factor: np.concatenate([matrix_to_rotvec(c[:3, :3]), c[:3, 3], [-math.log(factor)]])  # noqa: E731
    diff = (vec(cal.correction_flange, cal.depth_scale_factor)
            - vec(c_true, 1 + truth["errors"]["depth_scale_bias"])) * obs.scales
    proj = obs.directions.T @ diff               # the error along each unit direction
    assert np.all(np.abs(proj) < 4 * obs.std_m + 1e-5), (proj, obs.std_m)
    assert np.all(obs.std_m <= obs.prior_std_m + 1e-12)


@pytest.fixture(scope="module")
def ideal_views(tmp_path_factory):
    out = tmp_path_factory.mktemp("poses") / "ideal"
    simulate(out, SimConfig(views=8, preset="ideal", image_scale=0.5, seed=4), progress=False)
    return out


def test_hybrid_is_not_worse_than_robot_without_errors(ideal_views):
    scan, colors, depths, truth = _load(ideal_views)
    res = hybrid_camera_poses(scan, colors, depths)
    robot = np.stack([scan.cam2base(i) for i in range(len(scan))])
    e_robot = placement_error_m(robot, 1.0, truth, depths, scan.camera)
    e_hybrid = placement_error_m(res.cam2base, res.depth_scale_factor, truth, depths, scan.camera)
    assert e_robot < 1e-6
    assert e_hybrid < 0.1e-3, e_hybrid     # systematic residuals of interpolation, 0.1 mm depth steps
    assert res.info["calibration"]["status"] == "ok"


def test_views_on_one_ring_leave_a_direction_unobservable(harsh):
    """Without the top view the views rotate about one vertical axis: named, kept, not worse."""
    scan, colors, depths, truth, _ = harsh
    side = list(range(1, len(scan.frames)))
    scan_side = dataclasses.replace(scan, frames=[scan.frames[i] for i in side])
    truth_side = {**truth, "frames": [truth["frames"][i] for i in side]}
    res = hybrid_camera_poses(scan_side, [colors[i] for i in side], [depths[i] for i in side])
    cal = res.info["calibration"]
    assert cal["unobservable"], cal
    assert "add a view" in cal["message"]
    robot = np.stack([f.flange2base @ scan.cam2flange for f in scan_side.frames])
    d = [depths[i] for i in side]
    e_robot = placement_error_m(robot, 1.0, truth_side, d, scan.camera)
    e_hybrid = placement_error_m(res.cam2base, res.depth_scale_factor, truth_side, d, scan.camera)
    assert e_hybrid < e_robot + 0.05e-3


def test_hybrid_without_usable_pairs_keeps_the_robot_poses(harsh):
    scan, colors, depths, truth, _ = harsh
    empty = [np.zeros_like(d) if i % 2 else d for i, d in enumerate(depths)]
    res = hybrid_camera_poses(scan, colors, empty, HybridConfig(calibration=CalibrationConfig(min_overlap=0.9)))
    cal = res.info["calibration"]
    assert not res.applied and cal["status"] == "unreliable" and "overlap" in cal["reason"]
    np.testing.assert_allclose(res.cam2base, np.stack([scan.cam2base(i) for i in range(len(scan))]))
    assert res.camera is None and res.depth_scale_factor == 1.0


def test_select_pairs_makes_every_frame_take_part():
    o = np.array([[0, .9, .8, .1], [.9, 0, .7, .2], [.8, .7, 0, .16], [.1, .2, .16, 0]])
    pairs = select_pairs(o, 0.15, 3)
    assert (1, 3) in pairs and len(pairs) == 3    # frame 3 takes part with its best partner
    assert select_pairs(o, 0.95, 10) == []


def test_auto_and_hybrid_are_registered_pose_sources(harsh_views):
    assert {"auto", "robot", "odometry", "hybrid"} <= set(POSE_SOURCES)
    scan = read_scan(harsh_views)
    colors, depths = FrameLoader(scan).result()
    res = camera_poses("auto", scan, colors, depths, RunConfig(poses="auto").pose_options())
    assert res.info["used"] == "hybrid" and "observable" in res.info["why"]
    assert res.frames == tuple(range(8)) and res.camera is not None
    broken = [np.zeros_like(d) if i % 2 else d for i, d in enumerate(depths)]
    cfg = dataclasses.replace(RunConfig(poses="auto"),
                              hybrid=HybridConfig(calibration=CalibrationConfig(min_overlap=0.9)))
    res = camera_poses("auto", scan, colors, broken, cfg.pose_options())
    assert res.info["used"] == "robot" and res.camera is None


def test_hybrid_needs_robot_poses(harsh_views):
    scan = read_scan(harsh_views)
    f = [dataclasses.replace(fr, flange2base=None) if fr.index == 3 else fr for fr in scan.frames]
    scan = dataclasses.replace(scan, frames=f)
    colors, depths = FrameLoader(scan).result()
    with pytest.raises(ScanFormatError, match=r"frames\[3\]"):
        hybrid_camera_poses(scan, colors, depths)


def test_hybrid_config_checks():
    with pytest.raises(ConfigError, match="hybrid.stride_px"):
        HybridConfig(stride_px=5).check()
    with pytest.raises(ConfigError, match="min_overlap"):
        HybridConfig(calibration=CalibrationConfig(min_overlap=1.5)).check()


@pytest.fixture(scope="module")
def untextured_lamp(tmp_path_factory):
    """An untextured L-shaped part on an untextured table, lit only by a lamp beside the lens,
    6 views on one ring (Kinect-like, 640x480, moderate errors): what the high-pass holds is
    shading, and its halos around outlines and creases change with the view."""
    from cadless.scan.randomize import randomize

    pins = {"path": "ring", "capture": "stop_and_go", "calibration_views": False, "errors": "moderate",
            "texture": "none", "sensor": "kinect", "workpiece": "l_shape", "part_texture": "none",
            "lighting": "lens", "mount": "along"}
    out = tmp_path_factory.mktemp("poses") / "untextured"
    simulate(out, randomize(2004, pins, {"image_scale": 0.5}), progress=False)
    return out


def test_hybrid_is_not_pulled_by_shading_halos(untextured_lamp):
    """Texture halos around outlines and creases are left out: not worse than the robot poses."""
    scan, colors, depths, truth = _load(untextured_lamp)
    res = hybrid_camera_poses(scan, colors, depths)
    robot = np.stack([scan.cam2base(i) for i in range(len(scan))])
    e_robot = placement_error_m(robot, 1.0, truth, depths, scan.camera)
    e_hybrid = placement_error_m(res.cam2base, res.depth_scale_factor, truth, depths, scan.camera)
    assert e_robot > 1e-3, e_robot
    # With the halos the depth scale went to +0.73 % (true -0.15 %) and placement to 5.7 mm.
    assert e_hybrid < e_robot, (e_robot, e_hybrid)
    assert abs(res.depth_scale_factor - 1 - truth["errors"]["depth_scale_bias"]) < 0.002
