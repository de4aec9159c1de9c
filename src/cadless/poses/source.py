"""The pose-source registry: ``--poses NAME`` picks how camera poses are obtained.

A pose source is a function ``(scan, colors, depths, cfg) -> PoseResult``. New sources
(odometry, hybrid) are one new entry in :data:`POSE_SOURCES`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.scan.folder import Scan


@dataclass(frozen=True, eq=False)
class PoseResult:
    """Camera poses of every frame, plus what the source wants in ``metrics.json``.

    Attributes
    ----------
    cam2base : (N, 4, 4) float64
        Camera optical frame -> base frame for each frame used.
    frames : tuple of int
        Indices (into the scan) of the frames ``cam2base`` belongs to; a source may skip
        frames (and says so in ``info``).
    info : dict
        JSON-ready details (failures, residuals, calibration health, ...).
    """

    cam2base: np.ndarray
    frames: tuple[int, ...]
    info: dict[str, Any] = field(default_factory=dict)


PoseSource = Callable[[Scan, list, list, Any], PoseResult]


def _robot(scan: Scan, colors: list, depths: list, cfg: Any) -> PoseResult:
    from cadless.poses.robot import robot_camera_poses

    return PoseResult(robot_camera_poses(scan), tuple(range(len(scan.frames))), {})


POSE_SOURCES: dict[str, PoseSource] = {"robot": _robot}


def camera_poses(name: str, scan: Scan, colors: list, depths: list, cfg: Any) -> PoseResult:
    """Run pose source ``name`` (a key of :data:`POSE_SOURCES`)."""
    return POSE_SOURCES[name](scan, colors, depths, cfg)
