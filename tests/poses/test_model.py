"""The frame-to-model tracking model (a TSDF of the tracked frames) against the true poses."""

from __future__ import annotations

import numpy as np
import pytest

from cadless import o3d_adapter as adapter
from cadless.geometry import invert_transform
from cadless.poses.model import TrackingModel, model_voxel_m, scan_median_depth_m


def _model(sweep, voxel_m):
    cam = sweep.scan.camera
    return TrackingModel(cam, 1, cam.width, cam.height, 1.5, voxel_m)


def test_the_model_renders_what_was_fused(sweep):
    # Frames 0-5 fused at their true poses; the model seen from frame 7's true pose shows
    # frame 7's surface (depth within a fraction of a millimetre, no half-voxel shift) and
    # its colours (0-255, as fused: Open3D's ray casting returns them divided by 255).
    world2true = invert_transform(sweep.cam2base_true[0])
    m = _model(sweep, 0.003)
    for i in range(6):
        m.integrate(adapter.odometry_frame(sweep.colors[i], sweep.depths[i], 1), world2true @ sweep.cam2base_true[i])
    r = m.render(world2true @ sweep.cam2base_true[7])
    d = r.depth.as_tensor().numpy()[..., 0].astype(float)
    c = r.color.as_tensor().numpy().astype(float)
    ok = (d > 0) & (sweep.depths[7] > 0)
    assert ok.mean() > 0.5
    dd_mm = (d[ok] - sweep.depths[7][ok]) / sweep.scan.camera.depth_scale * 1e3
    assert abs(np.median(dd_mm)) < 0.4, np.median(dd_mm)
    dc = np.abs(c[ok] - sweep.colors[7][ok].astype(float))
    assert np.median(dc) < 10 and c.max() > 50


def test_an_empty_model_renders_nothing(sweep):
    assert _model(sweep, 0.003).render(np.eye(4)) is None


def test_voxel_is_a_few_pixels_at_the_scan_depth(sweep):
    cam = sweep.scan.camera
    z = scan_median_depth_m(cam, sweep.depths)
    assert 0.2 < z < 1.0
    assert model_voxel_m(cam, 1, sweep.depths, 2.0, (0.0, 1.0)) == pytest.approx(2.0 * z / cam.fx)
    assert model_voxel_m(cam, 1, sweep.depths, 2.0, (0.0015, 0.008)) <= 0.008
