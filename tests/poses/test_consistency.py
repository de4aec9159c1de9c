"""Multi-view agreement of depth maps: projective association and point-to-plane residuals."""

from __future__ import annotations

import numpy as np
import pytest

from cadless.geometry import make_transform
from cadless.poses.consistency import (
    associate,
    bilinear,
    cross3,
    depth_view,
    point_to_plane,
    predicted_overlap,
    sample_pixels,
    view_agreement,
)
from cadless.scan.folder import CameraIntrinsics, FrameLoader, read_scan

CAM = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5, 10000.0)


def _plane_depth(normal_cam, distance_m, camera=CAM):
    """Depth (scan units) of the plane n . p = d seen by ``camera``."""
    n = np.asarray(normal_cam, float) / np.linalg.norm(normal_cam)
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1)
    z = distance_m / (rays @ n)
    return np.where(z > 0, np.rint(z * camera.depth_scale), 0).astype(np.uint16), n


def test_depth_view_normals_of_a_tilted_plane():
    depth, n = _plane_depth([0.3, -0.2, 1.0], 0.5)
    view = depth_view(depth, CAM, stride_px=2)
    normals = view.normals_cam[view.valid]
    assert view.valid.mean() > 0.9
    # Normals face the camera: -n for the plane n . p = 0.5 in front of it.
    np.testing.assert_allclose(np.median(normals, axis=0), -n, atol=2e-3)
    assert np.percentile(normals @ -n, 5) > 0.998    # 0.1 mm depth steps: ~3 deg at worst


def test_depth_view_drops_normals_at_depth_jumps():
    depth = np.full((240, 320), 5000, np.uint16)
    depth[:, 160:] = 6000                     # 0.5 m | 0.6 m: a silhouette
    view = depth_view(depth, CAM, stride_px=2)
    cols = np.flatnonzero(~view.valid[60])
    assert 79 in cols or 80 in cols           # the jump between grid columns 79 and 80
    assert view.valid[60, 10:70].all() and view.valid[60, 90:150].all()


def test_self_association_has_zero_residual_and_a_shift_is_measured():
    depth, n = _plane_depth([0.0, 0.0, 1.0], 0.5)
    view = depth_view(depth, CAM, stride_px=2)
    idx = sample_pixels(view, 500, np.random.default_rng(0))
    m = associate(view, view, np.eye(4), idx, 0.005)
    assert len(m) > 400
    np.testing.assert_allclose(point_to_plane(m, np.eye(4)), 0.0, atol=1e-9)
    shift = make_transform(translation=(0.001, -0.002, 0.003))   # 3 mm away from the camera
    m = associate(view, view, shift, idx, 0.005)
    r = point_to_plane(m, shift)
    np.testing.assert_allclose(r, -0.003, atol=1e-6)           # normal faces the camera (-z)
    m = associate(view, view, make_transform(translation=(0, 0, 0.01)), idx, 0.005)
    assert len(m) == 0                                          # beyond the gate: no match


def test_bilinear_and_cross3_against_definitions():
    rng = np.random.default_rng(1)
    grid = rng.normal(size=(5, 7, 2))
    u, v = 2.25, 3.5
    flat = np.array([3 * 7 + 2])
    got = bilinear(grid, flat, 7, np.array([u - 2]), np.array([v - 3]))[0]
    top = grid[3, 2] * 0.75 + grid[3, 3] * 0.25
    bot = grid[4, 2] * 0.75 + grid[4, 3] * 0.25
    np.testing.assert_allclose(got, 0.5 * top + 0.5 * bot)
    a, b = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b))


@pytest.fixture(scope="module")
def views_8(harsh_views):
    scan = read_scan(harsh_views)
    colors, depths = FrameLoader(scan).result()
    cam2base = np.stack([scan.cam2base(i) for i in range(len(scan))])
    return scan, cam2base, [depth_view(d, scan.camera, color=c) for d, c in zip(depths, colors)]


def test_predicted_overlap_of_the_scan_path(views_8):
    _, cam2base, views = views_8
    o = predicted_overlap(cam2base, views)
    sym = np.minimum(o, o.T)
    assert np.all(np.diag(o) == 0)
    # Neighbouring views along the path share most of what they see; the top view sees
    # what every side view sees of the top face and the table.
    assert np.all(sym[np.arange(1, 7), np.arange(2, 8)] > 0.4)
    assert np.all(sym[0, 1:] > 0.2)


def test_view_agreement_detects_a_pose_from_another_frame(views_8):
    scan, cam2base, views = views_8
    pairs = [(0, 1), (1, 2), (2, 3), (3, 4)]
    good = view_agreement(cam2base, views, pairs, gate_m=0.005)
    # The harsh preset's hand-eye error (0.8 mm) still leaves the views agreeing to ~1 mm,
    # showing the same texture where they overlap.
    assert all(p.agreement > 0.8 and p.median_residual_m < 0.0012 for p in good)
    assert all(p.texture_correlation > 0.6 for p in good)
    shifted = cam2base.copy()
    shifted[2] = cam2base[3]                 # frame 2 carries frame 3's pose
    bad = view_agreement(shifted, views, pairs, gate_m=0.005)
    # On a flat table the geometry agrees almost anywhere; the texture does not.
    assert bad[1].texture_correlation < 0.4 and bad[2].texture_correlation < 0.4
    assert bad[0].texture_correlation > 0.6 and bad[3].texture_correlation > 0.6
    # A 2 mm error of one pose across the table is a millimetre-level disagreement.
    moved = cam2base.copy()
    moved[2] = make_transform(translation=(0, 0, 0.002)) @ moved[2]    # 2 mm up: across the table
    before = view_agreement(cam2base, views, [(1, 2)], gate_m=0.005)[0]
    after = view_agreement(moved, views, [(1, 2)], gate_m=0.005)[0]
    assert after.median_residual_m > before.median_residual_m + 0.0004


def test_texture_is_unreliable_near_outlines_and_creases_only():
    color = np.full((240, 320, 3), 128, np.uint8)
    # A flat tilted plane (0.1 mm depth steps): reliable everywhere.
    depth, _ = _plane_depth([0.3, -0.2, 1.0], 0.5)
    view = depth_view(depth, CAM, stride_px=2, color=color)
    assert view.texture_reliable[view.valid].mean() > 0.99
    # A silhouette at full-size column 160 (grid column 80): unreliable within the
    # high-pass's reach (15 px = 7.5 grid px, plus the blur), reliable beyond.
    depth = np.full((240, 320), 5000, np.uint16)
    depth[:, 160:] = 6000
    rel = depth_view(depth, CAM, stride_px=2, color=color).texture_reliable[60]
    assert not rel[72:88].any()
    assert rel[:68].all() and rel[92:].all()
    # A crease (a roof of two planes 40 deg apart, no depth jump): the same.
    u = np.arange(320, dtype=float)
    x = (u - CAM.cx) / CAM.fx
    z = np.where(x < 0, 0.5 / (1 - 0.36 * x), 0.5 / (1 + 0.36 * x))   # planes z = 0.5 +- 0.36 x z
    depth = np.tile(np.rint(z * CAM.depth_scale).astype(np.uint16), (240, 1))
    rel = depth_view(depth, CAM, stride_px=2, color=color).texture_reliable[60]
    assert not rel[76:84].any()
    assert rel[:66].all() and rel[94:].all()
    # Without colour there is no texture and no mask.
    assert depth_view(depth, CAM, stride_px=2).texture_reliable is None
