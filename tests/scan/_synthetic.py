"""Tiny synthetic RGB-D views (a textured plane seen from 3 poses) for the import tests."""

from __future__ import annotations

import numpy as np

from cadless.geometry import look_at

W, H, FX, CX, CY = 64, 48, 50.0, 31.5, 23.5


def views(n: int = 3):
    """(cam2world, colour RGB uint8, depth metres) for ``n`` views of the plane z = 0."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        c2w = look_at([0.02 * i, 0.0, 0.6], [0.0, 0.0, 0.0], up=(0, 1, 0))
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([(u - CX) / FX, (v - CY) / FX, np.ones_like(u)], -1) @ c2w[:3, :3].T
        t = -c2w[2, 3] / rays[..., 2]
        color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        out.append((c2w, color, t))
    return out


def write_png(path, img_rgb_or_depth) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    img = img_rgb_or_depth[..., ::-1] if img_rgb_or_depth.ndim == 3 else img_rgb_or_depth
    assert cv2.imwrite(str(path), np.ascontiguousarray(img))


def matrix_text(m) -> str:
    return "\n".join(" ".join(f"{v:.9f}" for v in row) for row in m) + "\n"
