"""TSDF fusion and working-volume inference against exact synthetic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from cadless.errors import EmptyRegionError, InputError, ResourceLimitError
from cadless.fuse.tsdf import FusionConfig, TSDFVolume
from cadless.fuse.volume import infer_working_volume
from cadless.geometry import AxisBox
from cadless.scan.folder import load_frame, read_scan


def _frames(scan_dir):
    scan = read_scan(scan_dir)
    pairs = [load_frame(scan, i) for i in range(len(scan))]
    cams = np.stack([scan.cam2base(i) for i in range(len(scan))])
    return scan, [c for c, _ in pairs], [d for _, d in pairs], cams


def test_plane_is_reconstructed_within_a_tenth_of_a_mm(plane_scan):
    scan, colors, depths, cams = _frames(plane_scan[0])
    box = AxisBox([-0.1, -0.55, -0.03], [0.1, -0.35, 0.03])
    vol = TSDFVolume(scan.camera, FusionConfig(voxel_size_m=0.002), box)
    for c, d, t in zip(colors, depths, cams):
        vol.integrate(d, c, t)
    mesh = vol.extract_mesh()
    v = mesh.vertices_m
    assert len(v) > 1000
    block = 0.002 * 8  # whole blocks that intersect the volume are allocated, nothing further
    assert np.all(AxisBox(box.min_m - block, box.max_m + block).contains(v))
    err = np.abs(v[:, 2])
    inner = AxisBox(box.min_m + block, box.max_m - block).contains(v)  # the volume's rim is rougher
    assert err.mean() < 1e-4 and err[inner].max() < 2.5e-4  # 1/8 voxel
    # Normals face the cameras (up).
    assert np.median(mesh.normals[:, 2]) > 0.99
    # Blocks only inside the volume: at most the volume's footprint in blocks, 2 layers deep.
    assert vol.block_count <= (0.2 / 0.016 + 2) ** 2 * 6


def test_volume_limits_blocks(plane_scan):
    scan, colors, depths, cams = _frames(plane_scan[0])
    small = AxisBox([-0.02, -0.47, -0.03], [0.02, -0.43, 0.03])
    vol = TSDFVolume(scan.camera, FusionConfig(voxel_size_m=0.002), small)
    vol.integrate(depths[1], colors[1], cams[1])
    v = vol.extract_mesh().vertices_m
    block = 0.002 * 8
    assert v[:, 0].min() > -0.02 - block and v[:, 0].max() < 0.02 + block


def test_memory_guard_names_the_field(plane_scan):
    scan, *_ = _frames(plane_scan[0])
    with pytest.raises(ResourceLimitError, match=r"fusion: voxel size 0\.20 mm .*fusion\.max_memory_gb"):
        TSDFVolume(scan.camera, FusionConfig(voxel_size_m=0.0002, max_memory_gb=0.5),
                   AxisBox([-1, -1, -0.5], [1, 1, 0.5]))
    with pytest.raises(InputError, match="fusion.voxel_size_m"):
        TSDFVolume(scan.camera, FusionConfig(voxel_size_m=0.00001))


def test_empty_volume_is_an_error(plane_scan):
    scan, colors, depths, cams = _frames(plane_scan[0])
    vol = TSDFVolume(scan.camera, FusionConfig(voxel_size_m=0.002), AxisBox([5, 5, 5], [6, 6, 6]))
    assert vol.integrate(depths[0], colors[0], cams[0]) == 0
    with pytest.raises(EmptyRegionError, match="no depth fell inside the working volume"):
        vol.extract_mesh()


def test_working_volume_is_where_views_converge(plane_scan):
    scan, colors, depths, cams = _frames(plane_scan[0])
    res = infer_working_volume(cams, scan.camera, depths)
    assert res.method == "co-observed"  # nothing stands on this table
    box = res.box
    # The three views overlap around (0, -0.45) on the table; z spans the table.
    assert abs(box.center_m[0]) < 0.01 and abs(box.center_m[1] + 0.45) < 0.01
    assert box.min_m[2] < 0 < box.max_m[2]
    # One footprint is 0.70 m x 0.52 m; the views are centred 0.05 m apart in y. Seen by
    # 2 of 3 views is the middle footprint (0.52 m in y) plus 2 x 20 mm margin.
    assert 0.70 < box.size_m[0] < 0.76
    assert 0.52 < box.size_m[1] < 0.58


def test_views_that_do_not_overlap(plane_scan, small_camera):
    from cadless.geometry import look_at

    scan, colors, depths, cams = _frames(plane_scan[0])
    far = look_at([3.0, 3.0, 0.5], [3.0, 3.0, 0.0], up=(0, 1, 0))
    with pytest.raises(EmptyRegionError, match="no region is observed by 2 of the 2 views"):
        infer_working_volume(np.stack([cams[0], far]), scan.camera, [depths[0], depths[0] * 0])


def test_oblique_views_agree_to_a_twentieth_of_a_mm(tmp_path, small_camera):
    """Pixel-centre convention: seen at 50 deg, a half-pixel slip would put the plane ~1 mm off."""
    from synthetic_scenes import plane_depth

    from cadless.geometry import look_at

    cams = [look_at([0.3 * np.cos(a), 0.3 * np.sin(a), 0.35], [0.0, 0.0, 0.0]) for a in (0.0, 2.1, 4.2)]
    box = AxisBox([-0.08, -0.08, -0.03], [0.08, 0.08, 0.03])
    vol = TSDFVolume(small_camera, FusionConfig(voxel_size_m=0.002), box)
    color = np.full((small_camera.height, small_camera.width, 3), 128, np.uint8)
    for c in cams:
        d = np.round(plane_depth(small_camera, c) * small_camera.depth_scale).astype(np.uint16)
        vol.integrate(d, color, c)
    v = vol.extract_mesh().vertices_m
    inner = AxisBox(box.min_m + 0.016, box.max_m - 0.016).contains(v)
    assert inner.sum() > 1000
    # Nearest-pixel depth lookup leaves a staircase of up to ~1 mm at this tiny resolution
    # (4 mm pixels); its mean is zero only when pixel centres are handled right.
    assert abs(np.mean(v[inner, 2])) < 5e-5
