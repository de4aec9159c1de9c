"""The gap analysis's fast kernels against plain per-element references.

The space carving samples the depth image of a whole z slice of the grid at once (a
homography, OpenCV's ``warpPerspective``), the frontier's normals are smoothed from a
summed-volume table, and the patches are grouped with one sort; each must give what the
obvious per-voxel / per-label loop gives.
"""

from __future__ import annotations

import math

import numpy as np

from cadless.camera import CameraIntrinsics
from cadless.gaps.frontier import box_sums_at
from cadless.gaps.patches import components
from cadless.gaps.space import SpaceConfig, carve_space, empty_grid, grid_voxel_m
from cadless.geometry import AxisBox, look_at

CAMERA = CameraIntrinsics(width=96, height=72, fx=80.0, fy=82.0, cx=47.3, cy=35.6, depth_scale=4000.0, model="test")


def _reference_carve(depths, cam2base, box, cfg):
    """One projection per voxel centre and view, in float64 (what the kernel must equal)."""
    grid = empty_grid(box, grid_voxel_m(box, cfg))
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), axis=-1).reshape(-1, 3)
    centres = grid.centres_m(idx)
    free = np.zeros(len(centres), int)
    hit = np.zeros(len(centres), int)
    for depth, c2b in zip(depths, cam2base):
        b2c = np.linalg.inv(c2b)
        p = centres @ b2c[:3, :3].T + b2c[:3, 3]
        z = p[:, 2]
        zs = np.where(z > 1e-3, z, 1.0)
        u = np.rint(CAMERA.fx * p[:, 0] / zs + CAMERA.cx).astype(int)
        v = np.rint(CAMERA.fy * p[:, 1] / zs + CAMERA.cy).astype(int)
        ok = (z > 1e-3) & (u >= 0) & (u < CAMERA.width) & (v >= 0) & (v < CAMERA.height)
        d = np.zeros(len(z))
        d[ok] = depth[v[ok], u[ok]] / CAMERA.depth_scale
        ok &= d > 0
        margin = 0.5 * math.sqrt(3) * grid.voxel_m + cfg.pose_error_m + 3 * cfg.noise_m_per_m2 * d * d
        f = ok & (z < d - margin)
        free += f
        hit += ok & ~f & (z <= d + cfg.back_voxels * grid.voxel_m)
    return free.reshape(grid.shape), hit.reshape(grid.shape)


def test_carving_equals_the_per_voxel_projection():
    rng = np.random.default_rng(3)
    # Tilted views from several sides, one looking away so that part of the grid is behind it.
    eyes = [(0.05, -0.30, 0.35), (-0.25, 0.05, 0.30), (0.20, 0.22, 0.25), (0.0, 0.0, 0.45)]
    cam2base = [look_at(e, (0.0, 0.0, 0.02)) for e in eyes]
    cam2base.append(look_at((0.0, 0.0, 0.06), (0.0, 0.3, 0.5)))
    # Random depth (with holes) between 0.15 and 0.6 m, so every case occurs: free, surface, behind, no data.
    depths = [np.where(rng.random((72, 96)) < 0.15, 0, rng.uniform(600, 2400, (72, 96))).astype(np.uint16)
              for _ in cam2base]
    box = AxisBox((-0.08, -0.07, -0.01), (0.09, 0.06, 0.11))
    cfg = SpaceConfig(voxel_size_m=0.005)
    grid = carve_space(depths, np.array(cam2base), CAMERA, CAMERA.depth_scale, box, cfg)
    free, hit = _reference_carve(depths, np.array(cam2base), box, cfg)
    assert grid.shape == free.shape and free.max() >= 3 and hit.max() >= 1
    # Only centres that project within rounding of a pixel border may differ (float32 vs float64).
    assert (grid.free_views != free).mean() < 1e-3
    assert (grid.hit_views != hit).mean() < 1e-3


def test_box_sums_at_equal_the_explicit_box():
    rng = np.random.default_rng(0)
    a = rng.integers(-1, 2, (9, 7, 11)).astype(np.int8)
    index = np.argwhere(rng.random(a.shape) < 0.3)
    got = box_sums_at(a, index, 2)
    want = [int(a[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3, max(k - 2, 0):k + 3].astype(int).sum()) for i, j, k in index]
    assert got.tolist() == want


def test_components_equal_the_per_label_loop():
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 40, 500)
    ids = rng.permutation(2000)[:500]
    area = rng.random(500)
    got = components(ids, labels, area, 5.0)
    want = [ids[labels == lab] for lab in range(40) if area[labels == lab].sum() >= 5.0]
    assert len(got) == len(want) > 0 and all(np.array_equal(g, w) for g, w in zip(got, want))


def test_label_voxels_dense_table_equals_the_binary_search(monkeypatch):
    """The dense cell table and the binary search find the same neighbours: the same labels,
    duplicates included; and the labels are the 26-connected components."""
    from cadless.gaps import components as comp

    rng = np.random.default_rng(5)
    for n, span in ((3000, 40), (4000, 400)):
        idx = rng.integers(0, span, (n, 3))
        idx = np.vstack([idx, idx[:50], [[span + 5, span + 5, span + 5]]])   # duplicates, an isolated voxel
        dense = comp.label_voxels(idx)
        monkeypatch.setattr(comp, "DENSE_CELLS_PER_VOXEL", 0)
        monkeypatch.setattr(comp, "DENSE_MIN_CELLS", 0)
        searched = comp.label_voxels(idx)
        monkeypatch.undo()
        assert np.array_equal(dense, searched)
        assert np.array_equal(dense[n:n + 50], dense[:50])             # a duplicate shares its voxel's label
        assert dense[-1] == dense.max() and (dense == dense[-1]).sum() == 1
    few = np.array([[0, 0, 0], [1, 1, 1], [3, 3, 3], [4, 4, 4], [4, 4, 6]])  # corners touch; a gap splits
    assert comp.label_voxels(few).tolist() == [0, 0, 1, 1, 2]
