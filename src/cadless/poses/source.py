"""The pose-source registry: ``--poses NAME`` picks how camera poses are obtained.

A pose source is a function ``(scan, colors, depths, options) -> PoseResult`` registered
in :data:`POSE_SOURCES` with :func:`register_pose_source`; a new source is one new file
plus one registration line (the command line's ``--poses`` choices and the run
configuration's check come from the registry). ``options`` are the pose stages' own
settings (:class:`PoseOptions`), not the whole run configuration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cadless.camera import CameraIntrinsics
from cadless.poses.hybrid import HybridConfig, hybrid_camera_poses
from cadless.poses.odometry import OdometryConfig, odometry_camera_poses
from cadless.poses.robot import robot_camera_poses
from cadless.scan.folder import Scan

#: JSON-ready values (what a source reports for ``metrics.json`` and ``poses.json``).
Info = dict[str, object]
#: The decoded frames of a scan, in order (decoded on demand while a source walks them).
Frames = Sequence[np.ndarray]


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
    camera : CameraIntrinsics or None
        Corrected intrinsics (e.g. a depth scale the source estimated) that fusion must
        use instead of the scan's; None keeps the scan's.
    used : str
        The source that produced the poses (``auto`` picks ``hybrid`` or ``robot``).
    per_frame : list of dict or None
        For ``poses.json``: quality figures of each frame in ``frames`` (JSON-ready).
    """

    cam2base: np.ndarray
    frames: tuple[int, ...]
    info: Info = field(default_factory=dict)
    camera: CameraIntrinsics | None = None
    used: str = "robot"
    per_frame: list[Info] | None = None


@dataclass(frozen=True)
class PoseOptions:
    """The settings pose sources read (the ``odometry`` and ``hybrid`` sections of the run
    configuration, and its seed)."""

    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    seed: int = 0


PoseSource = Callable[[Scan, Frames, Frames, PoseOptions], PoseResult]


@dataclass(frozen=True)
class PoseSourceEntry:
    """A registered pose source.

    Attributes
    ----------
    run : PoseSource
    robot_poses : bool
        Whether its poses are the robot's (up to a sub-millimetre correction), so that the
        working volume can be inferred from the robot poses alongside the imports.
    """

    run: PoseSource
    robot_poses: bool = False


def _robot(scan: Scan, colors: Frames, depths: Frames, opt: PoseOptions) -> PoseResult:
    return PoseResult(robot_camera_poses(scan), tuple(range(len(scan.frames))), {}, used="robot")


def _odometry(scan: Scan, colors: Frames, depths: Frames, opt: PoseOptions) -> PoseResult:
    cam2base, frames, info = odometry_camera_poses(scan, colors, depths, opt.odometry)
    per_frame = info.pop("per_frame", None)
    return PoseResult(cam2base, frames, info, used="odometry", per_frame=per_frame)


def _hybrid(scan: Scan, colors: Frames, depths: Frames, opt: PoseOptions) -> PoseResult:
    res = hybrid_camera_poses(scan, colors, depths, opt.hybrid, rng=opt.seed)
    return PoseResult(res.cam2base, tuple(range(len(scan.frames))), res.info, res.camera,
                      used="hybrid" if res.applied else "robot", per_frame=res.per_frame)


def _auto(scan: Scan, colors: Frames, depths: Frames, opt: PoseOptions) -> PoseResult:
    """The sensible source for the scan, and why: ``hybrid`` where every frame has a robot
    pose and the images pin the calibration down, else ``robot``; ``odometry`` when only
    the first frame has a pose; the recorded poses of a dataset (no robot) as they are."""
    posed = sum(f.flange2base is not None for f in scan.frames)
    if posed < len(scan.frames):
        res = _odometry(scan, colors, depths, opt)
        why = f"only {posed} of {len(scan.frames)} frames carry a robot pose: the images give the others"
        return dataclasses.replace(res, info={**res.info, "used": "odometry", "why": why})
    if scan.robot_model is None:
        res = _robot(scan, colors, depths, opt)
        why = "the scan records no robot (a dataset): its own camera poses are used as they are"
        return dataclasses.replace(res, info={"used": "robot", "why": why})
    res = hybrid_camera_poses(scan, colors, depths, opt.hybrid, rng=opt.seed)
    cal = res.info["calibration"]
    used = "hybrid" if res.applied else "robot"
    why = (f"the calibration is observable and consistent ({cal['message']})" if res.applied
           else f"the images do not pin the calibration down ({cal['reason']})")
    info = {**res.info, "used": used, "why": why}
    return PoseResult(res.cam2base, tuple(range(len(scan.frames))), info, res.camera, used=used,
                      per_frame=res.per_frame)


#: Pose sources by name (``--poses``).
POSE_SOURCES: dict[str, PoseSourceEntry] = {
    "auto": PoseSourceEntry(_auto, robot_poses=True),
    "robot": PoseSourceEntry(_robot, robot_poses=True),
    "odometry": PoseSourceEntry(_odometry),
    "hybrid": PoseSourceEntry(_hybrid, robot_poses=True),
}


def register_pose_source(name: str, run: PoseSource, robot_poses: bool = False) -> None:
    """Register pose source ``name`` (see :class:`PoseSourceEntry`)."""
    POSE_SOURCES[name] = PoseSourceEntry(run, robot_poses)


def camera_poses(name: str, scan: Scan, colors: Frames, depths: Frames, options: PoseOptions) -> PoseResult:
    """Run pose source ``name`` (a key of :data:`POSE_SOURCES`)."""
    return POSE_SOURCES[name].run(scan, colors, depths, options)
