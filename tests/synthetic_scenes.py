"""Exact synthetic geometry for tests (a uniquely named module, importable from any test)."""

from __future__ import annotations

import numpy as np

from cadless.scan.folder import CameraIntrinsics


def plane_depth(camera: CameraIntrinsics, cam2base: np.ndarray, height_m: float = 0.0) -> np.ndarray:
    """Exact depth (metres, along optical z) of the plane z = height_m seen by the camera."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    r = rays @ cam2base[:3, :3].T                      # ray directions in base, per unit optical z
    o = cam2base[:3, 3]
    t = (height_m - o[2]) / r[..., 2]
    return np.where(t > 0, t, 0.0)
