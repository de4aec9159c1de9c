"""Several scan folders of one part as one scan (``cadless run SCAN --add SCAN2``).

The frames of the added scans follow those of the first, in order, and are fused with
the same pose source. The scans must come from the same camera (intrinsics, depth
scale) on the same robot with the same hand-eye calibration: a rescan taken after the
first scan, typically through ``cadless rescan`` and ``cadless simulate|capture --plan``.
Times of an added scan continue after the previous one's last frame. ``meta["merged"]``
records the folders and their frame counts; ``acquisition.estimated_time_s`` is the sum
(left to the run's own estimate when a scan has none).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from cadless.errors import ScanFormatError
from cadless.geometry import rotation_angle_rad
from cadless.scan.folder import Scan

#: Largest disagreement of the scans' hand-eye calibrations (metres, radians).
HAND_EYE_TOLERANCE_M = 1e-4
HAND_EYE_TOLERANCE_RAD = 1e-4
#: Intrinsics must agree to this (pixels; depth units per metre relative).
INTRINSICS_TOLERANCE_PX = 1e-3


def _check_compatible(first: Scan, other: Scan) -> None:
    where = f"{other.root / 'scan.json'}"
    a, b = first.camera, other.camera
    if (a.width, a.height) != (b.width, b.height):
        raise ScanFormatError(f"{where} camera: {b.width}x{b.height}, the first scan's is {a.width}x{a.height}; "
                              "merged scans must come from the same camera mode")
    if max(abs(a.fx - b.fx), abs(a.fy - b.fy), abs(a.cx - b.cx), abs(a.cy - b.cy)) > INTRINSICS_TOLERANCE_PX or \
            abs(a.depth_scale - b.depth_scale) > 1e-9 * max(a.depth_scale, 1.0):
        raise ScanFormatError(f"{where} camera: intrinsics or depth_scale differ from {first.root / 'scan.json'}")
    dt = float(np.linalg.norm(first.cam2flange[:3, 3] - other.cam2flange[:3, 3]))
    da = rotation_angle_rad(first.cam2flange, other.cam2flange)
    if dt > HAND_EYE_TOLERANCE_M or da > HAND_EYE_TOLERANCE_RAD or first.hand_eye_given != other.hand_eye_given:
        raise ScanFormatError(f"{where} cam2flange: differs from {first.root / 'scan.json'} by {dt * 1e3:.2f} mm / "
                              f"{np.degrees(da):.3f} deg; merged scans need the same hand-eye calibration")
    if first.robot_model != other.robot_model:
        raise ScanFormatError(f"{where} robot.model: {other.robot_model!r}, the first scan's is {first.robot_model!r}")


def merge_scans(scans: Sequence[Scan]) -> Scan:
    """One scan holding every frame of ``scans`` in order (see the module docstring).

    Raises
    ------
    ScanFormatError
        When a scan's camera, hand-eye or robot differs from the first's (naming it).
    """
    if not scans:
        raise ScanFormatError("merge: no scan given")
    if len(scans) == 1:
        return scans[0]
    first = scans[0]
    frames, offset_s, index, acq = [], 0.0, 0, 0.0  # acq: None once a scan's time is unknown
    for s in scans:
        _check_compatible(first, s)
        times = [f.time_s for f in s.frames if f.time_s is not None]
        for f in s.frames:
            t = None if f.time_s is None else f.time_s + offset_s
            frames.append(dataclasses.replace(f, index=index, time_s=t))
            index += 1
        offset_s += (max(times) if times else 0.0) + 1.0
        t_s = _estimated_time_s(s)
        acq = None if acq is None or t_s is None else acq + t_s
    meta = dict(first.meta)
    meta["merged"] = {"scans": [str(s.root) for s in scans], "frames": [len(s.frames) for s in scans]}
    meta["acquisition"] = {**(first.meta.get("acquisition") or {}), "scans": [s.meta.get("acquisition") for s in scans]}
    meta["acquisition"].pop("estimated_time_s", None)
    if acq is not None:
        meta["acquisition"]["estimated_time_s"] = acq
    return dataclasses.replace(first, frames=tuple(frames), meta=meta)


def frame_groups(scan: Scan) -> list[int] | None:
    """Frames per merged scan (``meta["merged"]["frames"]``), or None for a single scan."""
    merged = scan.meta.get("merged")
    if not isinstance(merged, dict) or not isinstance(merged.get("frames"), list):
        return None
    return [int(n) for n in merged["frames"]]


def _estimated_time_s(scan: Scan) -> float | None:
    """The scan's recorded ``acquisition.estimated_time_s``, or None (then the run estimates
    the merged scan's time from its robot poses, as for any scan)."""
    acq: Any = scan.meta.get("acquisition")
    if isinstance(acq, dict) and isinstance(acq.get("estimated_time_s"), (int, float)):
        return float(acq["estimated_time_s"])
    return None
