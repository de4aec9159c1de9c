"""Pose source ``hybrid``: robot prior + images; recovers an injected hand-eye error."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.errors import ConfigError, OdometryFailedError
from cadless.geometry import invert_transform, make_transform, rotvec_to_matrix
from cadless.poses.hybrid import HybridConfig, hybrid_camera_poses, select_pairs, solve_hand_eye
from cadless.poses.odometry import motion_size
from cadless.poses.source import POSE_SOURCES, camera_poses
from cadless.scan.folder import FrameLoader, read_scan

#: 640x360 test images: odometry at that resolution.
CFG = HybridConfig(stride_px=1)


def _random_transform(rng, t_m, deg):
    return make_transform(rotvec_to_matrix(rng.normal(size=3) * np.radians(deg)), rng.normal(size=3) * t_m)


@pytest.mark.parametrize("seed", [0, 1])
def test_solve_hand_eye_recovers_x_and_depth_scale(seed):
    rng = np.random.default_rng(seed)
    x_true = _random_transform(rng, 0.05, 90)
    x0 = x_true @ _random_transform(rng, 0.001, 0.2)      # a reported calibration, ~1 mm off
    bias = 0.004
    a_list, b_list = [], []
    for _ in range(12):
        b = _random_transform(rng, 0.1, 20)
        a = invert_transform(x_true) @ b @ x_true          # X A = B X
        a[:3, 3] *= 1 + bias                               # odometry measures depth-scaled motion
        a_list.append(a)
        b_list.append(b)
    x, s, res, std = solve_hand_eye(a_list, b_list, x0)
    m, d = motion_size(invert_transform(x_true) @ x)
    assert m < 1e-6 and d < 1e-4
    assert s == pytest.approx(1 / (1 + bias), rel=1e-6)
    assert res.max() < 1e-6 and np.all(std < 1e-5)


def test_select_pairs_keeps_the_angle_range(harsh_views):
    scan = read_scan(harsh_views)
    cam2base = np.stack([scan.cam2base(i) for i in range(len(scan))])
    pairs = select_pairs(cam2base, CFG)
    assert 3 <= len(pairs) <= CFG.max_pairs
    for i, j in pairs:
        rel = invert_transform(cam2base[i]) @ cam2base[j]
        assert i < j and CFG.pair_min_deg <= motion_size(rel)[1] <= CFG.pair_max_deg


@pytest.fixture(scope="module")
def harsh_result(harsh_views):
    scan = read_scan(harsh_views)
    colors, depths = FrameLoader(scan).result()
    return scan, hybrid_camera_poses(scan, colors, depths, CFG)


def test_hybrid_recovers_the_injected_hand_eye_error(harsh_views, harsh_result):
    scan, res = harsh_result
    truth = json.loads((harsh_views / "truth" / "truth.json").read_text())
    x_true = np.array(truth["cam2flange_true"])
    injected = motion_size(invert_transform(x_true) @ np.array(truth["cam2flange_reported"]))
    assert injected[0] == pytest.approx(0.0008) and injected[1] == pytest.approx(0.15)
    err = invert_transform(x_true) @ res.cam2flange     # error, camera frame
    assert motion_size(err)[1] < 0.1
    # Across the optical axis the hand-eye translation is recovered to 0.5 mm. Along it,
    # for views orbiting one point at one distance d, an offset and a depth scale error
    # look alike (d * bias); their observable combination is recovered to 0.5 mm.
    assert np.linalg.norm(err[:2, 3]) < 0.0005, err[:3, 3]
    d = 0.5  # the simulated standoff, metres
    assert abs(err[2, 3] - d * (res.depth_scale_factor - 1.003)) < 0.0005, (err[:3, 3], res.depth_scale_factor)
    assert abs(res.depth_scale_factor - 1.003) < 0.0015
    assert max(res.info["calibration"]["std_translation_m"]) < 0.005
    cal = res.info["calibration"]
    assert cal["status"] == "recalibrate" and cal["applied"] is True
    assert cal["correction_translation_m"] == pytest.approx(injected[0], abs=0.0005)
    assert res.camera.depth_scale == pytest.approx(scan.camera.depth_scale * res.depth_scale_factor)
    # cam2base = flange2base @ the one corrected hand-eye, every frame.
    for k, f in enumerate(scan.frames):
        np.testing.assert_allclose(res.cam2base[k], f.flange2base @ res.cam2flange, atol=1e-12)
    json.dumps(res.info)  # JSON-ready for metrics.json


def test_hybrid_is_a_registered_pose_source(harsh_views):
    assert {"robot", "odometry", "hybrid"} <= set(POSE_SOURCES)
    scan = read_scan(harsh_views)
    scan = dataclasses.replace(scan, frames=scan.frames[:4])
    colors, depths = FrameLoader(scan).result()
    cfg = dataclasses.replace(RunConfig(poses="hybrid"), hybrid=dataclasses.replace(CFG, pair_max_deg=50.0))
    res = camera_poses("hybrid", scan, colors, depths, cfg)
    assert res.frames == (0, 1, 2, 3) and res.cam2base.shape == (4, 4, 4) and "calibration" in res.info


def test_hybrid_without_usable_pairs_fails_clearly(harsh_views):
    scan = read_scan(harsh_views)
    colors, depths = FrameLoader(scan).result()
    depths = [np.zeros_like(d) if i % 2 else d for i, d in enumerate(depths)]
    with pytest.raises(OdometryFailedError, match=r"hybrid: only \d+ of \d+ frame pairs.*no depth"):
        hybrid_camera_poses(scan, colors, depths, dataclasses.replace(CFG, min_pairs=4))


def test_hybrid_config_checks():
    with pytest.raises(ConfigError, match="hybrid.pair_min_deg"):
        HybridConfig(pair_min_deg=50, pair_max_deg=40).check()
    with pytest.raises(ConfigError, match="hybrid.stride_px"):
        HybridConfig(stride_px=3).check()
