"""Hand-eye calibration, eye-in-hand: ``cam2flange`` from views of a fixed target.

A ChArUco board or a chessboard is fixed in the cell; the robot moves the camera to
10-20 poses that differ in rotation about several axes. For each view the target's pose in
the camera (``target2cam``, from the detected corners and the intrinsics, ``solvePnP``)
and the robot's flange pose (``flange2base``, not the TCP) give one equation of
``flange2base_i @ cam2flange @ target2cam_i = target2base`` (constant). OpenCV's
``calibrateHandEye`` solves it with five methods (Tsai, Park, Horaud, Andreff,
Daniilidis); all are run and their agreement reported. The residual of a solution is the
scatter of ``target2base_i`` across the views (it would be constant for perfect data).

OpenCV's convention: ``calibrateHandEye(R_gripper2base, t_gripper2base, R_target2cam,
t_target2cam)`` returns ``cam2gripper``; gripper = flange here.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError, ScanFormatError, StageError
from cadless.geometry import check_transform, rotation_angle_rad, rotvec_to_matrix
from cadless.outdir import write_atomic
from cadless.scan.folder import load_frame, read_scan

log = logging.getLogger(__name__)

#: OpenCV method flag names, in the order they are reported.
METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
FORMAT = "cadless-cam2flange"


class CalibrationError(StageError):
    """Hand-eye calibration could not produce a trustworthy result."""


@dataclass(frozen=True)
class TargetConfig:
    """The calibration target.

    Attributes
    ----------
    kind : str
        ``"charuco"`` or ``"chessboard"``.
    squares_x, squares_y : int
        Squares along the board's x and y (a chessboard has ``(squares_x - 1) x
        (squares_y - 1)`` inner corners).
    square_m : float
        Square edge, metres.
    marker_m : float or None
        ChArUco marker edge, metres (None: 0.75 x ``square_m``).
    dictionary : str
        ArUco dictionary name (``cv2.aruco.DICT_*``).
    """

    kind: str = "charuco"
    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.03
    marker_m: float | None = None
    dictionary: str = "DICT_5X5_100"

    def check(self) -> TargetConfig:
        if self.kind not in ("charuco", "chessboard"):
            raise InputError(f"target: expected charuco or chessboard, got {self.kind!r}")
        if self.squares_x < 3 or self.squares_y < 3:
            raise InputError(f"target squares: expected at least 3 x 3, got {self.squares_x} x {self.squares_y}")
        if not self.square_m > 0 or (self.marker_m is not None and not 0 < self.marker_m < self.square_m):
            raise InputError(f"target: square {self.square_m} m and marker {self.marker_m} m must be > 0, "
                             "marker smaller than square")
        return self

    def charuco_board(self) -> Any:
        import cv2  # start-up: OpenCV on first use

        name = self.dictionary if self.dictionary.startswith("DICT_") else f"DICT_{self.dictionary}"
        if not hasattr(cv2.aruco, name):
            raise InputError(f"target dictionary: unknown ArUco dictionary {self.dictionary!r}")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                      self.marker_m or 0.75 * self.square_m, d)


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """Result of :func:`calibrate_hand_eye`.

    Attributes
    ----------
    cam2flange : (4, 4) float64
        Camera optical frame -> flange, from ``method``.
    method : str
    by_method : dict of str -> (4, 4) float64
        Every method's solution.
    agreement : dict
        Largest rotation (deg) and translation (mm) difference of any method from the
        chosen one.
    residuals : dict
        Scatter of ``target2base`` over the views for the chosen solution: per-view and RMS
        translation (mm) and rotation (deg).
    views : int
    """

    cam2flange: np.ndarray
    method: str
    by_method: dict[str, np.ndarray]
    agreement: dict[str, Any]
    residuals: dict[str, Any]
    views: int

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": 1, "cam2flange": self.cam2flange.tolist(),
                "method": self.method, "views": self.views, "agreement": self.agreement,
                "residuals": self.residuals,
                "by_method": {k: v.tolist() for k, v in self.by_method.items()}}

    def summary(self) -> str:
        t = self.cam2flange[:3, 3] * 1e3
        r = self.residuals
        return (f"cam2flange ({self.method}, {self.views} views): t = [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm; "
                f"residual RMS {r['rms_translation_mm']:.2f} mm / {r['rms_rotation_deg']:.3f} deg; methods agree "
                f"within {self.agreement['max_translation_mm']:.2f} mm / {self.agreement['max_rotation_deg']:.3f} deg")


def target_residuals(flange2base: np.ndarray, target2cam: np.ndarray, cam2flange: np.ndarray) -> dict[str, Any]:
    """Scatter of ``target2base_i = flange2base_i @ cam2flange @ target2cam_i`` over the views."""
    t2b = np.einsum("nij,jk,nkl->nil", flange2base, cam2flange, target2cam)
    mean_t = t2b[:, :3, 3].mean(0)
    u, _, vt = np.linalg.svd(t2b[:, :3, :3].sum(0))
    mean_r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    dt = np.linalg.norm(t2b[:, :3, 3] - mean_t, axis=1) * 1e3
    dr = np.degrees([rotation_angle_rad(mean_r, r) for r in t2b[:, :3, :3]])
    return {"translation_mm": np.round(dt, 4).tolist(), "rotation_deg": np.round(dr, 5).tolist(),
            "rms_translation_mm": float(np.sqrt(np.mean(dt ** 2))), "rms_rotation_deg": float(np.sqrt(np.mean(dr ** 2))),
            "max_translation_mm": float(dt.max()), "max_rotation_deg": float(dr.max())}


def calibrate_hand_eye(flange2base: np.ndarray, target2cam: np.ndarray, method: str = "park",
                       methods: Sequence[str] = METHODS) -> HandEyeResult:
    """Solve ``cam2flange`` (eye-in-hand) with OpenCV ``calibrateHandEye``.

    Parameters
    ----------
    flange2base : (N, 4, 4) float64, metres
        The robot's flange pose at each view (not the TCP).
    target2cam : (N, 4, 4) float64, metres
        The target's pose in the camera optical frame at each view.
    method : str
        The solution returned (one of :data:`METHODS`).
    methods : sequence of str
        Methods run for the agreement report (``method`` is always run).

    Returns
    -------
    HandEyeResult

    Raises
    ------
    InputError
        Fewer than 3 views, mismatched counts, an unknown method, a non-rigid matrix.
    CalibrationError
        The chosen method gives a non-finite result.
    """
    import cv2  # start-up: OpenCV on first use

    f2b = np.asarray(flange2base, dtype=np.float64)
    t2c = np.asarray(target2cam, dtype=np.float64)
    if f2b.ndim != 3 or f2b.shape[1:] != (4, 4) or t2c.shape != f2b.shape:
        raise InputError(f"calibrate: flange2base {f2b.shape} and target2cam {t2c.shape} must both be (N, 4, 4)")
    if len(f2b) < 3:
        raise InputError(f"calibrate: need at least 3 views (10-20 recommended), got {len(f2b)}")
    for i in range(len(f2b)):
        check_transform(f2b[i], f"flange2base[{i}]")
        check_transform(t2c[i], f"target2cam[{i}]", tol=1e-4)
    if method not in METHODS:
        raise InputError(f"calibrate method: expected one of {', '.join(METHODS)}, got {method!r}")
    run = list(dict.fromkeys([method, *methods]))
    by_method = {}
    for m in run:
        if m not in METHODS:
            raise InputError(f"calibrate method: expected one of {', '.join(METHODS)}, got {m!r}")
        flag = getattr(cv2, f"CALIB_HAND_EYE_{m.upper()}")
        try:
            r, t = cv2.calibrateHandEye(list(f2b[:, :3, :3]), list(f2b[:, :3, 3:]), list(t2c[:, :3, :3]),
                                        list(t2c[:, :3, 3:]), method=flag)
        except cv2.error as exc:
            if m == method:
                raise CalibrationError(f"calibrate: OpenCV method {m} failed ({' '.join(str(exc).split())[-120:]}); "
                                       "degenerate motions, or wrong target poses (check --target and --squares)") from None
            log.warning("calibrate: OpenCV method %s failed and is left out: %s", m, " ".join(str(exc).split())[-120:])
            continue
        x = np.eye(4)
        x[:3, :3], x[:3, 3] = r, np.asarray(t).ravel()
        if not np.all(np.isfinite(x)):
            if m == method:
                raise CalibrationError(f"calibrate: method {m} failed or gave a non-finite result (degenerate "
                                       "motions, or wrong target poses: check --target and --squares)")
            log.warning("calibrate: method %s gave a non-finite result; left out", m)
            continue
        u, _, vt = np.linalg.svd(x[:3, :3])
        x[:3, :3] = u @ vt
        by_method[m] = x
    best = by_method[method]
    diffs_r = {m: float(np.degrees(rotation_angle_rad(best, x))) for m, x in by_method.items()}
    diffs_t = {m: float(np.linalg.norm(best[:3, 3] - x[:3, 3]) * 1e3) for m, x in by_method.items()}
    agreement = {"reference": method, "rotation_deg": diffs_r, "translation_mm": diffs_t,
                 "max_rotation_deg": max(diffs_r.values()), "max_translation_mm": max(diffs_t.values())}
    res = target_residuals(f2b, t2c, best)
    res["by_method_rms_translation_mm"] = {m: target_residuals(f2b, t2c, x)["rms_translation_mm"]
                                          for m, x in by_method.items()}
    return HandEyeResult(best, method, by_method, agreement, res, len(f2b))


def detect_target(color_rgb: np.ndarray, target: TargetConfig, camera_matrix: np.ndarray,
                  dist_coeffs: np.ndarray | None = None, min_corners: int = 6) -> np.ndarray | None:
    """Pose of the target in the camera, ``target2cam`` (4, 4), or None when not found.

    Parameters
    ----------
    color_rgb : (H, W, 3) uint8
    target : TargetConfig
    camera_matrix : (3, 3) float64, pixels
    dist_coeffs : (K,) float64 or None (no distortion)
    min_corners : int
        Fewer detected corners means not found.
    """
    import cv2  # start-up: OpenCV on first use

    gray = cv2.cvtColor(np.ascontiguousarray(color_rgb), cv2.COLOR_RGB2GRAY)
    dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64)
    if target.kind == "charuco":
        board = target.charuco_board()
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        if ids is None or len(ids) < min_corners:
            return None
        obj = board.getChessboardCorners()[ids.ravel()].astype(np.float64)
        img = corners.reshape(-1, 2).astype(np.float64)
    else:
        size = (target.squares_x - 1, target.squares_y - 1)
        ok, corners = cv2.findChessboardCorners(gray, size)
        if not ok:
            return None
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-4))
        gx, gy = np.meshgrid(np.arange(1, size[0] + 1), np.arange(1, size[1] + 1))
        obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) * target.square_m
        img = corners.reshape(-1, 2).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, np.asarray(camera_matrix, dtype=np.float64), dist,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    return _pose(rvec.ravel(), tvec.ravel())


def _pose(rvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotvec_to_matrix(rvec)
    m[:3, 3] = t
    return m


def calibrate_scan_folder(folder: str | os.PathLike, target: TargetConfig, method: str = "park",
                          out: str | os.PathLike | None = None,
                          apply_to: Sequence[str | os.PathLike] = (), max_rms_mm: float = 10.0,
                          max_rms_deg: float = 2.0) -> HandEyeResult:
    """Calibrate from a scan folder of target views (colour + ``flange2base`` per frame).

    Capture it with ``cadless capture DIR --mode stop-and-go`` at 10-20 robot poses where
    the target is in view. Writes ``cam2flange`` JSON (``out``, default
    ``DIR/cam2flange.json``) and, for each folder in ``apply_to``, replaces its
    ``scan.json`` ``cam2flange`` (the old value is kept as ``cam2flange_previous``).

    Raises
    ------
    ScanFormatError
        The folder is not a scan folder; a frame has no ``flange2base``.
    CalibrationError
        The target is found in fewer than 3 frames, or the residual RMS exceeds
        ``max_rms_mm`` / ``max_rms_deg`` (wrong target geometry, a moved target, TCP instead
        of flange poses); nothing is written then.
    """
    target = target.check()
    scan = read_scan(folder)
    k = scan.camera.matrix()
    f2b, t2c, used, missed = [], [], [], []
    for i, fr in enumerate(scan.frames):
        if fr.flange2base is None:
            raise ScanFormatError(f"{scan.root / 'scan.json'} frames[{i}]: no flange2base (calibration needs "
                                  "the robot's flange pose at every view)")
        color, _ = load_frame(scan, i)
        pose = detect_target(color, target, k)
        if pose is None:
            missed.append(i)
            continue
        f2b.append(fr.flange2base)
        t2c.append(pose)
        used.append(i)
    if missed:
        log.warning("calibrate: target not found in frames %s of %s", missed, scan.root)
    if len(used) < 3:
        raise CalibrationError(f"{scan.root}: the {target.kind} target was found in {len(used)} of "
                               f"{len(scan.frames)} frames; need at least 3 (10-20 recommended)")
    res = calibrate_hand_eye(np.array(f2b), np.array(t2c), method)
    r = res.residuals
    if r["rms_translation_mm"] > max_rms_mm or r["rms_rotation_deg"] > max_rms_deg:
        raise CalibrationError(f"{scan.root}: hand-eye residual RMS {r['rms_translation_mm']:.1f} mm / "
                               f"{r['rms_rotation_deg']:.2f} deg exceeds {max_rms_mm:g} mm / {max_rms_deg:g} deg: "
                               "wrong target size or type, a target that moved, or TCP instead of flange poses")
    doc = res.to_json()
    doc.update({"frames_used": used, "frames_without_target": missed, "scan": str(scan.root),
                "target": {"kind": target.kind, "squares": [target.squares_x, target.squares_y],
                           "square_m": target.square_m, "marker_m": target.marker_m,
                           "dictionary": target.dictionary}})
    out_path = Path(out) if out else scan.root / "cam2flange.json"
    _write_atomic(out_path, json.dumps(doc, indent=1))
    for s in apply_to:
        apply_cam2flange(s, res.cam2flange, str(out_path))
    return res


def apply_cam2flange(scan_dir: str | os.PathLike, cam2flange: np.ndarray, source: str = "") -> Path:
    """Replace ``cam2flange`` in a scan folder's ``scan.json`` (atomically); returns its path.

    The previous value is kept as ``cam2flange_previous`` and ``hand_eye.source`` says where
    the new one came from.
    """
    scan = read_scan(scan_dir, check_images=False)
    path = scan.root / "scan.json"
    doc = json.loads(path.read_text())
    doc["cam2flange_previous"] = doc.get("cam2flange")
    doc["cam2flange"] = check_transform(cam2flange, "cam2flange").tolist()
    doc["hand_eye"] = {"source": source}
    _write_atomic(path, json.dumps(doc, indent=1))
    return path


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, text)


def random_rotation(rng: np.random.Generator, angle_rad: float) -> np.ndarray:
    """A rotation of exactly ``angle_rad`` about a random axis (for noise in tests and benchmarks)."""
    axis = rng.normal(size=3)
    return rotvec_to_matrix(axis / np.linalg.norm(axis) * angle_rad)


__all__ = ["METHODS", "TargetConfig", "HandEyeResult", "CalibrationError", "calibrate_hand_eye", "detect_target",
           "calibrate_scan_folder", "apply_cam2flange", "target_residuals", "random_rotation"]
