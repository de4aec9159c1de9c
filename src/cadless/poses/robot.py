"""Pose source ``robot``: camera poses from the robot's flange poses and the hand-eye.

``cam2base = flange2base @ cam2flange`` for every frame, with ``flange2base`` as the robot
reported it when the image was taken and ``cam2flange`` the hand-eye calibration.
"""

from __future__ import annotations

import numpy as np

from cadless.errors import ScanFormatError
from cadless.scan.folder import Scan


def robot_camera_poses(scan: Scan) -> np.ndarray:
    """Camera poses of every frame from the recorded flange poses.

    Parameters
    ----------
    scan : Scan
        A validated scan; every frame must carry ``flange2base`` (or ``joints_rad``).

    Returns
    -------
    cam2base : (N, 4, 4) float64
        Camera optical frame -> robot base frame, one per frame.

    Raises
    ------
    ScanFormatError
        Naming the first frame that has no robot pose.
    """
    missing = [f.index for f in scan.frames if f.flange2base is None]
    if missing:
        raise ScanFormatError(
            f"{scan.root / 'scan.json'} frames[{missing[0]}]: no flange2base or joints_rad; pose "
            f"source 'robot' needs a robot pose on every frame ({len(missing)} frames lack one; "
            "use --poses odometry for a free-hand scan)")
    flange2base = np.stack([f.flange2base for f in scan.frames])
    return flange2base @ scan.cam2flange


def acquisition_time_s(scan: Scan, speed_m_s: float = 0.1, stop_s: float = 0.5) -> float:
    """Estimated robot time to take the scan.

    Uses the scan's own record when it has one (``scan.json`` ``acquisition.estimated_time_s``,
    written by the simulator and by capture); otherwise the frame timestamps' span when
    frames carry ``time_s`` and are continuous; otherwise the flange path length at
    ``speed_m_s`` plus ``stop_s`` per view (stop-and-go, as in the papers).
    """
    acq = scan.meta.get("acquisition")
    if isinstance(acq, dict) and isinstance(acq.get("estimated_time_s"), (int, float)):
        return float(acq["estimated_time_s"])
    times = [f.time_s for f in scan.frames]
    if all(t is not None for t in times) and len(times) > 1 and max(times) > min(times):
        return float(max(times) - min(times))
    poses = [f.flange2base for f in scan.frames if f.flange2base is not None]
    length = sum(float(np.linalg.norm(b[:3, 3] - a[:3, 3])) for a, b in zip(poses, poses[1:]))
    return length / speed_m_s + stop_s * len(scan.frames)
