"""A rescan view counts a target up to the D415's grazing limit (75 deg), scored by its cosine."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cadless.camera import CameraIntrinsics
from cadless.gaps.nbv import Targets, ViewPlanConfig, visibility
from cadless.gaps.occlusion import Occlusion
from cadless.geometry import look_at

CAM = CameraIntrinsics(1280, 720, 924.0, 924.0, 639.5, 359.5)


def _flank_target() -> Targets:
    """One target on a vertical flank facing -y (a lying cylinder's side away from the robot)."""
    p = np.array([[0.0, -0.505, 0.035]])
    return Targets(p, np.array([[0.0, -1.0, 0.0]]), np.array([25e-6]), np.array([1.0]), np.zeros(1, np.int64),
                   np.array([0.002]))


def _view_from_elevation(el_deg: float, distance_m: float = 0.6) -> np.ndarray:
    """A camera on the flank's side, ``el_deg`` over the horizontal, looking at the target."""
    t = _flank_target().points_m[0]
    e = math.radians(el_deg)
    eye = t + distance_m * np.array([0.0, -math.cos(e), math.sin(e)])
    return look_at(eye, t, up=(0, 0, 1))[None]


def test_a_flank_seen_at_72_deg_counts_with_its_cosine():
    cams = np.concatenate([_view_from_elevation(72.0), _view_from_elevation(30.0), _view_from_elevation(78.0)])
    vis = visibility(_flank_target(), cams, CAM, (0.45, 3.0), Occlusion(), ViewPlanConfig())
    assert abs(vis[0, 0] - math.cos(math.radians(72.0))) < 1e-4    # 0.31
    assert abs(vis[1, 0] - math.cos(math.radians(30.0))) < 1e-4   # a squarer view scores 2.8 times more
    assert vis[2, 0] == 0.0                                         # beyond 75 deg: no depth
    # The old 70 deg margin took the flank as invisible from 72 deg.
    old = visibility(_flank_target(), cams, CAM, (0.45, 3.0), Occlusion(),
                     dataclasses.replace(ViewPlanConfig(), max_incidence_deg=70.0))
    assert old[0, 0] == 0.0
