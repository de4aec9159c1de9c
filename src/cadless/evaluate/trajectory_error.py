"""Camera trajectory error against ground truth: ATE and RPE (Sturm et al., the TUM RGB-D
benchmark's definitions).

- ATE (absolute trajectory error): the camera centres' distance to the true ones. Given
  twice: in the robot base frame as used (``ate_m``: what the model inherits), and after the
  rigid alignment that best fits the true trajectory (``ate_aligned_m``, Horn's closed form:
  the usual TUM figure, blind to a global offset).
- RPE (relative pose error): the error of the motion between consecutive used frames
  (translation in metres, rotation in radians), the drift per step.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import invert_transform, rotation_angle_rad
from cadless.jsonio import read_json
from cadless.poses.io import read_poses


def _stats(v: np.ndarray) -> dict[str, float]:
    if not len(v):
        return {"rmse": math.nan, "mean": math.nan, "max": math.nan}
    return {"rmse": float(np.sqrt(np.mean(v * v))), "mean": float(np.mean(v)), "max": float(np.max(v))}


def rigid_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) rigid ``T`` minimising ``sum |T a_i - b_i|^2`` (Horn / Kabsch), points (N, 3)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, cb - r @ ca
    return t


def trajectory_errors(cam2base: np.ndarray, cam2base_true: np.ndarray) -> dict[str, Any]:
    """ATE and RPE of estimated camera poses against the true ones (same frames, same order).

    Parameters
    ----------
    cam2base, cam2base_true : (N, 4, 4) float64, base frame, metres

    Returns
    -------
    dict
        ``ate_m``, ``ate_aligned_m`` ({rmse, mean, max} of the camera-centre error),
        ``rotation_error_rad`` (per pose, {rmse, mean, max}), ``rpe_translation_m`` and
        ``rpe_rotation_rad`` ({rmse, mean, max} over consecutive pairs), ``frames``,
        ``path_length_m`` (true) and ``ate_share_of_path`` (ATE RMSE / path length).
    """
    est = np.asarray(cam2base, dtype=np.float64)
    tru = np.asarray(cam2base_true, dtype=np.float64)
    c_est, c_tru = est[:, :3, 3], tru[:, :3, 3]
    ate = np.linalg.norm(c_est - c_tru, axis=1)
    if len(est) >= 3:
        t = rigid_fit(c_est, c_tru)
        ate_al = np.linalg.norm(c_est @ t[:3, :3].T + t[:3, 3] - c_tru, axis=1)
    else:
        ate_al = ate
    rot = np.array([rotation_angle_rad(a, b) for a, b in zip(est, tru)])
    rpe_t, rpe_r = [], []
    for k in range(1, len(est)):
        d_est = invert_transform(est[k - 1]) @ est[k]
        d_tru = invert_transform(tru[k - 1]) @ tru[k]
        e = invert_transform(d_tru) @ d_est
        rpe_t.append(float(np.linalg.norm(e[:3, 3])))
        rpe_r.append(rotation_angle_rad(np.eye(3), e[:3, :3]))
    length = float(np.linalg.norm(np.diff(c_tru, axis=0), axis=1).sum()) if len(tru) > 1 else 0.0
    ate_s = _stats(ate)
    return {"frames": int(len(est)), "ate_m": ate_s, "ate_aligned_m": _stats(ate_al),
            "rotation_error_rad": _stats(rot), "rpe_translation_m": _stats(np.array(rpe_t)),
            "rpe_rotation_rad": _stats(np.array(rpe_r)), "path_length_m": length,
            "ate_share_of_path": ate_s["rmse"] / length if length > 0 else None}


def evaluate_poses(run_dir: Any, truth_dir: Any) -> dict[str, Any] | None:
    """ATE/RPE of a run folder's ``poses.json`` against ``truth/truth.json``; None when either
    is missing or the truth has no camera poses."""
    run_dir, truth_dir = Path(run_dir), Path(truth_dir)
    if not (run_dir / "poses.json").is_file() or not (truth_dir / "truth.json").is_file():
        return None
    idx, cam2base = read_poses(run_dir / "poses.json")
    truth = read_json(truth_dir / "truth.json")
    frames = truth.get("frames") if isinstance(truth, dict) else None
    if not isinstance(frames, list) or not frames or "cam2base" not in frames[0]:
        return None
    keep = [k for k, i in enumerate(idx) if 0 <= i < len(frames)]
    true = np.array([frames[int(idx[k])]["cam2base"] for k in keep], dtype=np.float64)
    return trajectory_errors(cam2base[keep], true)


def pose_accuracy_line(res: dict[str, Any]) -> str:
    """One console line of :func:`trajectory_errors`."""
    a, al, rot = res["ate_m"], res["ate_aligned_m"], res["rotation_error_rad"]
    share = res.get("ate_share_of_path")
    return (f"camera poses ({res['frames']} frames): ATE {a['rmse'] * 1e3:.2f} mm RMSE in the base frame "
            f"({al['rmse'] * 1e3:.2f} mm aligned{'' if share is None else f', {100 * share:.2f} % of the path'}), "
            f"rotation {math.degrees(rot['rmse']):.3f} deg; RPE {res['rpe_translation_m']['rmse'] * 1e3:.2f} mm / "
            f"{math.degrees(res['rpe_rotation_rad']['rmse']):.3f} deg per step")


def run_trajectory_errors(run_dir: Any, truth_frames_cam2base: Any) -> dict[str, Any] | None:
    """:func:`trajectory_errors` of a run folder's ``poses.json`` against the true poses of
    every scan frame (indexed by frame number); None without poses.json.

    Raises
    ------
    InputError
        When poses.json names a frame the truth does not have.
    """
    f = Path(run_dir) / "poses.json"
    if not f.is_file():
        return None
    idx, est = read_poses(f)
    true = np.asarray(truth_frames_cam2base, dtype=np.float64)
    if len(idx) and (idx.min() < 0 or idx.max() >= len(true)):
        raise InputError(f"{f}: frame index {int(idx.max())} beyond the scan's {len(true)} frames")
    return {**trajectory_errors(est, true[idx]), "frames_total": int(len(true))}
