"""Hand-eye calibration on synthetic views with a known cam2flange."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cadless.errors import InputError
from cadless.geometry import invert_transform, look_at, make_transform, rotation_angle_rad, rotvec_to_matrix
from cadless.poses.calibrate import (
    METHODS,
    TargetConfig,
    apply_cam2flange,
    calibrate_hand_eye,
    calibrate_scan_folder,
    random_rotation,
)

CAM2FLANGE = make_transform(rotvec_to_matrix([0.02, -0.03, 1.55]), [0.032, -0.061, 0.045])
# The board lies on the table, its z axis into the table (OpenCV's board frame: the camera
# looks at it from its -z side).
TARGET2BASE = make_transform(rotvec_to_matrix([0.0, 0.0, 0.3]) @ rotvec_to_matrix([np.pi, 0.0, 0.0]),
                             [0.55, 0.1, 0.0])


def views(n: int, rng: np.random.Generator, distance_m: float = 0.45):
    """Camera poses looking at the target from varied directions; returns cam2base (n, 4, 4)."""
    centre = TARGET2BASE[:3, 3] + TARGET2BASE[:3, :3] @ [0.105, 0.075, 0.0]  # the board's centre
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 1.5
        eye = centre + d / np.linalg.norm(d) * distance_m
        c = look_at(eye, centre + rng.normal(scale=0.02, size=3), up=(1, 0, 0))
        c[:3, :3] = c[:3, :3] @ rotvec_to_matrix([0, 0, rng.uniform(-0.6, 0.6)])
        out.append(c)
    return np.array(out)


def noisy(m: np.ndarray, rng, deg: float, mm: float) -> np.ndarray:
    out = m.copy()
    out[:3, :3] = random_rotation(rng, np.radians(deg)) @ m[:3, :3]
    d = rng.normal(size=3)
    out[:3, 3] += d / np.linalg.norm(d) * mm * 1e-3
    return out


def test_noise_free_all_methods():
    rng = np.random.default_rng(0)
    cam2base = views(15, rng)
    f2b = np.array([c @ invert_transform(CAM2FLANGE) for c in cam2base])
    t2c = np.array([invert_transform(c) @ TARGET2BASE for c in cam2base])
    res = calibrate_hand_eye(f2b, t2c)
    for m in METHODS:
        assert np.allclose(res.by_method[m], CAM2FLANGE, atol=1e-6), m
    assert res.residuals["rms_translation_mm"] < 1e-3


def test_noisy_15_views_within_2mm_0p2deg():
    """Must-reach: 0.1 deg / 0.5 mm noise on robot and target poses, 15 views -> 2 mm / 0.2 deg."""
    rng = np.random.default_rng(1)
    cam2base = views(15, rng)
    f2b = np.array([noisy(c @ invert_transform(CAM2FLANGE), rng, 0.1, 0.5) for c in cam2base])
    t2c = np.array([noisy(invert_transform(c) @ TARGET2BASE, rng, 0.1, 0.5) for c in cam2base])
    res = calibrate_hand_eye(f2b, t2c, "park")
    err_mm = np.linalg.norm(res.cam2flange[:3, 3] - CAM2FLANGE[:3, 3]) * 1e3
    err_deg = np.degrees(rotation_angle_rad(res.cam2flange, CAM2FLANGE))
    assert err_mm < 2.0 and err_deg < 0.2, (err_mm, err_deg)
    assert set(res.agreement["translation_mm"]) == set(METHODS)  # reported; Tsai/Andreff scatter more
    assert 0.2 < res.residuals["rms_translation_mm"] < 5.0


def test_too_few_views():
    with pytest.raises(InputError, match="at least 3 views"):
        calibrate_hand_eye(np.stack([np.eye(4)] * 2), np.stack([np.eye(4)] * 2))


def render_charuco(target: TargetConfig, k: np.ndarray, target2cam: np.ndarray, w: int, h: int) -> np.ndarray:
    """Render the board (plane z = 0 of the target frame) into the camera by a homography."""
    import cv2

    px_per_m = 4000.0
    bw, bh = int(target.squares_x * target.square_m * px_per_m), int(target.squares_y * target.square_m * px_per_m)
    board_img = target.charuco_board().generateImage((bw, bh), marginSize=0)
    # board image pixel (u, v) -> target-frame metres (x = u / s, y = v / s): OpenCV's board
    # frame has its origin at the top-left corner, x right, y down the image.
    s = np.diag([1 / px_per_m, 1 / px_per_m, 1.0])
    hmat = k @ np.column_stack([target2cam[:3, 0], target2cam[:3, 1], target2cam[:3, 3]]) @ s
    img = cv2.warpPerspective(board_img, hmat, (w, h), flags=cv2.INTER_AREA, borderValue=128)
    return np.repeat(img[..., None], 3, axis=2)


def test_charuco_rendered_views_end_to_end(tmp_path):
    """Synthetic images of a ChArUco board -> detection -> cam2flange, written and applied."""
    from cadless.scan.folder import CameraIntrinsics, ScanWriter, read_scan

    target = TargetConfig("charuco", 7, 5, 0.03, 0.022)
    cam = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, 1000.0, "synthetic")
    k = cam.matrix()
    rng = np.random.default_rng(2)
    cam2base = views(12, rng, distance_m=0.4)
    with ScanWriter(tmp_path / "calib", cam, np.eye(4)) as w:
        for c in cam2base:
            t2c = invert_transform(c) @ TARGET2BASE
            w.add_frame(render_charuco(target, k, t2c, 640, 480), np.zeros((480, 640), np.uint16),
                        flange2base=c @ invert_transform(CAM2FLANGE))
    with ScanWriter(tmp_path / "scan", cam, np.eye(4)) as w:
        w.add_frame(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.uint16), flange2base=np.eye(4))
    res = calibrate_scan_folder(tmp_path / "calib", target, "park", apply_to=[tmp_path / "scan"])
    assert np.linalg.norm(res.cam2flange[:3, 3] - CAM2FLANGE[:3, 3]) < 2e-3
    assert np.degrees(rotation_angle_rad(res.cam2flange, CAM2FLANGE)) < 0.2
    doc = json.loads((tmp_path / "calib" / "cam2flange.json").read_text())
    assert doc["format"] == "cadless-cam2flange" and len(doc["frames_used"]) >= 10
    assert np.allclose(read_scan(tmp_path / "scan").cam2flange, res.cam2flange)


def test_apply_keeps_previous(tmp_path):
    from cadless.scan.folder import CameraIntrinsics, ScanWriter

    cam = CameraIntrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)
    with ScanWriter(tmp_path / "scan", cam, np.eye(4)) as w:
        w.add_frame(np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8), np.uint16), flange2base=np.eye(4))
    apply_cam2flange(tmp_path / "scan", CAM2FLANGE, "x.json")
    doc = json.loads((tmp_path / "scan" / "scan.json").read_text())
    assert doc["cam2flange_previous"] == np.eye(4).tolist() and doc["hand_eye"]["source"] == "x.json"


def test_wrong_target_is_refused(tmp_path):
    """A chessboard search on ChArUco images finds corners but gives nonsense: refused, nothing written."""
    from cadless.cli import main
    from cadless.scan.folder import CameraIntrinsics, ScanWriter

    target = TargetConfig("charuco", 7, 5, 0.03, 0.022)
    cam = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, 1000.0, "synthetic")
    cam2base = views(6, np.random.default_rng(3), distance_m=0.4)
    with ScanWriter(tmp_path / "calib", cam, np.eye(4)) as w:
        for c in cam2base:
            w.add_frame(render_charuco(target, cam.matrix(), invert_transform(c) @ TARGET2BASE, 640, 480),
                        np.zeros((480, 640), np.uint16), flange2base=c @ invert_transform(CAM2FLANGE))
    assert main(["calibrate", str(tmp_path / "calib"), "--target", "chessboard", "--square-mm", "30"]) == 1
    assert not (tmp_path / "calib" / "cam2flange.json").exists()
