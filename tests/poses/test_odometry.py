"""Pose source ``odometry``: short simulated sequences against the true poses, and failures."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cadless.errors import ConfigError, OdometryFailedError, ScanFormatError
from cadless.geometry import invert_transform, make_transform, rotvec_to_matrix
from cadless.poses.odometry import OdometryConfig, motion_size, odometry_camera_poses
from cadless.scan.folder import load_frame, read_scan
from cadless.scan.simulate import SimConfig, simulate

#: 320x180 test images: odometry at full (test) resolution.
CFG = OdometryConfig(stride_px=1)


def _relative_errors(cam2base, frames, truth):
    """(mm, deg) of each frame's pose relative to frame 0, estimate vs truth."""
    out = []
    for k, f in enumerate(frames):
        est = invert_transform(cam2base[0]) @ cam2base[k]
        true = invert_transform(truth[frames[0]]) @ truth[f]
        m, d = motion_size(invert_transform(true) @ est)
        out.append((m * 1e3, d))
    return np.array(out)


def test_odometry_follows_the_sweep(sweep):
    cam2base, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, CFG)
    assert frames == tuple(range(12)) and info["skipped_frames"] == [] and info["failures"] == []
    assert info["photometric"].startswith("highpass (auto")      # a cell at 0.5 m
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    # 12 frames x 14 mm = 154 mm of camera travel, tracked to ~1-2 mm at 320x180.
    assert err[:, 0].max() < 3.0, err
    assert err[:, 1].max() < 0.3, err
    # Anchored in the base frame by frame 0's robot pose (d415 hand-eye error 0.3 mm).
    assert np.allclose(cam2base[0], sweep.scan.frames[0].flange2base @ sweep.scan.cam2flange)
    assert info["keyframes"] >= 3 and 0.5 < info["fitness"]["min"] <= 1.0
    assert info["vs_robot"]["translation_m"]["max"] < 0.004   # robot poses recorded too: compared


def test_odometry_results_stay_rigid(sweep):
    cam2base, _, _ = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, CFG)
    r = cam2base[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max() < 1e-9
    assert np.allclose(np.linalg.det(r), 1.0)


def test_working_resolution_does_not_depend_on_the_sensor():
    # Keyframes ~640 px wide; leaves (when asked for coarser) never narrower than 320 px.
    cfg = OdometryConfig(leaf_stride_factor=2)
    assert [cfg.keyframe_stride(w) for w in (1280, 848, 640, 320)] == [2, 1, 1, 1]
    assert [cfg.leaf_stride(w) for w in (1280, 848, 640, 320)] == [4, 2, 2, 1]
    assert OdometryConfig().leaf_stride(1280) == 2
    assert OdometryConfig(stride_px=4, leaf_stride_factor=1).leaf_stride(1280) == 4


def test_raw_colour_follows_the_sweep_too(sweep):
    cfg = dataclasses.replace(CFG, photometric="raw")
    cam2base, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, cfg)
    assert frames == tuple(range(12)) and info["skipped_frames"] == [] and info["photometric"] == "raw"
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    assert err[:, 0].max() < 3.0 and err[:, 1].max() < 0.3, err
    assert info["model"] is None


def test_frame_to_model_tracks_the_sweep_less_precisely(sweep):
    # The option (off by default): every frame after the first aligned to the model and
    # fused into it. Measured less precise than frame-to-keyframe here (5.7 mm / 0.9 deg
    # at frame 10 against < 3 mm / 0.3 deg; docs/poses.md): the bound records that.
    cfg = dataclasses.replace(CFG, model=True, photometric="raw")
    cam2base, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, cfg)
    assert frames == tuple(range(12)) and info["skipped_frames"] == []
    assert info["attempts"].get("model", 0) >= 9 and info["model"]["frames"] == 12
    assert "frame-to-model" in info["method"]
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    assert err[:, 0].max() < 8.0 and err[:, 1].max() < 1.5, err


def test_highpass_colour_is_the_lighting_free_intensity():
    from cadless.poses.consistency import highpass_gray
    from cadless.poses.odometry import highpass_color

    y, x = np.mgrid[0:60, 0:80]
    shading = 60 + 2 * x                                   # a light's smooth gradient
    texture = 20 * ((x // 4 + y // 4) % 2)                 # a 4-pixel checker
    color = np.repeat((shading + texture).astype(np.uint8)[..., None], 3, axis=2)
    out = highpass_color(color)
    assert out.dtype == np.uint8 and out.shape == color.shape and (out[..., 0] == out[..., 2]).all()
    inner = (slice(16, -16), slice(16, -16))              # away from the filter's border
    assert np.abs(out[..., 0].astype(float) - (128 + 255 * highpass_gray(color)))[inner].max() <= 0.5
    # The gradient is gone: the checker's two levels stay 20 grey levels apart about 128.
    assert abs(float(np.median(out[..., 0][inner])) - 128) <= 11
    assert np.ptp(out[..., 0][inner]) <= 22


def test_leaves_refined_when_imprecise(sweep):
    # Every leaf refused (its correlation never reaches 1.01): each is re-aligned at the
    # keyframes' resolution; the result matches tracking every frame at that resolution.
    strict = dataclasses.replace(CFG, leaf_min_correlation=1.01)
    cam2base, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, strict)
    every = dataclasses.replace(CFG, leaf_stride_factor=1)
    cam2base_every, _, info_every = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, every)
    assert info_every["leaf_resolution_px"] == info_every["resolution_px"] == [320, 180]
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    err_every = _relative_errors(cam2base_every, frames, sweep.cam2base_true)
    assert err[:, 0].max() < 3.0 and abs(err[:, 0].mean() - err_every[:, 0].mean()) < 0.5


def test_pose_graph_option_runs(sweep):
    cfg = dataclasses.replace(CFG, loop_closure=True, loop_max_deg=30.0)
    cam2base, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, cfg)
    assert info["loop_closures"]["tried"] >= 1
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    assert err[:, 0].max() < 3.0 and err[:, 1].max() < 0.3


@pytest.fixture(scope="module")
def elsewhere(tmp_path_factory):
    """A view of another part of the table (workpiece moved 0.35 m): no common texture."""
    out = tmp_path_factory.mktemp("elsewhere") / "scan"
    simulate(out, SimConfig(views=5, image_scale=0.25, position_m=(0.3, -0.45), seed=1), progress=False)
    scan = read_scan(out)
    return load_frame(scan, 0)


def test_frames_without_overlap_fail_naming_the_pair(sweep, elsewhere):
    scan = dataclasses.replace(sweep.scan, frames=sweep.scan.frames[:2])
    colors, depths = [sweep.colors[0], elsewhere[0]], [sweep.depths[0], elsewhere[1]]
    with pytest.raises(OdometryFailedError, match=r"odometry frames 1 -> 0: "):
        odometry_camera_poses(scan, colors, depths, dataclasses.replace(CFG, on_failure="error"))
    # By default the frame is dropped, named, and nothing else is fused.
    _, frames, info = odometry_camera_poses(scan, colors, depths, CFG)
    assert frames == (0,) and info["skipped_frames"] == [1] and info["failures"][0]["frames"] == [1, 0]


def test_a_frame_without_overlap_is_skipped_when_allowed(sweep, elsewhere):
    colors, depths = list(sweep.colors), list(sweep.depths)
    colors[6], depths[6] = elsewhere
    cam2base, frames, info = odometry_camera_poses(sweep.scan, colors, depths,
                                                   dataclasses.replace(CFG, on_failure="skip"))
    assert 6 not in frames and info["skipped_frames"] == [6] and info["failures"][0]["frames"][0] == 6
    err = _relative_errors(cam2base, frames, sweep.cam2base_true)
    assert err[:, 0].max() < 3.0


def test_a_frame_with_no_depth_is_named(sweep):
    depths = list(sweep.depths)
    depths[4] = np.zeros_like(depths[4])
    with pytest.raises(OdometryFailedError, match=r"frames 4 -> \d+: frame 4 has no depth"):
        odometry_camera_poses(sweep.scan, sweep.colors, depths, dataclasses.replace(CFG, on_failure="error"))
    _, frames, info = odometry_camera_poses(sweep.scan, sweep.colors, depths,
                                            dataclasses.replace(CFG, on_failure="skip"))
    assert 4 not in frames and len(frames) == 11


def test_too_many_failures_in_a_row_is_an_error(sweep):
    depths = list(sweep.depths)
    for i in (3, 4, 5):
        depths[i] = np.zeros_like(depths[i])
    with pytest.raises(OdometryFailedError, match="in a row"):
        odometry_camera_poses(sweep.scan, sweep.colors, depths,
                              dataclasses.replace(CFG, on_failure="skip", max_skipped=2))


def test_no_first_frame_pose_is_named(sweep):
    f0 = dataclasses.replace(sweep.scan.frames[0], flange2base=None)
    scan = dataclasses.replace(sweep.scan, frames=(f0,) + sweep.scan.frames[1:])
    with pytest.raises(ScanFormatError, match=r"frames\[0\].*first frame's robot pose"):
        odometry_camera_poses(scan, sweep.colors, sweep.depths, CFG)


def test_only_the_first_frame_needs_a_pose(sweep):
    frames = (sweep.scan.frames[0],) + tuple(dataclasses.replace(f, flange2base=None) for f in sweep.scan.frames[1:6])
    scan = dataclasses.replace(sweep.scan, frames=frames)
    cam2base, used, _ = odometry_camera_poses(scan, sweep.colors[:6], sweep.depths[:6], CFG)
    assert used == tuple(range(6))


def test_motion_size_and_config_checks():
    t = make_transform(rotvec_to_matrix([0.0, 0.0, np.radians(3.0)]), [0.003, 0.004, 0.0])
    m, d = motion_size(t)
    assert m == pytest.approx(0.005) and d == pytest.approx(3.0)
    for bad in ({"stride_px": 3}, {"method": "icp"}, {"on_failure": "ignore"}, {"min_overlap": 1.5},
                {"leaf_stride_factor": 3}, {"depth_max_m": -1.0}, {"photometric": "gray"},
                {"model_voxel_px": 0.0}):
        with pytest.raises(ConfigError, match="odometry."):
            OdometryConfig(**bad).check()


def test_highpass_gray_is_intensity_minus_its_local_mean():
    import cv2

    from cadless.poses.consistency import highpass_gray

    color = np.random.default_rng(3).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    g = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY).astype(np.float64) / 255.0
    expected = g - cv2.blur(g, (31, 31))
    out = highpass_gray(color)
    assert out.dtype == np.float32 and out.shape == (40, 60)
    assert np.abs(out - expected).max() < 1e-6


def test_a_singular_odometry_system_is_a_failed_pair_not_a_crash():
    from cadless import o3d_adapter as adapter
    from cadless.scan.sensor import get_mode

    cam = get_mode((848, 480)).scaled(0.125).intrinsics()
    depth = np.zeros((cam.height, cam.width), np.uint16)
    depth[:2, :2] = 5000                   # four valid pixels: nothing to solve 6 DoF with
    color = np.full((cam.height, cam.width, 3), 128, np.uint8)
    img = adapter.odometry_frame(color, depth, 1)
    s2t, fit, rmse = adapter.rgbd_odometry_source2target(img, img, adapter.odometry_intrinsic_tensor(cam, 1),
                                                         np.eye(4), cam.depth_scale, 2.0)
    assert fit == 0.0 and not np.isfinite(s2t).all()


def test_depth_range_comes_from_the_scan(sweep):
    from cadless.poses.odometry import scan_depth_max_m

    d = scan_depth_max_m(sweep.scan, sweep.depths)
    z = np.concatenate([x[x > 0] for x in sweep.depths]) / sweep.scan.camera.depth_scale
    assert np.percentile(z, 99) < d < 1.3 * z.max()
    _, _, info = odometry_camera_poses(sweep.scan, sweep.colors, sweep.depths, CFG)
    assert info["depth_max_m"] == pytest.approx(d, abs=1e-4) and "scan" in info["depth_max_source"]


def test_same_scan_same_poses_bitwise(sweep, tmp_path):
    """Open3D's reductions are pinned to one thread at import: two processes, same poses."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, json, dataclasses; "
            "from cadless.scan.folder import read_scan, load_frame; "
            "from cadless.poses.odometry import OdometryConfig, odometry_camera_poses; "
            "scan = read_scan(sys.argv[1]); scan = dataclasses.replace(scan, frames=scan.frames[:8]); "
            "cd = [load_frame(scan, i) for i in range(8)]; "
            "c, f, info = odometry_camera_poses(scan, [x[0] for x in cd], [x[1] for x in cd], "
            "OdometryConfig(stride_px=1)); np.save(sys.argv[2], c)")
    outs = []
    for k in range(2):
        out = tmp_path / f"poses{k}.npy"
        subprocess.run([sys.executable, "-c", code, str(sweep.scan.root), str(out)], check=True, timeout=120)
        outs.append(np.load(out))
    assert np.array_equal(outs[0], outs[1])
