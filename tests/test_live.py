"""The live run's decisions: when the TSDF being fused serves a new working-volume decision."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from cadless.fuse.config import FusionConfig
from cadless.geometry import AxisBox
from cadless.live import _covers, _expected_frames, _same


def _decision(lo, hi, voxel=0.0013, mode="table"):
    return SimpleNamespace(area=AxisBox(lo, hi), fusion=FusionConfig(voxel_size_m=voxel, trunc_voxel_multiplier=4.0),
                           choice=SimpleNamespace(mode=mode))


def test_a_volume_inside_the_fused_blocks_keeps_the_tsdf():
    block = 0.0013 * 8
    fused = _decision([-0.1, -0.1, -0.02], [0.1, 0.1, 0.1])
    assert _covers(fused, _decision([-0.09, -0.1, -0.02], [0.1, 0.095, 0.1]))        # smaller
    # Larger by less than a block, inside the same blocks: kept.
    lo = np.floor(-0.1 / block) * block
    assert _covers(fused, _decision([lo + 1e-6, -0.1, -0.02], [0.1, 0.1, 0.1]))
    assert not _covers(fused, _decision([lo - 1e-4, -0.1, -0.02], [0.1, 0.1, 0.1]))  # a new block
    assert not _covers(fused, _decision([-0.1, -0.1, -0.02], [0.1, 0.1, 0.1], voxel=0.002))  # another grid
    assert not _covers(fused, _decision([-0.1, -0.1, -0.02], [0.1, 0.1, 0.1], mode="scene"))
    assert _same(fused, _decision([-0.1, -0.1, -0.02], [0.1, 0.1, 0.1]))
    assert not _same(fused, _decision([-0.09, -0.1, -0.02], [0.1, 0.1, 0.1]))


def test_expected_frames_from_the_header():
    assert _expected_frames({"acquisition": {"views": 8}}) == 8
    assert _expected_frames({"acquisition": {"mode": "continuous", "frames": 100}}) == 100
    assert _expected_frames({"acquisition": {"views": True}}) is None
    assert _expected_frames({}) is None
