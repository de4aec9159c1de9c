"""Shared test fixtures: tiny synthetic scans with known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from cadless.geometry import look_at
from cadless.scan.folder import CameraIntrinsics, ScanWriter

SMALL_CAMERA = CameraIntrinsics(width=160, height=120, fx=115.0, fy=115.0, cx=79.5, cy=59.5,
                                depth_scale=10000.0, model="test")


@pytest.fixture
def small_camera() -> CameraIntrinsics:
    return SMALL_CAMERA


def plane_depth(camera: CameraIntrinsics, cam2base: np.ndarray, height_m: float = 0.0) -> np.ndarray:
    """Exact depth (metres, along optical z) of the plane z = height_m seen by the camera."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    r = rays @ cam2base[:3, :3].T                      # ray directions in base, per unit optical z
    o = cam2base[:3, 3]
    t = (height_m - o[2]) / r[..., 2]
    return np.where(t > 0, t, 0.0)


@pytest.fixture
def plane_scan(tmp_path):
    """A 3-view scan of a flat textured table at z = 0 (no workpiece), identity hand-eye."""
    cams = [look_at([0.0, -0.45 + dx, 0.5], [0.0, -0.45, 0.0], up=(0, 1, 0)) for dx in (-0.05, 0.0, 0.05)]
    out = tmp_path / "scan"
    rng = np.random.default_rng(0)
    with ScanWriter(out, SMALL_CAMERA, np.eye(4)) as w:
        for i, c in enumerate(cams):
            d = plane_depth(SMALL_CAMERA, c)
            color = rng.integers(0, 255, (SMALL_CAMERA.height, SMALL_CAMERA.width, 3), dtype=np.uint8)
            w.add_frame(color, np.round(d * 10000).astype(np.uint16), time_s=float(i), flange2base=c)
    return out, cams
