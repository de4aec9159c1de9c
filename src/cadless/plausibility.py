"""Plausibility of a scan before anything is planned: refuse what would give a wrong program.

A scan can pass every format check and still be wrong in a way that moves the whole
program: the robot poses do not follow the camera, the hand-eye calibration is missing,
the intrinsics are typed wrong. The fused model is then wrong but looks fine, and the
tool paths sit centimetres off (or under) the real part. These checks run before
planning, on the scan, the camera poses, the fitted table and the planned contacts; each
failure is a refusal (:class:`ImplausibleScanError`, exit 1) naming what is wrong and its
figures. ``cadless run --allow-implausible NAME`` (repeatable) overrides one check
explicitly; the override is recorded in ``metrics.json`` (``plausibility``, ``warnings``).

Checks (:data:`CHECKS`):

``hand-eye``
    A robot scan (``robot.model`` set) whose ``scan.json`` has no ``cam2flange``: the
    camera would silently be placed at the flange. Also a hand-eye translation above
    0.3 m (a D415 sits centimetres from the flange; metres typed as millimetres?).
``robot-poses``
    A flange pose farther from the base than the robot can reach (1.0 m for a UR5e,
    whose reach is 0.85 m).
``intrinsics``
    A field of view outside 15..130 deg, pixels far from square (fx/fy outside
    0.8..1.25) or a principal point more than 25 % of the image off its centre; for a
    camera named D415, a vertical field of view outside 42.5 +- 6 deg (the D415's colour
    VFOV; its depth VFOV is 40 deg), fx/fy outside 0.95..1.05, or a principal point more
    than 4 % off the centre (factory calibrations: within about 1 %).
``static-poses``
    Two frames with the same camera pose (within 0.5 mm and 0.1 deg) whose depth images
    differ by more than the sensor noise allows: the camera moved, the recorded pose did
    not (a stale pose stream, or every frame given the same pose).
``view-agreement``
    Overlapping views whose surfaces do not coincide: each view's depth points are
    mapped into the other view with the two camera poses and compared with that view's
    depth, point to plane (:func:`view_disagreement`). A frame whose median disagreement
    with its overlapping views exceeds ``max(2 mm, 4 x sqrt(2) x sensor noise)`` (6 x for a
    sensor without a noise model of its own) has a wrong pose (shifted, duplicated,
    swapped). Hand-written on purpose beside :mod:`cadless.poses.consistency` (the hybrid
    calibration's measure): measured on the same scans, that one takes 1.2-1.5 s for 8
    full-size views against 0.1-0.3 s here, finds no overlapping pair on the APC shelf
    scene, and its texture term falls to 0.24 on good scans with the harsh preset's
    hand-eye error, too low a margin to refuse on; the point-to-plane measure here is
    drawn evenly over surface orientations and skips occluded points instead.
``odometry-drift``
    Image-only poses (``--poses odometry``) of a robot scan farther from the robot's poses
    (flange pose x hand-eye, anchored at the same first frame) than both can be right:
    more than ``max(10 mm, 1 % of the camera's path)`` or 2 deg RMS over the frames, while
    the robot's poses agree with the views (``view-agreement`` on them). The robot's poses
    are good to the hand-eye error twice over (a 1 mm / 0.2 deg hand-eye error moves a
    view at 0.5 m by at most about 5 mm / 0.4 deg relative to the first frame); the 1 %
    is the odometry's own accuracy target. Then the images do not pin down the motion (a
    plain table and a rotationally symmetric part let the odometry turn the whole scene
    about the part's axis: both pose sets agree with the views) and the odometry is
    refused. Where the robot's poses disagree with the views (a stale pose stream), the
    odometry is kept.
``table-tilt``
    The fitted table plane tilted more than 3 deg from the base frame's z axis (the robot
    stands on, or beside, a level table; a tilted "table" is a wrong pose or a wrong
    plane).
``below-table``
    A contact waypoint more than 2 mm (the table plane's RANSAC inlier distance) below
    the table plane: the tool would push into the table.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.camera import project, unproject
from cadless.errors import ConfigError, InputError, StageError

log = logging.getLogger(__name__)

CHECKS = ("hand-eye", "robot-poses", "intrinsics", "static-poses", "view-agreement", "odometry-drift",
          "table-tilt", "below-table")
#: Largest distance of the robot models' flange from the base origin, metres, with a margin.
#: The UR5e's "850 mm reach" is measured from the shoulder to the wrist; the flange itself
#: gets 1.125 m from the base origin (the DH forward kinematics sampled over the joint
#: space: tests/test_plausibility.py), so 1.15 m.
ROBOT_REACH_M = {"UR5e": 1.15}
#: D415 depth noise: sigma_z = z^2 * subpixel / (focal_px * baseline) (Intel's tuning guide).
D415_SUBPIXEL, D415_BASELINE_M, D415_DEPTH_HFOV_DEG = 0.08, 0.055, 65.0
#: Other structured-light / time-of-flight RGB-D cameras: sigma_z = k z^2 (Khoshelham and
#: Elberink 2012, Kinect: 2.85e-3 /m).
GENERIC_NOISE_PER_M = 2.85e-3
#: A point of one view farther than this behind the surface another view sees along the
#: same ray is taken as hidden from that view (not compared), metres: the distance gate, so
#: a point within it counts (clipped) whatever side it lies on. (10 mm let a frame raised
#: by 30 mm hide: its points fell behind and were dropped.)
OCCLUSION_M = 0.030
#: Surface seen more than 75 deg off its normal is not compared (cos 75 deg).
MIN_INCIDENCE_COS = 0.26


class ImplausibleScanError(StageError):
    """A scan (or what it gives) is implausible; nothing is planned from it.

    Attributes
    ----------
    check : str
        Which check (one of :data:`CHECKS`), the name ``--allow-implausible`` takes.
    """

    def __init__(self, check: str, message: str):
        super().__init__(f"implausible scan ({check}): {message}; if it is right, pass "
                         f"--allow-implausible {check}")
        self.check = check


@dataclass(frozen=True)
class PlausibilityConfig:
    """Thresholds of the checks (SI units; see the module docstring for where they come from)."""

    max_hand_eye_translation_m: float = 0.3
    fov_range_deg: tuple[float, float] = (15.0, 130.0)
    aspect_range: tuple[float, float] = (0.8, 1.25)
    d415_vfov_deg: float = 42.5
    d415_vfov_tolerance_deg: float = 6.0
    d415_aspect_range: tuple[float, float] = (0.95, 1.05)
    principal_point_offset: float = 0.25
    d415_principal_point_offset: float = 0.04
    same_pose_translation_m: float = 0.0005
    same_pose_rotation_deg: float = 0.1
    view_min_disagreement_m: float = 0.002
    view_noise_factor: float = 4.0
    view_noise_factor_unknown_sensor: float = 6.0
    view_samples: int = 3000
    view_max_views: int = 16
    odometry_drift_min_m: float = 0.010
    odometry_drift_path_fraction: float = 0.01
    odometry_drift_rotation_deg: float = 2.0
    max_table_tilt_deg: float = 3.0
    below_table_m: float = 0.002

    def check(self) -> PlausibilityConfig:
        for f in ("max_hand_eye_translation_m", "view_min_disagreement_m", "view_noise_factor",
                  "max_table_tilt_deg", "below_table_m", "same_pose_translation_m", "same_pose_rotation_deg",
                  "odometry_drift_min_m", "odometry_drift_path_fraction", "odometry_drift_rotation_deg"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"plausibility.{f}: expected a positive number, got {v!r}")
        if not 2 <= self.view_max_views <= 64 or not 100 <= self.view_samples <= 100_000:
            raise ConfigError("plausibility.view_max_views must be 2..64 and view_samples 100..100000")
        return self


@dataclass(frozen=True)
class Finding:
    """The outcome of one check: ``ok`` False is a refusal (unless overridden)."""

    check: str
    ok: bool
    message: str = ""
    figures: dict[str, Any] = field(default_factory=dict)


class Plausibility:
    """The findings of a run, in order; :meth:`enforce` raises on the first refused one.

    Parameters
    ----------
    allowed : iterable of str
        Checks the user overrode (``--allow-implausible``).
    """

    def __init__(self, allowed: Iterable[str] = ()):
        allowed = set(allowed)
        unknown = allowed - set(CHECKS) - {"all"}
        if unknown:
            raise InputError(f"--allow-implausible: unknown check(s) {sorted(unknown)}; expected some of "
                             f"{', '.join(CHECKS)} or all")
        self.allowed = set(CHECKS) if "all" in allowed else allowed
        self.findings: list[Finding] = []
        self.warnings: list[str] = []

    def enforce(self, findings: Finding | Iterable[Finding]) -> None:
        """Record findings; raise :class:`ImplausibleScanError` for a failed, not allowed one."""
        for f in [findings] if isinstance(findings, Finding) else findings:
            self.findings.append(f)
            if f.ok:
                continue
            if f.check not in self.allowed:
                raise ImplausibleScanError(f.check, f.message)
            w = f"plausibility check {f.check} overridden (--allow-implausible): {f.message}"
            log.info(w)  # the command prints the run's warnings
            self.warnings.append(w)

    def to_json(self) -> dict[str, Any]:
        return {f.check: {"ok": f.ok, **({"message": f.message} if f.message else {}), **f.figures}
                for f in self.findings}


# ------------------------------------------------------------------------------ the scan


def check_hand_eye(scan: Any, cfg: PlausibilityConfig) -> Finding:
    """``hand-eye``: a robot scan must give ``cam2flange``, at a plausible distance."""
    t = float(np.linalg.norm(scan.cam2flange[:3, 3]))
    figures = {"cam2flange_translation_m": round(t, 6), "limit_m": cfg.max_hand_eye_translation_m}
    if scan.robot_model is not None and not getattr(scan, "hand_eye_given", True):
        return Finding("hand-eye", False, f"{scan.root / 'scan.json'} has no cam2flange (the hand-eye "
                       "calibration) but records a robot; the camera would be taken to sit at the flange. "
                       "Calibrate with `cadless calibrate` and add cam2flange", figures)
    if t > cfg.max_hand_eye_translation_m:
        return Finding("hand-eye", False, f"cam2flange puts the camera {t:.3g} m from the flange (expected under "
                       f"{cfg.max_hand_eye_translation_m:g} m; millimetres written as metres?)", figures)
    return Finding("hand-eye", True, figures=figures)


def check_robot_poses(scan: Any) -> Finding:
    """``robot-poses``: every flange pose within the robot's reach (known robot models)."""
    reach = ROBOT_REACH_M.get(scan.robot_model or "")
    f2b = [(f.index, f.flange2base) for f in scan.frames if f.flange2base is not None]
    if reach is None or not f2b:
        return Finding("robot-poses", True, figures={"checked": False})
    dist = np.array([np.linalg.norm(m[:3, 3]) for _, m in f2b])
    worst = int(np.argmax(dist))
    figures = {"max_flange_distance_m": round(float(dist[worst]), 4), "reach_m": reach}
    if dist[worst] > reach:
        return Finding("robot-poses", False, f"frames[{f2b[worst][0]}].flange2base puts the flange "
                       f"{dist[worst]:.3g} m from the base; a {scan.robot_model} reaches {reach:g} m "
                       "(millimetres written as metres, or another robot's frame?)", figures)
    return Finding("robot-poses", True, figures=figures)


def check_intrinsics(camera: Any, cfg: PlausibilityConfig) -> Finding:
    """``intrinsics``: field of view, pixel aspect and principal point against the sensor model."""
    hfov = math.degrees(2 * math.atan(camera.width / (2 * camera.fx)))
    vfov = math.degrees(2 * math.atan(camera.height / (2 * camera.fy)))
    aspect = camera.fx / camera.fy
    figures = {"hfov_deg": round(hfov, 2), "vfov_deg": round(vfov, 2), "fx_over_fy": round(aspect, 4)}
    lo, hi = cfg.fov_range_deg
    problems = []
    if not (lo <= hfov <= hi and lo <= vfov <= hi):
        problems.append(f"field of view {hfov:.1f} x {vfov:.1f} deg is outside {lo:g}..{hi:g} deg")
    alo, ahi = cfg.d415_aspect_range if _is_d415(camera) else cfg.aspect_range
    if not alo <= aspect <= ahi:
        problems.append(f"fx/fy = {aspect:.3f} is outside {alo:g}..{ahi:g}")
    off = max(abs(camera.cx - (camera.width - 1) / 2) / camera.width,
              abs(camera.cy - (camera.height - 1) / 2) / camera.height)
    figures["principal_point_offset"] = round(off, 4)
    off_limit = cfg.d415_principal_point_offset if _is_d415(camera) else cfg.principal_point_offset
    if off > off_limit:
        problems.append(f"principal point ({camera.cx:g}, {camera.cy:g}) is {100 * off:.1f} % of the image off its "
                        f"centre (at most {100 * off_limit:g} %)")
    if _is_d415(camera) and abs(vfov - cfg.d415_vfov_deg) > cfg.d415_vfov_tolerance_deg:
        problems.append(f"vertical field of view {vfov:.1f} deg contradicts the D415's "
                        f"{cfg.d415_vfov_deg:g} +- {cfg.d415_vfov_tolerance_deg:g} deg")
    if problems:
        return Finding("intrinsics", False, f"camera intrinsics (fx {camera.fx:g}, fy {camera.fy:g}, "
                       f"{camera.width}x{camera.height}): " + "; ".join(problems), figures)
    return Finding("intrinsics", True, figures=figures)


def _is_d415(camera: Any) -> bool:
    return "d415" in str(getattr(camera, "model", "")).lower()


def check_scan(scan: Any, cfg: PlausibilityConfig) -> list[Finding]:
    """The checks that need only ``scan.json``: hand-eye, robot poses, intrinsics."""
    return [check_hand_eye(scan, cfg), check_robot_poses(scan), check_intrinsics(scan.camera, cfg)]


# ------------------------------------------------------------------------------ the images


def depth_noise_m(camera: Any, depth_m: np.ndarray | float) -> np.ndarray:
    """Depth RMS error (metres) of ``camera`` at ``depth_m``: the D415 model, else Kinect-like."""
    z = np.asarray(depth_m, dtype=np.float64)
    if _is_d415(camera):
        # the stereo imagers' focal length at the native width (the image may be scaled down)
        width = max(camera.width, 848)
        focal = (width / 2) / math.tan(math.radians(D415_DEPTH_HFOV_DEG) / 2)
        return z * z * D415_SUBPIXEL / (focal * D415_BASELINE_M)
    return GENERIC_NOISE_PER_M * z * z


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, float(c)))))


def check_static_poses(cam2base: np.ndarray, camera: Any, depths: Sequence[np.ndarray],
                       cfg: PlausibilityConfig, frames: Sequence[int] | None = None) -> Finding:
    """``static-poses``: frames with the same pose must see the same depth.

    Each frame whose camera pose agrees within ``same_pose_*`` with an earlier frame's is
    compared with the first such frame: the median absolute depth difference over pixels
    valid in both (every 4th pixel of every 4th row) against the sensor noise (6 sigma of
    a difference at the median depth, at least 2 mm). One comparison per frame at most.
    """
    frames = list(range(len(cam2base))) if frames is None else list(frames)
    t = cam2base[:, :3, 3]
    worst, pairs = (0.0, None), 0
    for i in range(1, len(t)):
        close = np.flatnonzero(np.linalg.norm(t[:i] - t[i], axis=1) < cfg.same_pose_translation_m)
        ref = next((int(r) for r in close if _rotation_deg(cam2base[r], cam2base[i]) <= cfg.same_pose_rotation_deg),
                   None)
        if ref is None:
            continue
        pairs += 1
        ratio = _depth_change_ratio(depths[ref][::4, ::4], depths[i][::4, ::4], camera)
        if ratio > worst[0]:
            worst = (ratio, (frames[ref], frames[i]))
    figures = {"same_pose_pairs": pairs, "worst_ratio_to_limit": round(worst[0], 3)}
    if worst[0] > 1.0:
        i, j = worst[1]
        return Finding("static-poses", False, f"frames {i} and {j} carry the same camera pose but their depth "
                       f"images differ {worst[0]:.1f}x more than the sensor noise allows: the camera moved and "
                       "the recorded pose did not (stale or copied robot poses)", figures)
    return Finding("static-poses", True, figures=figures)


def _depth_change_ratio(a: np.ndarray, b: np.ndarray, camera: Any) -> float:
    """Median |depth a - depth b| over the pixels valid in both, over what the noise allows."""
    if a.shape != b.shape:
        return 0.0
    both = (a > 0) & (b > 0)
    if both.sum() < 50:   # one sees a surface where the other sees none: they differ
        return 10.0 if max((a > 0).sum(), (b > 0).sum()) > 200 else 0.0
    za = a[both].astype(np.float64) / camera.depth_scale
    zb = b[both].astype(np.float64) / camera.depth_scale
    limit = max(0.002, 6 * math.sqrt(2) * float(depth_noise_m(camera, np.median(za))))
    return float(np.median(np.abs(za - zb))) / limit


@dataclass(frozen=True)
class PairDisagreement:
    """How two views' surfaces disagree under their camera poses.

    Attributes
    ----------
    i, j : int
        Frame indices (into the arrays given).
    median_m : float, metres
        Point-to-plane distance of view j's depth points to view i's surface: the median
        over each surface orientation present (dominant axis and sign of the base-frame
        normal), the largest of those medians; each distance clipped at the gate.
    points : int
        View j's points that fell on view i's valid depth.
    depth_m : float, metres
        Median depth of those points in view i (sets the expected noise).
    """

    i: int
    j: int
    median_m: float
    points: int
    depth_m: float


@dataclass(frozen=True)
class _Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float


def view_disagreement(cam2base: np.ndarray, camera: Any, depths: Sequence[np.ndarray],
                      pairs: Iterable[tuple[int, int]] | None = None, samples: int = 3000,
                      gate_m: float = 0.03, min_points: int = 50) -> list[PairDisagreement]:
    """Per pair of overlapping views, the point-to-plane disagreement of their depth maps.

    View j's points (drawn evenly over the surface orientations) are mapped into view i
    with the two camera poses and projected onto its depth map; their distance to the
    plane of view i's surface at that pixel is taken, unless they lie more than
    :data:`OCCLUSION_M` behind it (hidden from view i). A plane hides a shift within it,
    so the orientations are judged apart and the worst one counts (:func:`_binned_median`).
    The depth maps are read at about 320 columns.

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
        Camera poses (optical frame -> base frame).
    camera : CameraIntrinsics
        Pinhole intrinsics of the depth images, with ``depth_scale`` (units per metre).
    depths : sequence of N (H, W) uint16
        Depth images, 0 = no data.
    pairs : iterable of (i, j), optional
        Which ordered pairs to measure (view j's points against view i's surface);
        default every pair ``i < j``.
    samples : int
        Points drawn from view j (a fixed, seeded subset: the result is deterministic).
    gate_m : float, metres
        Distances are clipped here.
    min_points : int
        Pairs with fewer points on view i's valid depth are left out (no overlap).

    Returns
    -------
    list of PairDisagreement
        One per overlapping pair, in the order of ``pairs``.
    """
    n = len(cam2base)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)] if pairs is None else list(pairs)
    views = ViewPairs(camera, samples, gate_m, min_points)
    for d, c in zip(depths, cam2base):
        views.add(d, c, measure=False)
    return [r for r in (views.pair(i, j) for i, j in pairs) if r is not None]


class ViewPairs:
    """The views of :func:`view_disagreement`, added one by one, and their pairs measured as they come.

    A live scan adds each frame as it arrives (:mod:`cadless.live`), so that after the last
    one only its own pairs remain: the points drawn from each view (a seeded stream, drawn
    view after view in order) and every pair's figure are those :func:`view_disagreement`
    gives for the same views, bitwise (tested).

    Parameters
    ----------
    camera : CameraIntrinsics
    samples, gate_m, min_points
        As :func:`view_disagreement`'s.
    """

    def __init__(self, camera: Any, samples: int = 3000, gate_m: float = 0.03, min_points: int = 50):
        # Every k-th pixel of every k-th row (about 320 columns): the same pinhole with fx/k,
        # cx/k, and 1/k^2 of the work; a few thousand points per view need no more.
        k = max(1, camera.width // 320)
        self.k, self.depth_scale = k, camera.depth_scale
        self.camera = _Pinhole(camera.fx / k, camera.fy / k, camera.cx / k, camera.cy / k)
        self.samples, self.gate_m, self.min_points = samples, gate_m, min_points
        self.rng = np.random.default_rng(0)
        self.z: list[np.ndarray] = []
        self.drawn: list[np.ndarray] = []
        self.cam2base: list[np.ndarray] = []
        self.base2cam: list[np.ndarray] = []
        self.measured: dict[tuple[int, int], PairDisagreement | None] = {}

    def add(self, depth: np.ndarray, cam2base: np.ndarray, measure: bool = True) -> None:
        """Add a view ((H, W) uint16 depth, (4, 4) cam2base); ``measure``: its pairs with the
        views before it, both directions, now."""
        z = np.asarray(depth[::self.k, ::self.k], dtype=np.float32) / np.float32(self.depth_scale)
        self.z.append(z)
        self.drawn.append(_draw_points(z, self.camera, self.samples, self.rng, cam2base, 1))
        self.cam2base.append(np.asarray(cam2base, np.float64))
        self.base2cam.append(np.linalg.inv(self.cam2base[-1]))
        if measure:
            j = len(self.z) - 1
            for i in range(j):
                self.pair(i, j)
                self.pair(j, i)

    def pair(self, i: int, j: int) -> PairDisagreement | None:
        """View j's points against view i's surface (None: no overlap), measured once."""
        if (i, j) not in self.measured:
            self.measured[(i, j)] = self._measure(i, j)
        return self.measured[(i, j)]

    def _measure(self, i: int, j: int) -> PairDisagreement | None:
        q = self.drawn[j]
        if len(q) == 0:
            return None
        j2i = self.base2cam[i] @ self.cam2base[j]
        q_i = q @ j2i[:3, :3].T + j2i[:3, 3]
        res = _point_to_plane(self.z[i], self.camera, q_i, 1)
        if res is None or len(res[0]) < self.min_points:
            return None
        dist, depth, nrm = res
        clipped = np.minimum(np.abs(dist), self.gate_m)
        return PairDisagreement(i, j, _binned_median(clipped, nrm @ self.cam2base[i][:3, :3].T), len(dist),
                                float(np.median(depth)))


def _binned_median(dist: np.ndarray, normals_base: np.ndarray, min_share: float = 0.05) -> float:
    """Largest median of ``dist`` over the surface orientations present.

    The points are binned by the dominant axis (and sign) of their base-frame normal. A
    plane hides a shift within it (the table hides any horizontal shift): only surfaces
    facing another way reveal it, so each orientation with at least ``min_share`` of the
    points (and 30 points) is judged on its own, and the worst one counts.
    """
    axis = np.argmax(np.abs(normals_base), axis=1)
    sign = np.take_along_axis(normals_base, axis[:, None], axis=1)[:, 0] > 0
    key = axis * 2 + sign
    worst = float(np.median(dist))
    for k in np.unique(key):
        m = key == k
        if m.sum() >= max(30, min_share * len(dist)):
            worst = max(worst, float(np.median(dist[m])))
    return worst


def _draw_points(z: np.ndarray, camera: Any, samples: int, rng: np.random.Generator, cam2base: np.ndarray,
                 step: int) -> np.ndarray:
    """(M, 3) camera-frame points of up to ``samples`` valid pixels of the depth map ``z`` (metres).

    Drawn evenly over the surface orientations (the dominant axis and sign of the base-frame
    normal, from the neighbours ``step`` pixels away): the table fills most pixels, and a
    uniform draw would leave the part's sides, which reveal horizontal shifts, a few points.
    """
    h, w = z.shape
    v, u = np.mgrid[step:h - step, step:w - step]
    u, v = u.ravel(), v.ravel()
    ok = (z[v, u] > 0) & (z[v, u + step] > 0) & (z[v, u - step] > 0) & (z[v + step, u] > 0) & (z[v - step, u] > 0)
    u, v = u[ok], v[ok]
    if len(u) > 8 * samples:  # dense depth: every other pixel is plenty (and 4x less work)
        keep = (u % 2 == 0) & (v % 2 == 0)
        u, v = u[keep], v[keep]

    def point(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        return unproject(camera, uu, vv, z[vv, uu])

    nrm = np.cross(point(u + step, v) - point(u - step, v), point(u, v + step) - point(u, v - step)) @ cam2base[:3, :3].T
    axis = np.argmax(np.abs(nrm), axis=1)
    key = axis * 2 + (np.take_along_axis(nrm, axis[:, None], axis=1)[:, 0] > 0)
    order = rng.permutation(len(u))
    groups = [order[key[order] == k] for k in range(6)]
    quota = samples // 6
    pick = [g[:quota] for g in groups]
    rest = np.concatenate([g[quota:] for g in groups])
    pick.append(rest[: max(0, samples - sum(len(p) for p in pick))])
    sel = np.concatenate(pick).astype(np.int64)
    return point(u[sel], v[sel])


def _point_to_plane(z: np.ndarray, camera: Any, q: np.ndarray, step: int
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """Signed distances of points ``q`` (camera frame of ``z``) to the surface of depth map ``z``.

    The surface normal at the pixel each point projects to comes from the neighbours
    ``step`` pixels away; points off the image, behind the camera, or on pixels without
    depth (or with a neighbour without depth) are left out. Returns (distances, depths).
    """
    h, w = z.shape
    front = q[:, 2] > 1e-3
    q = q[front]
    if not len(q):
        return None
    u, v = (np.rint(c).astype(np.int64) for c in project(camera, q))
    inside = (u >= step) & (u < w - step) & (v >= step) & (v < h - step)
    q, u, v = q[inside], u[inside], v[inside]

    def point(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        return unproject(camera, uu, vv, z[vv, uu])

    p = point(u, v)
    du = point(u + step, v) - point(u - step, v)
    dv = point(u, v + step) - point(u, v - step)
    ok = (p[:, 2] > 0) & (z[v, u + step] > 0) & (z[v, u - step] > 0) & (z[v + step, u] > 0) & (z[v - step, u] > 0)
    nrm = np.cross(du, dv)
    norm = np.linalg.norm(nrm, axis=1)
    ok &= norm > 0
    # Only surface seen at most 75 deg off its normal (the D415 reports none beyond): a
    # normal from noisy depth turns across the ray, and the distance along it would hide
    # the depth error.
    ray = np.linalg.norm(p, axis=1)
    ok &= np.abs(np.einsum("ij,ij->i", nrm, p)) >= MIN_INCIDENCE_COS * norm * np.maximum(ray, 1e-12)
    if not ok.any():
        return None
    # A point well behind the surface this view sees is hidden from it (occluded), which
    # says nothing about the poses; a point in front of it lies in space this view saw
    # empty, which contradicts them.
    ok &= q[:, 2] <= p[:, 2] + OCCLUSION_M
    if not ok.any():
        return None
    nrm = nrm[ok] / norm[ok, None]
    return np.einsum("ij,ij->i", q[ok] - p[ok], nrm), p[ok, 2], nrm


def view_subset(n: int, max_views: int) -> np.ndarray:
    """The views of ``n`` that :func:`check_view_agreement` measures: at most ``max_views``, evenly spread."""
    return np.unique(np.linspace(0, n - 1, min(n, max_views)).round().astype(int))


def check_view_agreement(cam2base: np.ndarray, camera: Any, depths: Sequence[np.ndarray],
                         cfg: PlausibilityConfig, frames: Sequence[int] | None = None,
                         views: ViewPairs | None = None) -> Finding:
    """``view-agreement``: every view's surface coincides with its overlapping views'.

    Measured on at most ``view_max_views`` views spread over the scan, both directions of
    every pair; a pair counts with the direction that agrees best (occlusion is one-sided).
    A frame fails when the median, over its overlapping partners, of the pairs'
    disagreement exceeds ``max(view_min_disagreement_m, view_noise_factor x sqrt(2) x
    sigma_z)`` at the pairs' depth; for a sensor without a noise model of its own (not a
    D415: the Kinect-class model is a guess) the factor is
    ``view_noise_factor_unknown_sensor``, so that only gross errors are refused there.

    What it catches (measured, docs/safety.md): poses shifted by a frame, duplicated,
    swapped, a missing hand-eye, a frame displaced along the view by 10 mm or more. What
    it cannot see: a shift within a plane that fills the views (the table hides
    horizontal shifts of a few mm), and a pose replaced by its mirror image on a
    symmetric scan path around a symmetric part.

    ``views``: the views of :func:`view_subset` already added in order (a live scan's,
    :class:`ViewPairs`), their pairs measured or not; the figures are the same.
    """
    frames = list(range(len(cam2base))) if frames is None else list(frames)
    if len(cam2base) < 2:
        return Finding("view-agreement", True, figures={"pairs": 0})
    sub = view_subset(len(cam2base), cfg.view_max_views)
    pairs = [(a, b) for a in range(len(sub)) for b in range(len(sub)) if a != b]
    if views is not None and len(views.z) == len(sub):
        res = [r for r in (views.pair(a, b) for a, b in pairs) if r is not None]
    else:
        res = view_disagreement(cam2base[sub], camera, [depths[k] for k in sub], pairs, cfg.view_samples)
    if not res:
        return Finding("view-agreement", True, figures={"pairs": 0})
    # Occlusion is one-sided (a top view sees none of the sides a side view sees, so those
    # points land under its top face): a pair counts in the direction that agrees best.
    directed = {(r.i, r.j): r for r in res}
    factor = cfg.view_noise_factor if _is_d415(camera) else cfg.view_noise_factor_unknown_sensor
    per_frame: dict[int, list[float]] = {}
    for (i, j), r in directed.items():
        if i > j and (j, i) in directed:
            continue
        best = min((x for x in (r, directed.get((j, i))) if x is not None), key=lambda x: x.median_m)
        limit = max(cfg.view_min_disagreement_m,
                    factor * math.sqrt(2) * float(depth_noise_m(camera, best.depth_m)))
        for k in (i, j):
            per_frame.setdefault(k, []).append(best.median_m / limit)
    score = {k: float(np.median(v)) for k, v in per_frame.items()}
    worst = max(score, key=score.get)
    medians = np.array([r.median_m for r in res])
    figures = {"pairs": len(res), "median_disagreement_m": round(float(np.median(medians)), 6),
               "max_pair_disagreement_m": round(float(medians.max()), 6),
               "worst_frame": int(frames[sub[worst]]), "worst_ratio_to_limit": round(score[worst], 3)}
    if score[worst] > 1.0:
        bad = sorted(int(frames[sub[k]]) for k, s in score.items() if s > 1.0)
        return Finding("view-agreement", False, f"the views of frames {_list(bad)} do not agree with the "
                       f"overlapping views (frame {frames[sub[worst]]}: {score[worst]:.1f}x the disagreement the "
                       "sensor noise allows; median over all pairs "
                       f"{1e3 * float(np.median(medians)):.1f} mm): their camera poses are wrong (shifted, "
                       "duplicated or swapped robot poses, or a wrong hand-eye)", figures)
    return Finding("view-agreement", True, figures=figures)


def check_odometry_drift(cam2base: np.ndarray, robot_cam2base: np.ndarray, camera: Any,
                         depths: Sequence[np.ndarray], cfg: PlausibilityConfig,
                         frames: Sequence[int] | None = None) -> Finding:
    """``odometry-drift``: image-only poses no farther from the robot's than both can be right.

    Parameters
    ----------
    cam2base, robot_cam2base : (N, 4, 4) float64
        The odometry's camera poses and the robot's (flange pose x hand-eye) of the same frames.
    camera : CameraIntrinsics
    depths : sequence of N (H, W) uint16
    cfg : PlausibilityConfig
    frames : sequence of int, optional
        Scan frame indices (for the message).

    Returns
    -------
    Finding
        Refused when a frame is beyond the limit (module docstring) and the robot's poses
        agree with the views.
    """
    frames = list(range(len(cam2base))) if frames is None else list(frames)
    dt = np.linalg.norm(cam2base[:, :3, 3] - robot_cam2base[:, :3, 3], axis=1)
    dr = np.array([_rotation_deg(r, c) for r, c in zip(robot_cam2base, cam2base)])
    path = float(np.linalg.norm(np.diff(robot_cam2base[:, :3, 3], axis=0), axis=1).sum())
    limit = max(cfg.odometry_drift_min_m, cfg.odometry_drift_path_fraction * path)
    rms_t, rms_r = float(np.sqrt(np.mean(dt ** 2))), float(np.sqrt(np.mean(dr ** 2)))
    figures: dict[str, Any] = {"rms_translation_m": round(rms_t, 6), "rms_rotation_deg": round(rms_r, 4),
                               "max_translation_m": round(float(dt.max()), 6), "max_rotation_deg": round(float(dr.max()), 4),
                               "limit_translation_m": round(limit, 6),
                               "limit_rotation_deg": cfg.odometry_drift_rotation_deg, "path_m": round(path, 4)}
    if rms_t <= limit and rms_r <= cfg.odometry_drift_rotation_deg:
        return Finding("odometry-drift", True, figures=figures)
    beyond = (dt > limit) | (dr > cfg.odometry_drift_rotation_deg)
    robot = check_view_agreement(robot_cam2base, camera, depths, cfg, frames)
    figures["robot_poses_agree_with_views"] = robot.ok
    if not robot.ok:   # the robot's poses are the wrong ones (a stale stream): the odometry stands
        return Finding("odometry-drift", True, figures=figures)
    bad = [int(frames[k]) for k in np.flatnonzero(beyond)]
    return Finding("odometry-drift", False, f"the odometry's poses are {1e3 * rms_t:.1f} mm / {rms_r:.1f} deg RMS "
                   f"from the robot's (at most {1e3 * limit:.0f} mm / {cfg.odometry_drift_rotation_deg:g} deg; up to "
                   f"{1e3 * float(dt.max()):.1f} mm / {float(dr.max()):.1f} deg, beyond it at frames {_list(bad)}), "
                   "which agree with the views: the "
                   "images do not pin down the motion (a plain or repetitive texture, a symmetric part); use "
                   "--poses robot or hybrid", figures)


def _list(idx: Sequence[int], limit: int = 8) -> str:
    return "[" + ", ".join(map(str, idx[:limit])) + (", ..." if len(idx) > limit else "") + "]"


# ------------------------------------------------------------------------------ the result


def check_table(normal: np.ndarray | None, cfg: PlausibilityConfig) -> Finding:
    """``table-tilt``: the fitted table's normal within ``max_table_tilt_deg`` of base +z."""
    if normal is None:
        return Finding("table-tilt", True, figures={"checked": False})
    n = np.asarray(normal, dtype=np.float64)
    tilt = math.degrees(math.acos(min(1.0, abs(float(n[2])) / max(float(np.linalg.norm(n)), 1e-12))))
    figures = {"tilt_deg": round(tilt, 3), "limit_deg": cfg.max_table_tilt_deg}
    if tilt > cfg.max_table_tilt_deg:
        return Finding("table-tilt", False, f"the fitted table plane is tilted {tilt:.1f} deg from the base "
                       f"frame's z axis (at most {cfg.max_table_tilt_deg:g} deg for a level table): the camera "
                       "poses or the plane are wrong", figures)
    return Finding("table-tilt", True, figures=figures)


def check_contacts_above_table(contact_m: np.ndarray, normal: np.ndarray | None, offset_m: float | None,
                               cfg: PlausibilityConfig) -> Finding:
    """``below-table``: no contact waypoint more than ``below_table_m`` under the table plane.

    Parameters
    ----------
    contact_m : (N, 3) float64, metres, base frame
        Contact waypoints.
    normal, offset_m
        The table plane ``normal . p + offset = 0``, normal up; None: no table (skipped).
    """
    if normal is None or offset_m is None or not len(contact_m):
        return Finding("below-table", True, figures={"checked": False})
    n = np.asarray(normal, dtype=np.float64)
    if n[2] < 0:
        n, offset_m = -n, -offset_m
    height = contact_m @ n + offset_m
    low = np.flatnonzero(height < -cfg.below_table_m)
    figures = {"lowest_contact_above_table_m": round(float(height.min()), 6), "limit_m": -cfg.below_table_m}
    if len(low):
        return Finding("below-table", False, f"{len(low)} contact waypoints lie up to {-1e3 * height.min():.1f} mm "
                       "below the table plane (the tool would push into the table)", figures)
    return Finding("below-table", True, figures=figures)
