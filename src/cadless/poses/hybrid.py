"""Pose sources ``hybrid`` and ``auto``: robot poses refined by the images.

The robot's flange poses are the prior; the images correct what every view shares, the
hand-eye calibration and the depth scale (:mod:`cadless.poses.calibration`), on the
directions the views pin down. ``cam2base_i = flange2base_i @ cam2flange_estimated`` and
fusion uses the corrected depth scale.

``auto`` (the default of ``cadless run``) uses the hybrid poses when the calibration is
observable and consistent, and the robot poses otherwise, and says which and why.

``info["calibration"]`` is the calibration health check written to metrics.json: the
correction found (``cam2flange_estimated = cam2flange_reported @ correction``, camera
frame; ``correction_flange`` the same on the flange side), its size, the depth-scale bias,
each direction of (hand-eye, depth scale) with its uncertainty and whether it was
observable, the views' disagreement before and after, and a status: ``ok`` (applied, within
``warn_translation_m`` / ``warn_rotation_deg``), ``recalibrate`` (applied, larger: redo the
cell's calibration) or ``unreliable`` (not applied, with the reason).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.errors import ConfigError
from cadless.geometry import invert_transform, matrix_to_rotvec
from cadless.poses.calibration import CalibrationConfig, CalibrationResult, advice, select_frames, self_calibrate
from cadless.poses.consistency import default_stride, depth_view
from cadless.camera import CameraIntrinsics
from cadless.poses.robot import robot_camera_poses
from cadless.scan.folder import Scan

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HybridConfig:
    """Settings of the ``hybrid`` and ``auto`` pose sources (SI units).

    Attributes
    ----------
    stride_px : int or None
        Subsampling of the depth and colour images for the calibration; None: images about
        320 pixels wide (stride 4 at 1280x720).
    calibration : CalibrationConfig
        The self-calibration's settings (frames, pairs, prior, observability).
    warn_translation_m, warn_rotation_deg : float
        An applied correction larger than this is reported as "recalibrate".
    """

    stride_px: int | None = None
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    warn_translation_m: float = 0.0005
    warn_rotation_deg: float = 0.1

    def check(self) -> HybridConfig:
        """Validate; returns self. Raises :class:`ConfigError` naming the field."""
        if self.stride_px is not None and self.stride_px not in (1, 2, 3, 4, 6, 8):
            raise ConfigError(f"hybrid.stride_px: expected null or 1, 2, 3, 4, 6, 8, got {self.stride_px!r}")
        c = self.calibration
        if c.max_frames < 2 or c.max_pairs < 1 or c.samples_per_view < 100:
            raise ConfigError("hybrid.calibration: expected max_frames >= 2, max_pairs >= 1, samples_per_view >= 100")
        if not (0.0 < c.min_overlap < 1.0):
            raise ConfigError(f"hybrid.calibration.min_overlap: expected 0-1, got {c.min_overlap!r}")
        for name in ("prior_translation_m", "prior_rotation_deg", "prior_depth_scale", "observable_ratio",
                     "gate_start_m", "gate_min_m"):
            v = getattr(c, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"hybrid.calibration.{name}: expected a positive number, got {v!r}")
        return self


@dataclass(frozen=True, eq=False)
class HybridResult:
    """Result of :func:`hybrid_camera_poses`.

    Attributes
    ----------
    cam2base : (N, 4, 4) float64
        Camera optical frame -> base frame, every frame: ``flange2base_i @ cam2flange``
        (the robot poses when the calibration was not applied).
    cam2flange : (4, 4) float64
        The hand-eye used.
    depth_scale_factor : float
        Measured / true depth (1 + bias) used; 1.0 when not estimated or not applied.
    camera : CameraIntrinsics or None
        The scan's intrinsics with the depth scale corrected (None when unchanged).
    applied : bool
        Whether the estimated calibration replaced the reported one.
    info : dict
        JSON-ready, including the ``calibration`` health check.
    per_frame : list of dict
        For ``poses.json``: the robot-pose correction applied to each frame (metres,
        radians; 0 when only the shared calibration was corrected).
    """

    cam2base: np.ndarray
    cam2flange: np.ndarray
    depth_scale_factor: float
    camera: CameraIntrinsics | None
    applied: bool
    info: dict[str, Any]
    per_frame: list[dict[str, Any]] = field(default_factory=list)


def _depth_views(depths: list[np.ndarray], colors: list[np.ndarray], frames: list[int], camera: CameraIntrinsics,
                 stride: int) -> list[Any]:
    """The calibration frames' depth views, two at a time.

    Each view is a few passes of OpenCV and numpy over the full-size images that release
    the GIL, so the machine's second core halves the time (0.7 s of a 1280x720 8-view
    calibration done one at a time); the views are the same as one at a time.
    """
    with ThreadPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
        return list(pool.map(lambda i: depth_view(depths[i], camera, stride, color=colors[i]), frames))


def _flange_poses(scan: Scan) -> np.ndarray:
    robot_camera_poses(scan)   # raises, naming the first frame without a robot pose
    return np.stack([f.flange2base for f in scan.frames])


def _calibration_frames(scan: Scan, flange2base: np.ndarray, depths: list, max_frames: int) -> list[int]:
    """The frames the calibration uses: all with depth, or up to ``max_frames`` spread by pose."""
    has = np.array([bool(d.any()) for d in depths])
    if has.sum() <= max_frames:
        return [int(i) for i in np.flatnonzero(has)]
    # A typical depth to weigh angles against distances: a few frames' median depth.
    probe = [d[::16, ::16] for d in (depths[i] for i in np.flatnonzero(has)[:: max(1, int(has.sum()) // 4)])]
    z = np.concatenate([p[p > 0] for p in probe]) / scan.camera.depth_scale
    return select_frames(flange2base @ scan.cam2flange, has, float(np.median(z)), max_frames)


def hybrid_camera_poses(scan: Scan, colors: list, depths: list, cfg: HybridConfig = HybridConfig(),
                        rng: np.random.Generator | int | None = 0) -> HybridResult:
    """Robot poses refined by the images: one corrected hand-eye (and depth scale) for all frames.

    Parameters
    ----------
    scan : Scan
        Every frame must carry a robot pose.
    colors : list of (H, W, 3) uint8
    depths : list of (H, W) uint16, scan units
    cfg : HybridConfig
    rng : numpy.random.Generator or int or None
        Sampling of depth pixels (fixed by default: the same scan gives the same poses).

    Returns
    -------
    HybridResult
        Applied when the views pin the calibration down consistently; otherwise the robot
        poses, with the reason in ``info["calibration"]["message"]``.

    Raises
    ------
    ScanFormatError
        A frame has no robot pose (naming it).
    """
    cfg = cfg.check()
    t_start = time.perf_counter()
    flange2base = _flange_poses(scan)
    stride = cfg.stride_px or default_stride(scan.camera)
    frames = _calibration_frames(scan, flange2base, depths, cfg.calibration.max_frames)
    views = _depth_views(depths, colors, frames, scan.camera, stride)
    res = self_calibrate(flange2base[frames], scan.cam2flange, views, cfg.calibration, rng)
    res.info["frames"] = [frames[k] for k in res.info.get("frames", [])]
    res.info["pairs"] = [[frames[i], frames[j]] for i, j in res.info.get("pairs", [])]
    calibration = _health_check(scan.cam2flange, res, cfg)
    if res.applied:
        x, factor = res.cam2flange, res.depth_scale_factor
        if len(frames) == len(scan.frames):
            # Every frame took part: its own robot-pose correction applies too.
            flange2base = flange2base @ res.frame_corrections
        camera = (dataclasses.replace(scan.camera, depth_scale=scan.camera.depth_scale * factor)
                  if cfg.calibration.estimate_depth_scale else None)
    else:
        x, factor, camera = scan.cam2flange.copy(), 1.0, None
        log.warning("hybrid: %s", calibration["message"])
    info = {
        "method": "robot prior + multi-view self-calibration (hand-eye"
                  + (" and depth scale" if cfg.calibration.estimate_depth_scale else "") + ")",
        "resolution_px": [views[0].shape[1], views[0].shape[0]] if views else None,
        "frames_used_for_calibration": res.info.get("frames", []),
        "pairs": res.info.get("pairs", []),
        "time_s": round(time.perf_counter() - t_start, 3),
        "calibration": calibration,
    }
    log.info("hybrid: %s", calibration["message"])
    per_frame = [{"robot_correction_m": float(np.linalg.norm(c[:3, 3])),
                  "robot_correction_rad": float(np.linalg.norm(matrix_to_rotvec(c[:3, :3])))}
                 for c in (invert_transform(f.flange2base) @ fb for f, fb in zip(scan.frames, flange2base))]
    return HybridResult(flange2base @ x, x, factor, camera, res.applied, info, per_frame)


def _health_check(reported: np.ndarray, res: CalibrationResult, cfg: HybridConfig) -> dict[str, Any]:
    """The calibration health check of metrics.json (JSON-ready)."""
    estimated = res.cam2flange
    correction = invert_transform(reported) @ estimated
    corr_m = float(np.linalg.norm(correction[:3, 3]))
    corr_deg = math.degrees(float(np.linalg.norm(matrix_to_rotvec(correction[:3, :3]))))
    bias = res.depth_scale_factor - 1.0
    # The verdict rests on what the views pin down, not on the prior's own uncertainty.
    obs_m, obs_deg, obs_bias = res.observable_correction()
    healthy = obs_m <= cfg.warn_translation_m and obs_deg <= cfg.warn_rotation_deg
    obs = res.observability
    directions = [{"direction": [round(float(c), 4) for c in obs.directions[:, k]],
                   "std_m": float(obs.std_m[k]) if math.isfinite(obs.std_m[k]) else None,
                   "prior_std_m": float(obs.prior_std_m[k]) if math.isfinite(obs.prior_std_m[k]) else None,
                   "observable": bool(obs.observable[k])} for k in range(len(obs.std_m))]
    size = (f"hand-eye correction {corr_m * 1e3:.2f} mm / {corr_deg:.3f} deg"
            + (f", depth scale bias {100 * bias:+.3f} %" if cfg.calibration.estimate_depth_scale else ""))
    if res.applied:
        status = "ok" if healthy else "recalibrate"
        message = size + ("" if healthy else f"; the views pin down {obs_m * 1e3:.2f} mm / {obs_deg:.3f} deg of it, "
                          f"above {cfg.warn_translation_m * 1e3:g} mm / {cfg.warn_rotation_deg:g} deg: "
                          "recalibrate the hand-eye")
    else:
        status = "unreliable"
        message = f"UNRELIABLE, not applied (robot poses kept): {res.reason}"
    if obs.names:
        message += (f"; not observable from these views, kept as reported: {', '.join(obs.names)}"
                    + (f" ({advice(obs.names)})" if advice(obs.names) else ""))
    dis = res.info.get("disagreement_rms_m", {})
    return {
        "cam2flange_reported": reported.tolist(),
        "cam2flange_estimated": estimated.tolist(),
        "correction": correction.tolist(),
        "correction_convention": "cam2flange_estimated = cam2flange_reported @ correction",
        "correction_flange": res.correction_flange.tolist(),
        "correction_translation_m": corr_m,
        "correction_rotation_rad": math.radians(corr_deg),
        "correction_translation_vector_m": correction[:3, 3].tolist(),
        "correction_rotvec_rad": matrix_to_rotvec(correction[:3, :3]).tolist(),
        "depth_scale_bias": bias if cfg.calibration.estimate_depth_scale else None,
        "observable_correction": {"translation_m": obs_m, "rotation_rad": math.radians(obs_deg),
                                  "depth_scale_bias": obs_bias},
        "directions": directions,
        "directions_convention": "columns of (rotation about flange x, y, z; translation along flange x, y, z; "
                                 "log depth scale), each scaled to metres of surface motion",
        "observable": obs.n_observable,
        "unobservable": obs.names,
        "advice": advice(obs.names),
        "disagreement_rms_m": {k: (v if math.isfinite(v) else None) for k, v in dis.items()},
        "frame_corrections_rms": res.info.get("frame_corrections_rms"),
        "status": status,
        "applied": res.applied,
        "reason": res.reason,
        "message": message,
    }
