"""Pose source ``hybrid``: robot poses as the prior, refined by the images.

Robot poses carry the hand-eye error straight into the model: every view is off by the
same ``cam2flange`` error, in a different direction in the base frame, so the views
disagree. A single corrected ``cam2flange`` shared by all frames fits the physics:
``cam2base_i = flange2base_i @ cam2flange``.

Method (hand-eye ``AX = XB`` from the scan itself):

1. Pairs of frames whose views differ by a useful angle (``pair_min_deg`` to
   ``pair_max_deg``), spread over the scan.
2. RGB-D odometry between each pair, started from the robot's relative pose (so it always
   starts close), checked like :mod:`cadless.poses.odometry` plus against the prior.
3. With ``A`` the measured camera motion (``cam_j2cam_i``) and ``B`` the robot's flange
   motion (``flange_j2flange_i = inv(flange2base_i) @ flange2base_j``):
   ``X A = B X`` for ``X = cam2flange``. Odometry measures translation in the sensor's
   depth units, so a depth scale error ``(1 + b)`` scales ``t_A``: solved jointly,
   ``R_X (s t_A) + t_X = R_B t_X + t_B`` with ``s = 1 / (1 + b)``; robust least squares.
4. ``cam2base_i = flange2base_i @ X`` and, when the depth scale is estimated, corrected
   intrinsics for fusion. ``info["calibration"]`` is the health check: the correction
   found (``cam2flange_estimated = cam2flange_reported @ correction``), its size, the
   depth-scale bias, the residuals and a verdict.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import ConfigError, OdometryFailedError
from cadless.geometry import (
    invert_transform,
    make_transform,
    matrix_to_rotvec,
    rotation_angle_rad,
    rotvec_to_matrix,
)
from cadless.scan.folder import CameraIntrinsics, Scan

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HybridConfig:
    """Settings of the ``hybrid`` pose source (SI units).

    Attributes
    ----------
    stride_px : int
        Odometry image subsampling (2 = half resolution).
    iterations : tuple of int
        Odometry iterations per pyramid level, coarsest first.
    depth_max_m : float
    pair_min_deg, pair_max_deg : float
        Views of a pair differ by this much rotation: the hand-eye translation is only
        observable through rotation, and large angles lose overlap.
    max_pairs : int
        At most this many pairs, spread evenly over the scan.
    min_fitness : float
        A pair with less overlap is rejected.
    min_correlation : float
        A pair whose aligned images do not show the same texture is rejected (see
        :func:`cadless.poses.odometry.photometric_consistency`).
    max_prior_deviation_m, max_prior_deviation_deg : float
        A pair whose result is farther than this from the robot prior is rejected (the
        robot plus calibration is never that wrong; the odometry is).
    estimate_depth_scale : bool
        Estimate the depth scale bias with the hand-eye (and correct fusion with it).
    rotation_weight_m : float
        Rotation residuals (radians) are weighted by this lever against translations.
    robust_scale_m : float
        Soft-L1 scale of the residuals.
    min_pairs : int
        Fewer accepted pairs than this: keep the robot poses and say so.
    warn_translation_m, warn_rotation_deg : float
        A hand-eye correction larger than this is reported as "recalibrate".
    max_correction_m, max_correction_deg, max_depth_scale_bias, max_residual_m : float
        Sanity limits: a correction or depth-scale bias beyond them, or a median pair
        residual above ``max_residual_m``, means the images could not pin the
        calibration down; the robot poses are then kept unchanged (status "unreliable").
    """

    stride_px: int = 2
    iterations: tuple[int, ...] = (10, 5, 3)
    depth_max_m: float = 2.0
    pair_min_deg: float = 8.0
    pair_max_deg: float = 40.0
    max_pairs: int = 30
    min_fitness: float = 0.3
    min_correlation: float = 0.3
    max_prior_deviation_m: float = 0.01
    max_prior_deviation_deg: float = 2.0
    estimate_depth_scale: bool = True
    rotation_weight_m: float = 0.5
    robust_scale_m: float = 0.0005
    min_pairs: int = 3
    warn_translation_m: float = 0.0005
    warn_rotation_deg: float = 0.1
    max_correction_m: float = 0.005
    max_correction_deg: float = 1.0
    max_depth_scale_bias: float = 0.02
    max_residual_m: float = 0.0005

    def check(self) -> HybridConfig:
        """Validate; returns self. Raises :class:`ConfigError` naming the field."""
        if self.stride_px not in (1, 2, 4):
            raise ConfigError(f"hybrid.stride_px: expected 1, 2 or 4, got {self.stride_px!r}")
        if not (0 < self.pair_min_deg < self.pair_max_deg):
            raise ConfigError(f"hybrid.pair_min_deg/pair_max_deg: expected 0 < min < max, got "
                              f"{self.pair_min_deg!r}, {self.pair_max_deg!r}")
        if self.max_pairs < 1 or self.min_pairs < 1:
            raise ConfigError("hybrid.max_pairs and hybrid.min_pairs: expected >= 1")
        return self


@dataclass(frozen=True, eq=False)
class HybridResult:
    """Result of :func:`hybrid_camera_poses`.

    Attributes
    ----------
    cam2base : (N, 4, 4) float64
        Camera optical frame -> base frame, every frame: ``flange2base_i @ cam2flange``.
    cam2flange : (4, 4) float64
        The estimated hand-eye.
    depth_scale_factor : float
        Estimated ``measured / true`` depth (1 + bias); 1.0 when not estimated.
    camera : CameraIntrinsics or None
        The scan's intrinsics with the depth scale corrected (None when not estimated).
    info : dict
        JSON-ready, including the ``calibration`` health check.
    """

    cam2base: np.ndarray
    cam2flange: np.ndarray
    depth_scale_factor: float
    camera: CameraIntrinsics | None
    info: dict[str, Any]


def select_pairs(cam2base: np.ndarray, cfg: HybridConfig) -> list[tuple[int, int]]:
    """Frame pairs ``(i, j)``, ``i < j``, whose views differ by ``pair_min_deg``-``pair_max_deg``.

    For each frame the partner nearest to the middle of that range; then at most
    ``max_pairs`` of them, evenly spread over the scan.
    """
    n = len(cam2base)
    target = 0.5 * (cfg.pair_min_deg + cfg.pair_max_deg)
    pairs = []
    for i in range(n - 1):
        best, best_d = None, None
        for j in range(i + 1, n):
            ang = math.degrees(rotation_angle_rad(cam2base[i], cam2base[j]))
            if cfg.pair_min_deg <= ang <= cfg.pair_max_deg:
                d = abs(ang - target)
                if best is None or d < best_d:
                    best, best_d = j, d
        if best is not None:
            pairs.append((i, best))
    if len(pairs) > cfg.max_pairs:
        keep = np.unique(np.linspace(0, len(pairs) - 1, cfg.max_pairs).round().astype(int))
        pairs = [pairs[k] for k in keep]
    return pairs


def solve_hand_eye(a_list: list[np.ndarray], b_list: list[np.ndarray], cam2flange0: np.ndarray,
                   estimate_scale: bool = True, rotation_weight_m: float = 0.5,
                   robust_scale_m: float = 0.0005) -> tuple[np.ndarray, float, np.ndarray]:
    """Solve ``X A_k = B_k X`` (with a depth scale on ``t_A``) by robust least squares.

    Parameters
    ----------
    a_list : list of (4, 4) float64
        Measured camera motions ``cam_j2cam_i`` (translation in measured depth units).
    b_list : list of (4, 4) float64
        Flange motions ``flange_j2flange_i`` from the robot.
    cam2flange0 : (4, 4) float64
        Starting point (the reported hand-eye).

    Returns
    -------
    cam2flange : (4, 4) float64
    scale : float
        ``s`` with ``t_A,true = s t_A,measured`` (1 when not estimated).
    residuals : (K, 2) float64
        Per pair: translation residual (metres) and rotation residual (radians).
    std : (7,) float64
        Standard deviations of the solution: rotation vector (radians, about the reported
        hand-eye), translation (metres, flange frame), scale. For views that all orbit one
        point at one distance, moving the camera along its optical axis and scaling the
        depth are nearly the same thing; the translation's std along that axis shows it.
    """
    from scipy.optimize import least_squares

    r0, t0 = cam2flange0[:3, :3], cam2flange0[:3, 3]
    ra = np.stack([a[:3, :3] for a in a_list])
    ta = np.stack([a[:3, 3] for a in a_list])
    rb = np.stack([b[:3, :3] for b in b_list])
    tb = np.stack([b[:3, 3] for b in b_list])

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        rx = r0 @ rotvec_to_matrix(x[:3])
        return rx, t0 + x[3:6], (1.0 + x[6]) if estimate_scale else 1.0

    def residuals(x: np.ndarray) -> np.ndarray:
        rx, tx, s = unpack(x)
        out = []
        for k in range(len(ra)):
            e = rb[k].T @ rx @ ra[k] @ rx.T
            rot = matrix_to_rotvec(e) * rotation_weight_m
            tr = rx @ (s * ta[k]) + tx - rb[k] @ tx - tb[k]
            out.append(np.concatenate([tr, rot]))
        return np.concatenate(out)

    x0 = np.zeros(7)
    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=robust_scale_m, x_scale=1e-3)
    rx, tx, s = unpack(sol.x)
    res = residuals(sol.x).reshape(-1, 6)
    per_pair = np.stack([np.linalg.norm(res[:, :3], axis=1), np.linalg.norm(res[:, 3:], axis=1) / rotation_weight_m], 1)
    # Standard deviations from the Gauss-Newton covariance (residual variance x (J^T J)^-1).
    j = sol.jac if estimate_scale else sol.jac[:, :6]
    dof = max(1, res.size - j.shape[1])
    sigma2 = float((res ** 2).sum()) / dof
    try:
        std = np.sqrt(np.clip(np.diag(np.linalg.pinv(j.T @ j)) * sigma2, 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(j.shape[1], np.inf)
    if not estimate_scale:
        std = np.append(std, 0.0)
    return make_transform(rx, tx), float(s), per_pair, std


def hybrid_camera_poses(scan: Scan, colors: list, depths: list, cfg: HybridConfig = HybridConfig()) -> HybridResult:
    """Robot poses refined by the images: one corrected hand-eye (and depth scale) for all frames.

    Parameters
    ----------
    scan : Scan
        Every frame must carry a robot pose.
    colors : list of (H, W, 3) uint8
    depths : list of (H, W) uint16, scan units
    cfg : HybridConfig

    Returns
    -------
    HybridResult

    Raises
    ------
    ScanFormatError
        A frame has no robot pose (naming it).
    OdometryFailedError
        Fewer than ``cfg.min_pairs`` pairs passed the checks (naming the rejected pairs).
    """
    from cadless import o3d_adapter as adapter
    from cadless.poses.odometry import motion_size, photometric_consistency
    from cadless.poses.robot import robot_camera_poses

    cfg = cfg.check()
    t_start = time.perf_counter()
    prior = robot_camera_poses(scan)
    flange2base = np.stack([f.flange2base for f in scan.frames])
    cam = scan.camera
    K = adapter.odometry_intrinsic_tensor(cam, cfg.stride_px)
    images: dict[int, Any] = {}

    def image(i: int) -> Any:
        if i not in images:
            images[i] = adapter.odometry_frame(colors[i], depths[i], cfg.stride_px)
        return images[i]

    pairs = select_pairs(prior, cfg)
    a_list, b_list, used, rejected = [], [], [], []
    for i, j in pairs:
        if not depths[i].any() or not depths[j].any():
            rejected.append({"frames": [j, i], "reason": f"frame {i if not depths[i].any() else j} has no depth"})
            continue
        init = invert_transform(prior[i]) @ prior[j]          # cam_j -> cam_i, robot prior
        s2t, fit, rmse = adapter.rgbd_odometry_source2target(image(j), image(i), K, init, cam.depth_scale,
                                                             cfg.depth_max_m, tuple(cfg.iterations))
        if not np.all(np.isfinite(s2t)):
            rejected.append({"frames": [j, i], "reason": "no solution (too few valid pixels in common)"})
            log.info("hybrid pair %d -> %d rejected: no odometry solution", j, i)
            continue
        dev_m, dev_deg = motion_size(invert_transform(init) @ s2t)
        why = None
        overlap, corr = photometric_consistency(colors[j], depths[j], colors[i], depths[i], cam, s2t,
                                                stride_px=4 * cfg.stride_px)
        if fit < cfg.min_fitness or overlap < cfg.min_fitness:
            why = f"overlap {min(fit, overlap):.2f} < hybrid.min_fitness {cfg.min_fitness:g}"
        elif corr < cfg.min_correlation:
            why = f"texture correlation {corr:.2f} < hybrid.min_correlation {cfg.min_correlation:g}"
        elif dev_m > cfg.max_prior_deviation_m or dev_deg > cfg.max_prior_deviation_deg:
            why = (f"{dev_m * 1e3:.1f} mm / {dev_deg:.2f} deg from the robot prior (limit "
                   f"{cfg.max_prior_deviation_m * 1e3:g} mm / {cfg.max_prior_deviation_deg:g} deg)")
        if why:
            rejected.append({"frames": [j, i], "reason": why})
            log.info("hybrid pair %d -> %d rejected: %s", j, i, why)
            continue
        a_list.append(s2t)
        b_list.append(invert_transform(flange2base[i]) @ flange2base[j])
        used.append((i, j, fit, corr))
    if len(a_list) < cfg.min_pairs:
        detail = "; ".join(f"{r['frames'][0]} -> {r['frames'][1]}: {r['reason']}" for r in rejected[:3])
        raise OdometryFailedError(
            f"hybrid: only {len(a_list)} of {len(pairs)} frame pairs passed the checks (need hybrid.min_pairs = "
            f"{cfg.min_pairs}){'; ' + detail if detail else ''}; use --poses robot")
    x, s, res, std = solve_hand_eye(a_list, b_list, scan.cam2flange, cfg.estimate_depth_scale, cfg.rotation_weight_m,
                               cfg.robust_scale_m)
    correction = invert_transform(scan.cam2flange) @ x
    corr_m, corr_deg = motion_size(correction)
    factor = 1.0 / s
    healthy = corr_m <= cfg.warn_translation_m and corr_deg <= cfg.warn_rotation_deg
    reliable = (corr_m <= cfg.max_correction_m and corr_deg <= cfg.max_correction_deg
                and abs(factor - 1.0) <= cfg.max_depth_scale_bias and float(np.median(res[:, 0])) <= cfg.max_residual_m)
    if reliable:
        cam2base = flange2base @ x
        camera = dataclasses.replace(cam, depth_scale=cam.depth_scale * factor) if cfg.estimate_depth_scale else None
    else:
        cam2base, camera = prior, None
        log.warning("hybrid: the image pairs do not pin down the calibration (correction %.2f mm / %.3f deg, "
                    "depth scale %+.3f %%, median residual %.2f mm); keeping the robot poses",
                    corr_m * 1e3, corr_deg, 100 * (factor - 1), float(np.median(res[:, 0])) * 1e3)
    calibration = {
        "cam2flange_reported": scan.cam2flange.tolist(),
        "cam2flange_estimated": x.tolist(),
        "correction": correction.tolist(),
        "correction_convention": "cam2flange_estimated = cam2flange_reported @ correction",
        "correction_translation_m": corr_m,
        "correction_rotation_rad": math.radians(corr_deg),
        "correction_translation_vector_m": correction[:3, 3].tolist(),
        "correction_rotvec_rad": matrix_to_rotvec(correction[:3, :3]).tolist(),
        "depth_scale_bias": factor - 1.0 if cfg.estimate_depth_scale else None,
        "std_rotation_rad": std[:3].tolist(),
        "std_translation_m": std[3:6].tolist(),
        "std_depth_scale": float(std[6]),
        "residual_translation_m": {"median": float(np.median(res[:, 0])), "max": float(res[:, 0].max())},
        "residual_rotation_rad": {"median": float(np.median(res[:, 1])), "max": float(res[:, 1].max())},
        "status": ("ok" if healthy else "recalibrate") if reliable else "unreliable",
        "applied": reliable,
        "message": ("" if reliable else "UNRELIABLE, not applied (robot poses kept): ")
                   + (f"hand-eye correction {corr_m * 1e3:.2f} mm / {corr_deg:.3f} deg"
                    + (f", depth scale bias {100 * (factor - 1):+.3f} %" if cfg.estimate_depth_scale else "")
                    + ("" if healthy or not reliable else f": above {cfg.warn_translation_m * 1e3:g} mm / {cfg.warn_rotation_deg:g} deg,"
                       " recalibrate the hand-eye")),
    }
    info = {
        "method": "robot prior + RGB-D odometry pairs, shared hand-eye (AX = XB)"
                  + (" and depth scale" if cfg.estimate_depth_scale else ""),
        "pairs": {"selected": len(pairs), "used": len(used), "rejected": rejected},
        "fitness": {"min": round(min(u[2] for u in used), 3), "median": round(float(np.median([u[2] for u in used])), 3)},
        "texture_correlation": {"min": round(min(u[3] for u in used), 3),
                                "median": round(float(np.median([u[3] for u in used])), 3)},
        "time_s": round(time.perf_counter() - t_start, 3),
        "calibration": calibration,
    }
    log.info("hybrid: %s (%d pairs)", calibration["message"], len(used))
    return HybridResult(cam2base, x if reliable else scan.cam2flange.copy(), factor if reliable else 1.0, camera, info)
