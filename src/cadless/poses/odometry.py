"""Pose source ``odometry``: camera poses from the images alone (RGB-D odometry).

The papers' second technique (trajectory-generation paper, section 2.2, Eq. 2): dense RGB-D
odometry, photometric + geometric (Open3D's tensor multi-scale ``Hybrid`` method), between
images taken a small step apart, chained to the first image; the first frame's robot pose
(``flange2base @ cam2flange``) anchors the chain in the base frame.

Tracking (:class:`KeyframeTracker`): each frame is aligned to the current *keyframe* from a
constant-velocity prediction, so errors add up per keyframe, not per frame; frames between
keyframes (leaves, whose error stays their own) are aligned on images subsampled once more.
A frame that cannot be tracked against the keyframe is not the end. It is retried, in
order: against the previous good frame (a short baseline: a repetitive texture whose period
is close to the motion between keyframes locks the photometric term onto the wrong
period), from the prediction and from "no motion", longer; with the geometric term alone
(when the texture is ambiguous); and, after failures in a row, from several starts around
the prediction (the path turned). Success against the previous frame makes it the new
keyframe. A frame that no attempt tracks is dropped, named in ``info["failures"]``, and
tracking goes on; only more than ``max_skipped`` frames in a row end the run, with an
:class:`~cadless.errors.OdometryFailedError` naming them.

Every accepted pair passes checks the library's own "success" would not
(:meth:`KeyframeTracker._problem`): the share of the source that lands on the target's
surface (our own measure, :func:`cadless.poses.consistency.associate`: Open3D's fitness
counts depth correspondences that a flat table gives anywhere), the residual, the same
texture after alignment where both views have texture (a textureless view cannot be
checked that way and is not refused for it), and a plausible motion: a step no larger than
the scan's, not far from the constant-velocity prediction, with limits that grow with the
observed step so that a corner of the scan path is not a failure.

The depth range of the odometry comes from the scan's own depth distribution, not a fixed
value (a room at 2-3 m is not cut away). Open3D's odometry sums in parallel and is not
deterministic (the same pair differs by up to 1e-4 m between runs) unless its threads are
pinned at import (:mod:`cadless.o3d_lazy`), as cadless does: the same scan and config give
the same poses. Optional loop closures link keyframes that see the same place;
the optimised pose graph is kept only if it makes the keyframes' views agree better.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import ConfigError, OdometryFailedError, ScanFormatError
from cadless.geometry import invert_transform, make_transform, matrix_to_rotvec, rotation_angle_rad, rotvec_to_matrix
from cadless.poses.consistency import (associate, depth_view, highpass_gray, sample_pixels, texture_correlation,
                                      textured, view_agreement)
from cadless.poses.model import TrackingModel, model_voxel_m, scan_median_depth_m
from cadless.scan.folder import Scan
from cadless.progress import progress

log = logging.getLogger(__name__)

#: The target of a frame-to-model attempt (not a frame index).
MODEL = -1

#: ``photometric: auto`` uses the lighting-free intensity below this median scan depth:
#: a robot cell's scan at the near range of a D415/D435 (0.3-0.8 m on the randomized
#: sweeps), not a room (2-3 m).
HIGHPASS_BELOW_M = 1.0


@dataclass(frozen=True)
class OdometryConfig:
    """Settings of the ``odometry`` pose source (SI units).

    Attributes
    ----------
    stride_px : int or None
        Image subsampling for keyframes (their errors chain): None picks the one that makes
        images about 640 pixels wide (2 at 1280x720: ~35 ms a pair on 2 cores; 1 at 848 or
        640 wide), so precision does not depend on the sensor's resolution.
    leaf_stride_factor : int
        Frames between keyframes may be aligned at ``stride_px * leaf_stride_factor`` (never
        on images narrower than 320 pixels). 1 (the default): every frame at ``stride_px``:
        on the randomized sweeps coarser leaves drifted (a stripe texture's sweep 6 mm ATE at
        1, 21 mm at 2), since the next keyframe starts from what they predict.
    iterations, retry_iterations : tuple of int
        Gauss-Newton iterations per pyramid level, coarsest first; the retries run longer.
    method : str
        ``"hybrid"`` (the papers' Eq. 2), ``"intensity"`` or ``"point_to_plane"``.
    depth_max_m : float or None
        Depth beyond this is ignored; None: from the scan (1.2 times the 99.5th percentile
        of its valid depth).
    min_overlap : float
        A pair that puts less than this share of the source on the target's surface (our
        measure) fails.
    max_inlier_rmse : float
        Open3D's residual RMS above this fails.
    min_correlation : float
        Where both views have texture, their texture correlation after alignment (on the
        keyframes' grid) must reach this: the same surface gives 0.9-0.99 on the simulated
        textures, another part of a wooden table about 0.4 once the alignment has made the
        most of it.
    leaf_min_correlation : float
        A leaf whose texture correlation is below this is re-aligned at ``stride_px``.
    max_step_m, max_step_deg : float
        A motion per frame larger than this is implausible for a scan.
    max_jump_m, max_jump_deg, jump_steps : float
        Allowed distance from the constant-velocity prediction: the larger of these and
        ``jump_steps`` times the last step (a corner of the path).
    keyframe_min_overlap : float
        A frame aligned with less overlap than this becomes the new keyframe.
    keyframe_max_gap : int
        At most this many frames are aligned against one keyframe.
    recovery_starts_deg : tuple of float
        After a failure, also start from the prediction turned by these angles about the
        camera's x and y axes.
    confirm_m, confirm_deg : float
        An alignment that passes every check but lies far from the prediction (the path
        turned, or a wrong period) is accepted when a second alignment from another start
        lands within this of it.
    on_failure : str
        ``"skip"``: drop a frame no attempt tracks (named in ``info``) and go on;
        ``"error"``: raise at the first one.
    max_skipped : int
        More consecutive dropped frames than this is an error.
    min_tracked : float
        Fewer frames tracked than this share of the scan is an error too (a run must not
        fuse a few frames silently).
    loop_closure : bool
        Link non-adjacent keyframes whose views overlap and optimise the pose graph (kept
        only if the views then agree better).
    loop_max_deg : float
    loop_edges_per_keyframe : int
    loop_max_correction_m, loop_max_correction_deg : float
        A loop edge that disagrees more than this with the chain is rejected.
    information_distance_m : float
        Correspondence distance of the edges' information matrices.
    photometric : str
        What the photometric term compares: ``"highpass"`` (intensity minus its 31-pixel
        local mean, :func:`cadless.poses.consistency.highpass_gray`; a light that moves with
        the camera shades the surface differently in every frame, and on a low-contrast
        texture that shading moves the photometric term's minimum by millimetres),
        ``"raw"`` (the colour images' intensity) or ``"auto"``: highpass where the scan's
        median depth is below :data:`HIGHPASS_BELOW_M` (a cell at the sensor's near range,
        where a light on the camera dominates the shading), raw beyond (a room lit by
        the room: the high-pass there removes the walls' shading edges, which carry the
        motion; measured 1.30 against 0.63 % of the path).
    model : bool
        Frame-to-model tracking (:mod:`cadless.poses.model`): each frame is first aligned
        to a TSDF of the frames tracked so far, rendered at its predicted pose; the
        keyframe and recovery attempts follow when that fails the checks.
    model_voxel_px : float
        The model's voxel in pixels of the keyframes' grid at the scan's median depth
        (clamped to 1.5-8 mm).
    model_depth_factor : float
        The model holds depth up to this times the scan's median depth (and never beyond
        ``depth_max_m``).
    """

    stride_px: int | None = None
    leaf_stride_factor: int = 1
    iterations: tuple[int, ...] = (10, 5, 3)
    retry_iterations: tuple[int, ...] = (20, 10, 5)
    method: str = "hybrid"
    depth_max_m: float | None = None
    min_overlap: float = 0.3
    max_inlier_rmse: float = 0.02
    min_correlation: float = 0.6
    leaf_min_correlation: float = 0.9
    max_step_m: float = 0.06
    max_step_deg: float = 12.0
    max_jump_m: float = 0.012
    max_jump_deg: float = 3.0
    jump_steps: float = 2.0
    keyframe_min_overlap: float = 0.7
    keyframe_max_gap: int = 4
    recovery_starts_deg: tuple[float, ...] = (1.5, -1.5, 3.0, -3.0)
    confirm_m: float = 0.003
    confirm_deg: float = 0.3
    on_failure: str = "skip"
    max_skipped: int = 8
    min_tracked: float = 0.5
    loop_closure: bool = False
    loop_max_deg: float = 20.0
    loop_edges_per_keyframe: int = 2
    loop_max_correction_m: float = 0.01
    loop_max_correction_deg: float = 1.5
    information_distance_m: float = 0.01
    photometric: str = "auto"
    model: bool = False
    model_voxel_px: float = 2.0
    model_depth_factor: float = 3.0

    def check(self) -> OdometryConfig:
        """Validate; returns self. Raises :class:`ConfigError` naming the field."""
        if self.stride_px is not None and self.stride_px not in (1, 2, 4):
            raise ConfigError(f"odometry.stride_px: expected null, 1, 2 or 4, got {self.stride_px!r}")
        if self.leaf_stride_factor not in (1, 2, 4):
            raise ConfigError(f"odometry.leaf_stride_factor: expected 1, 2 or 4, got {self.leaf_stride_factor!r}")
        if not self.iterations or any(int(k) < 1 for k in self.iterations):
            raise ConfigError(f"odometry.iterations: expected positive counts, got {self.iterations!r}")
        if self.method not in ("hybrid", "intensity", "point_to_plane"):
            raise ConfigError(f"odometry.method: expected hybrid, intensity or point_to_plane, got {self.method!r}")
        if self.photometric not in ("auto", "raw", "highpass"):
            raise ConfigError(f"odometry.photometric: expected auto, raw or highpass, got {self.photometric!r}")
        if self.on_failure not in ("error", "skip"):
            raise ConfigError(f"odometry.on_failure: expected 'error' or 'skip', got {self.on_failure!r}")
        if not (0.0 < self.min_overlap < 1.0):
            raise ConfigError(f"odometry.min_overlap: expected 0-1, got {self.min_overlap!r}")
        if self.depth_max_m is not None and not (math.isfinite(self.depth_max_m) and self.depth_max_m > 0):
            raise ConfigError(f"odometry.depth_max_m: expected null or a positive number, got {self.depth_max_m!r}")
        if not (math.isfinite(self.model_voxel_px) and self.model_voxel_px > 0):
            raise ConfigError(f"odometry.model_voxel_px: expected a positive number, got {self.model_voxel_px!r}")
        if self.keyframe_max_gap < 1 or self.max_skipped < 0:
            raise ConfigError("odometry.keyframe_max_gap >= 1 and odometry.max_skipped >= 0 expected")
        return self

    def keyframe_stride(self, width_px: int) -> int:
        """``stride_px``, or the stride that makes images about 640 pixels wide."""
        if self.stride_px is not None:
            return self.stride_px
        return min((1, 2, 4), key=lambda s: abs(width_px / s - 640))

    def leaf_stride(self, width_px: int) -> int:
        """The leaves' stride: ``leaf_stride_factor`` times the keyframes', images >= 320 wide."""
        s = self.keyframe_stride(width_px)
        f = self.leaf_stride_factor
        while f > 1 and width_px / (s * f) < 320:
            f //= 2
        return s * f


@dataclass(frozen=True)
class PairResult:
    """One odometry edge: ``source2target`` maps points in camera ``source`` to ``target``.

    ``overlap``: our measure (share of source samples landing on the target's surface);
    ``fitness``, ``inlier_rmse``: Open3D's; ``correlation``: texture correlation after
    alignment (None where a view has no texture).
    """

    source: int
    target: int
    source2target: np.ndarray
    fitness: float
    inlier_rmse: float
    stride_px: int = 2
    overlap: float = 0.0
    correlation: float | None = None
    attempt: str = ""


def motion_size(a2b: np.ndarray) -> tuple[float, float]:
    """(translation metres, rotation degrees) of a rigid transform."""
    return float(np.linalg.norm(a2b[:3, 3])), math.degrees(rotation_angle_rad(np.eye(3), a2b[:3, :3]))


def first_frame_cam2base(scan: Scan) -> np.ndarray:
    """The anchor of an odometry reconstruction: frame 0's ``flange2base @ cam2flange``.

    Raises
    ------
    ScanFormatError
        If frame 0 has no robot pose.
    """
    if not scan.frames or scan.frames[0].flange2base is None:
        raise ScanFormatError(
            f"{scan.root / 'scan.json'} frames[0]: no flange2base or joints_rad; pose source "
            "'odometry' needs the first frame's robot pose to place the reconstruction in the base frame")
    return scan.frames[0].flange2base @ scan.cam2flange


def scan_depth_max_m(scan: Scan, depths: list, frames: int = 5) -> float:
    """The odometry's depth range from the scan: 1.2 x the 99.5th percentile of valid depth
    over a few frames spread through it (a fixed 2 m cut most of a room away)."""
    pick = np.unique(np.linspace(0, len(depths) - 1, min(frames, len(depths))).round().astype(int))
    z = np.concatenate([d[::8, ::8][d[::8, ::8] > 0] for d in (depths[i] for i in pick)])
    if not z.size:
        return 3.0
    return float(1.2 * np.percentile(z, 99.5) / scan.camera.depth_scale)


def highpass_color(color: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: :func:`~cadless.poses.consistency.highpass_gray` (lighting removed) as
    a grey colour image about 128, one grey level per 1/255 of intensity (as the raw image)."""
    g = highpass_gray(color)
    v = np.clip(np.rint(128.0 + 255.0 * g), 0, 255).astype(np.uint8)
    return np.repeat(v[..., None], 3, axis=2)


def _power(a2b: np.ndarray, k: float) -> np.ndarray:
    """``a2b`` raised to a real power ``k`` (k = 1 returns a copy)."""
    if abs(k - 1.0) < 1e-9:
        return a2b.copy()
    return make_transform(rotvec_to_matrix(matrix_to_rotvec(a2b[:3, :3]) * k), a2b[:3, 3] * k)


class _Odometer:
    """Open3D odometry between frames of one scan (images built once), and our checks."""

    def __init__(self, scan: Scan, colors: list, depths: list, cfg: OdometryConfig, depth_max_m: float):
        from cadless import o3d_adapter as adapter  # start-up: Open3D on first use

        self.adapter, self.scan, self.cfg = adapter, scan, cfg
        self.colors, self.depths, self.depth_max_m = colors, depths, depth_max_m
        self.stride = cfg.keyframe_stride(scan.camera.width)
        self.leaf_stride = cfg.leaf_stride(scan.camera.width)
        self._images: dict[tuple[int, int], Any] = {}
        self._K: dict[int, Any] = {}
        self._views: dict[int, Any] = {}
        self.calls, self.seconds = 0, 0.0
        self.model: TrackingModel | None = None
        self.model_seconds = 0.0
        self.photometric = cfg.photometric
        if cfg.photometric == "auto":
            near = scan_median_depth_m(scan.camera, depths) < HIGHPASS_BELOW_M
            self.photometric = "highpass" if near else "raw"
        if cfg.model:
            h, w = depths[0][::self.stride, ::self.stride].shape
            voxel = model_voxel_m(scan.camera, self.stride, depths, cfg.model_voxel_px, (0.0015, 0.008))
            # The model stops at model_depth_factor x the median depth: farther depth is noise
            # (it grows with the square of the distance) and most of the model's blocks.
            model_max = min(depth_max_m, cfg.model_depth_factor * scan_median_depth_m(scan.camera, depths))
            self.model = TrackingModel(scan.camera, self.stride, w, h, model_max, voxel)

    def fuse(self, i: int, cam2world: np.ndarray) -> None:
        """Add frame i, tracked at ``cam2world``, to the tracking model (if there is one)."""
        if self.model is not None:
            t0 = time.perf_counter()
            self.model.integrate(self.image(i, self.stride), cam2world)
            self.model_seconds += time.perf_counter() - t0

    def pair_to_model(self, source: int, prev: int, prev2world: np.ndarray, predicted: np.ndarray,
                      iterations: tuple[int, ...], method: str | None, attempt: str) -> PairResult:
        """Align frame ``source`` to the model rendered at ``predicted`` (camera -> world); the
        result is expressed as an edge to the previous tracked frame ``prev`` (whose view
        the checks compare with)."""
        t0 = time.perf_counter()
        rendered = None
        if self.model is not None:
            rendered = self.model.render(predicted, self.image(source, self.stride).color.as_tensor().numpy())
        self.model_seconds += time.perf_counter() - t0
        if rendered is None:
            return PairResult(source, prev, np.full((4, 4), np.nan), 0.0, math.inf, self.stride, 0.0, None, attempt)
        if self.stride not in self._K:
            self._K[self.stride] = self.adapter.odometry_intrinsic_tensor(self.scan.camera, self.stride)
        t0 = time.perf_counter()
        s2r, fit, rmse = self.adapter.rgbd_odometry_source2target(
            self.image(source, self.stride), rendered, self._K[self.stride], np.eye(4),
            self.scan.camera.depth_scale, self.depth_max_m, tuple(iterations), method or self.cfg.method)
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return self.checked(source, prev, invert_transform(prev2world) @ predicted @ s2r, fit, rmse,
                            self.stride, attempt)

    def checked(self, source: int, target: int, s2t: np.ndarray, fit: float, rmse: float, stride: int,
                attempt: str) -> PairResult:
        """The pair with our own measures: overlap and texture correlation of the two views."""
        overlap, corr = 0.0, None
        if np.all(np.isfinite(s2t)):
            (vs, samples), (vt, _) = self.view(source), self.view(target)
            m = associate(vs, vt, s2t, samples, 0.01)
            overlap = len(m) / max(1, len(samples))
            corr = texture_correlation(vs, vt, m) if textured(vs) and textured(vt) else None
        return PairResult(source, target, s2t, fit, rmse, stride, overlap, corr, attempt)

    def image(self, i: int, stride: int) -> Any:
        if (i, stride) not in self._images:
            color = self.colors[i] if self.photometric == "raw" else highpass_color(self.colors[i])
            self._images[i, stride] = self.adapter.odometry_frame(color, self.depths[i], stride)
        return self._images[i, stride]

    def view(self, i: int) -> tuple[Any, np.ndarray]:
        """The check's view of frame i (the keyframes' grid) and its samples."""
        if i not in self._views:
            v = depth_view(self.depths[i], self.scan.camera, self.stride, color=self.colors[i],
                           smoothing="grid")
            self._views[i] = (v, sample_pixels(v, 1500, np.random.default_rng(i)))
        return self._views[i]

    def pair(self, source: int, target: int, init_source2target: np.ndarray, stride: int,
             iterations: tuple[int, ...], method: str | None = None, attempt: str = "") -> PairResult:
        if stride not in self._K:
            self._K[stride] = self.adapter.odometry_intrinsic_tensor(self.scan.camera, stride)
        t0 = time.perf_counter()
        s2t, fit, rmse = self.adapter.rgbd_odometry_source2target(
            self.image(source, stride), self.image(target, stride), self._K[stride], init_source2target,
            self.scan.camera.depth_scale, self.depth_max_m, tuple(iterations), method or self.cfg.method)
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return self.checked(source, target, s2t, fit, rmse, stride, attempt)

    def information(self, p: PairResult) -> np.ndarray:
        return self.adapter.odometry_information(
            self.image(p.source, p.stride_px), self.image(p.target, p.stride_px), self._K[p.stride_px],
            p.source2target, self.cfg.information_distance_m, self.scan.camera.depth_scale, self.depth_max_m)

    def forget(self, keep: set[int]) -> None:
        for k in [k for k in self._images if k[0] not in keep]:
            del self._images[k]
        for k in [k for k in self._views if k not in keep]:
            del self._views[k]


class KeyframeTracker:
    """Frame-to-keyframe tracking with recovery (see the module docstring)."""

    def __init__(self, odo: _Odometer, cfg: OdometryConfig):
        self.odo, self.cfg = odo, cfg
        self.cam2world: dict[int, np.ndarray] = {0: np.eye(4)}   # world = camera 0
        self.order = [0]
        self.keyframes = [0]
        self.edges: dict[int, PairResult] = {}
        self.failures: list[dict[str, Any]] = []
        self.skipped: list[int] = []
        self.run_failed: list[int] = []
        self.retries = 0
        self.refined = 0

    def _prediction(self, i: int) -> np.ndarray:
        """Constant-velocity prediction of frame i's pose (camera 0 frame), from the last two
        frames (aligned at the keyframes' resolution by default: coarser leaves would
        extrapolate their error; the last two keyframes would lag a turn of the path)."""
        prev = self.order[-1]
        if len(self.order) < 2:
            return self.cam2world[prev].copy()
        p2 = self.order[-2]
        vel = invert_transform(self.cam2world[p2]) @ self.cam2world[prev]
        return self.cam2world[prev] @ _power(vel, (i - prev) / max(1, prev - p2))

    def _last_step(self) -> tuple[float, float]:
        if len(self.order) < 2:
            return 0.0, 0.0
        a, b = self.order[-2], self.order[-1]
        m, d = motion_size(invert_transform(self.cam2world[a]) @ self.cam2world[b])
        return m / max(1, b - a), d / max(1, b - a)

    def _problem(self, i: int, p: PairResult, predicted: np.ndarray) -> str | None:
        """Why the alignment of frame i is not credible (None: it is)."""
        return self._image_problem(p) or self._step_problem(i, p) or self._jump_problem(i, p, predicted)

    def _image_problem(self, p: PairResult) -> str | None:
        """What the images say against the alignment (None: nothing)."""
        cfg = self.cfg
        if not np.all(np.isfinite(p.source2target)):
            return "no solution (too few valid pixels in common for the 6-DoF fit)"
        if p.overlap < cfg.min_overlap:
            return f"overlap {p.overlap:.2f} < odometry.min_overlap {cfg.min_overlap:g} (Open3D's fitness {p.fitness:.2f})"
        if p.inlier_rmse > cfg.max_inlier_rmse:
            return f"residual {p.inlier_rmse:.4f} > odometry.max_inlier_rmse {cfg.max_inlier_rmse:g}"
        if p.correlation is not None and p.correlation < cfg.min_correlation:
            return (f"the frames do not show the same scene: texture correlation {p.correlation:.2f} < "
                    f"odometry.min_correlation {cfg.min_correlation:g} after alignment")
        return None

    def _step_problem(self, i: int, p: PairResult) -> str | None:
        """A motion no scan makes in so few frames."""
        cfg = self.cfg
        pose = self.cam2world[p.target] @ p.source2target
        gap = max(1, i - self.order[-1])
        sm, sd = motion_size(invert_transform(self.cam2world[self.order[-1]]) @ pose)
        if sm > cfg.max_step_m * gap or sd > cfg.max_step_deg * gap:
            return (f"implausible motion {sm * 1e3:.1f} mm / {sd:.1f} deg in {gap} frame(s) (limit "
                    f"{cfg.max_step_m * 1e3:g} mm / {cfg.max_step_deg:g} deg a frame)")
        return None

    def _jump_problem(self, i: int, p: PairResult, predicted: np.ndarray) -> str | None:
        """Far from the constant-velocity prediction (a repetitive texture's wrong period, or
        the path turned: :meth:`track` tells them apart by a second start)."""
        cfg = self.cfg
        if len(self.order) < 2:
            return None
        gap = max(1, i - self.order[-1])
        lm, ld = self._last_step()
        lim_m = max(cfg.max_jump_m, cfg.jump_steps * lm) * gap
        lim_d = max(cfg.max_jump_deg, cfg.jump_steps * ld) * gap
        jm, jd = motion_size(invert_transform(predicted) @ (self.cam2world[p.target] @ p.source2target))
        if jm > lim_m or jd > lim_d:
            return (f"implausible motion: {jm * 1e3:.1f} mm / {jd:.1f} deg away from the constant-velocity "
                    f"prediction (limit {lim_m * 1e3:.0f} mm / {lim_d:.1f} deg)")
        return None

    def _confirmed(self, i: int, p: PairResult) -> bool:
        """Whether a second alignment, from another start (no motion from the previous frame),
        lands on the same pose: the path really turned (a wrong period depends on the start)."""
        prev = self.order[-1]
        q = self._align(i, prev, self.cam2world[prev], self.odo.stride, self.cfg.retry_iterations, None, "confirm")
        self.retries += 1
        if self._image_problem(q) or self._step_problem(i, q):
            return False
        a = self.cam2world[p.target] @ p.source2target
        b = self.cam2world[q.target] @ q.source2target
        dm, dd = motion_size(invert_transform(a) @ b)
        return dm < self.cfg.confirm_m and dd < self.cfg.confirm_deg

    def _align(self, i: int, target: int, start: np.ndarray, stride: int, iterations: tuple[int, ...],
               method: str | None, name: str) -> PairResult:
        if target == MODEL:
            prev = self.order[-1]
            return self.odo.pair_to_model(i, prev, self.cam2world[prev], start, iterations, method, name)
        return self.odo.pair(i, target, invert_transform(self.cam2world[target]) @ start, stride, iterations,
                             method, name)

    def _attempts(self, i: int, kf: int, prev: int, predicted: np.ndarray) -> list[tuple]:
        """(name, target, start pose, stride, iterations, method) in the order tried."""
        cfg = self.cfg
        # A leaf between keyframes; not the first frames (no velocity to predict from yet).
        leaf = i - kf < cfg.keyframe_max_gap and len(self.order) >= 2
        ks = self.odo.stride
        s = self.odo.leaf_stride if leaf else ks
        out = [("model", MODEL, predicted, ks, cfg.iterations, None)] if self.odo.model is not None else []
        out.append(("keyframe", kf, predicted, s, cfg.iterations, None))
        if prev != kf:
            out.append(("previous frame", prev, predicted, ks, cfg.iterations, None))
        out += [("previous frame, longer", prev, predicted, ks, cfg.retry_iterations, None),
                ("previous frame, from no motion", prev, self.cam2world[prev], ks, cfg.retry_iterations, None),
                ("previous frame, geometry only", prev, predicted, ks, cfg.retry_iterations, "point_to_plane")]
        if self.run_failed or len(self.order) < 3:
            for deg in cfg.recovery_starts_deg:
                for axis in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
                    turn = make_transform(rotvec_to_matrix(np.radians(deg) * np.array(axis)))
                    out.append((f"previous frame, turned {deg:+g} deg", prev, predicted @ turn, ks,
                                cfg.retry_iterations, None))
        return out

    def track(self, i: int) -> bool:
        """Track frame ``i``; returns whether it was accepted."""
        prev, kf = self.order[-1], self.keyframes[-1]
        if not self.odo.depths[i].any():
            return self._fail(i, kf, f"frame {i} has no depth at all")
        predicted = self._prediction(i)
        first_why, best, best_score, confirmed_jump = None, None, None, False
        for k, (name, target, start, stride, iters, method) in enumerate(self._attempts(i, kf, prev, predicted)):
            self.retries += k > 0
            p = self._align(i, target, start, stride, iters, method, name)
            why = self._problem(i, p, predicted)
            if (why is not None and not confirmed_jump and why.startswith("implausible motion: ")
                    and self._image_problem(p) is None and self._step_problem(i, p) is None):
                confirmed_jump = True          # try the second start once per frame
                if self._confirmed(i, p):
                    p = PairResult(**{**p.__dict__, "attempt": p.attempt + ", confirmed from a second start"})
                    why = None
            if why is None:
                if not name.startswith("previous frame, turned"):
                    best = p
                    break
                # Recovery starts: keep the one whose views agree best.
                score = p.overlap + (p.correlation or 0.0)
                if best_score is None or score > best_score:
                    best, best_score = p, score
            elif first_why is None:
                first_why = why
        if best is None:
            return self._fail(i, kf, first_why or "failed")
        self._accept(i, best)
        return True

    def _refine(self, i: int, p: PairResult) -> PairResult:
        """Re-align a coarse leaf at keyframe resolution from its own pose (kept if credible)."""
        if p.stride_px == self.odo.stride:
            return p
        start = self.cam2world[p.target] @ p.source2target
        q = self._align(i, p.target, start, self.odo.stride, self.cfg.iterations, None, p.attempt)
        if self._problem(i, q, start) is None:
            self.refined += 1
            return q
        return p

    def _accept(self, i: int, p: PairResult) -> None:
        cfg = self.cfg
        if p.target != self.keyframes[-1] and p.attempt != "model":
            # Aligned to the previous frame: it becomes a keyframe (its error now chains).
            e = self.edges.get(p.target)
            if e is not None:
                e2 = self._refine(p.target, e)
                if e2 is not e:
                    self.edges[p.target] = e2
                    self.cam2world[p.target] = self.cam2world[e2.target] @ e2.source2target
            self.keyframes.append(p.target)
        if p.stride_px != self.odo.stride and (p.correlation is not None and p.correlation < cfg.leaf_min_correlation):
            p = self._refine(i, p)
        self.cam2world[i] = self.cam2world[p.target] @ p.source2target
        self.edges[i] = p
        self.order.append(i)
        self.run_failed = []
        if p.overlap < cfg.keyframe_min_overlap or i - self.keyframes[-1] >= cfg.keyframe_max_gap:
            p2 = self._refine(i, p)
            if p2 is not p:
                self.edges[i] = p2
                self.cam2world[i] = self.cam2world[p2.target] @ p2.source2target
            self.keyframes.append(i)
        self.odo.fuse(i, self.cam2world[i])
        self.odo.forget({self.keyframes[-1], i})

    def _fail(self, i: int, target: int, why: str) -> bool:
        cfg = self.cfg
        self.failures.append({"frames": [i, target], "reason": why})
        if cfg.on_failure == "error":
            raise OdometryFailedError(f"odometry frames {i} -> {target}: {why}")
        self.skipped.append(i)
        self.run_failed.append(i)
        log.warning("odometry frames %d -> %d: %s; frame %d skipped", i, target, why, i)
        if len(self.run_failed) > cfg.max_skipped:
            raise OdometryFailedError(
                f"odometry frames {i} -> {target}: {why}; {len(self.run_failed)} frames in a row could not be "
                f"tracked (frames {self.run_failed[0]}-{i}), more than odometry.max_skipped = {cfg.max_skipped}")
        return False


def _loop_closures(tr: KeyframeTracker, cfg: OdometryConfig) -> tuple[list[PairResult], int]:
    """Edges between non-adjacent keyframes whose views overlap, checked against the chain."""
    accepted, tried = [], 0
    kfs = [k for k in dict.fromkeys(tr.keyframes) if k in tr.cam2world]
    c2w = tr.cam2world
    for b_idx in range(2, len(kfs)):
        b = kfs[b_idx]
        cands = sorted((math.degrees(rotation_angle_rad(c2w[a], c2w[b])), a) for a in kfs[:b_idx - 1])
        for _, a in [c for c in cands if c[0] <= cfg.loop_max_deg][:cfg.loop_edges_per_keyframe]:
            tried += 1
            init = invert_transform(c2w[a]) @ c2w[b]
            p = tr.odo.pair(b, a, init, tr.odo.stride, cfg.iterations, None, "loop")
            if not np.all(np.isfinite(p.source2target)) or p.overlap < cfg.min_overlap or (
                    p.correlation is not None and p.correlation < cfg.min_correlation):
                continue
            dm, dd = motion_size(invert_transform(init) @ p.source2target)
            if dm <= cfg.loop_max_correction_m and dd <= cfg.loop_max_correction_deg:
                accepted.append(p)
    return accepted, tried


def _optimise(tr: KeyframeTracker, loops: list[PairResult], cfg: OdometryConfig) -> dict[int, np.ndarray] | None:
    """The pose graph over the chain and the loops; None unless the keyframes then agree better."""
    nodes = tr.order
    index = {f: k for k, f in enumerate(nodes)}
    edges = [(index[p.source], index[p.target], p.source2target, tr.odo.information(p), False)
             for p in tr.edges.values()]
    edges += [(index[p.source], index[p.target], p.source2target, tr.odo.information(p), True) for p in loops]
    optimised = tr.odo.adapter.optimize_pose_graph(np.stack([tr.cam2world[f] for f in nodes]), edges,
                                                   cfg.information_distance_m)
    after = {f: optimised[index[f]] for f in nodes}
    kfs = [k for k in dict.fromkeys(tr.keyframes) if k in index]
    views = [tr.odo.view(k)[0] for k in kfs]
    pairs = [(j, j + 1) for j in range(len(kfs) - 1)]
    pairs += [(kfs.index(p.source), kfs.index(p.target)) for p in loops if p.source in kfs and p.target in kfs]

    def disagreement(c2w: dict[int, np.ndarray]) -> float:
        r = [a.median_residual_m for a in view_agreement(np.stack([c2w[k] for k in kfs]), views, pairs,
                                                         gate_m=0.005, samples=800)]
        r = [x for x in r if math.isfinite(x)]
        return float(np.mean(r)) if r else math.inf

    return after if disagreement(after) < disagreement(tr.cam2world) else None


def odometry_camera_poses(scan: Scan, colors: list, depths: list, cfg: OdometryConfig = OdometryConfig()
                          ) -> tuple[np.ndarray, tuple[int, ...], dict[str, Any]]:
    """Camera poses of a scan from RGB-D odometry, anchored by frame 0's robot pose.

    Parameters
    ----------
    scan : Scan
        Frame 0 must carry a robot pose; the others need none.
    colors : list of (H, W, 3) uint8
    depths : list of (H, W) uint16, scan units
    cfg : OdometryConfig

    Returns
    -------
    cam2base : (M, 4, 4) float64
        Poses of the frames kept, base frame.
    frames : tuple of int
        Their indices in the scan (all of them unless frames were dropped).
    info : dict
        JSON-ready: keyframes, failures and dropped frames, overlap, time, per-frame
        figures (``per_frame``, for poses.json); ``vs_robot`` when every frame has a robot pose.

    Raises
    ------
    ScanFormatError
        Frame 0 has no robot pose.
    OdometryFailedError
        Frame 0 has no depth, or more than ``max_skipped`` frames in a row could not be
        tracked (``on_failure="error"``: the first one); the message names the frames.
    """
    cfg = cfg.check()
    t_start = time.perf_counter()
    anchor = first_frame_cam2base(scan)
    if not depths[0].any():
        raise OdometryFailedError("odometry: frame 0 has no depth at all; it anchors the scan, so "
                                  "odometry cannot start (drop the frame or give it depth)")
    depth_max = cfg.depth_max_m if cfg.depth_max_m is not None else scan_depth_max_m(scan, depths)
    odo = _Odometer(scan, colors, depths, cfg, depth_max)
    tr = KeyframeTracker(odo, cfg)
    odo.fuse(0, tr.cam2world[0])
    n = len(scan.frames)
    for i in progress(range(1, n), "odometry", n - 1):
        tr.track(i)
    if len(tr.order) < cfg.min_tracked * n:
        f = tr.failures[0] if tr.failures else {"frames": [n - 1, 0], "reason": "failed"}
        raise OdometryFailedError(
            f"odometry frames {f['frames'][0]} -> {f['frames'][1]}: {f['reason']}; only {len(tr.order)} of {n} "
            f"frames could be tracked (less than odometry.min_tracked = {cfg.min_tracked:g}; frames "
            f"{', '.join(str(k) for k in tr.skipped[:8])}{' ...' if len(tr.skipped) > 8 else ''} dropped)")
    loops, tried, kept = [], 0, False
    if cfg.loop_closure and len(set(tr.keyframes)) >= 3:
        loops, tried = _loop_closures(tr, cfg)
        optimised = _optimise(tr, loops, cfg) if loops else None
        if optimised is not None:
            tr.cam2world, kept = optimised, True
    frames = tuple(tr.order)
    cam2base = np.stack([anchor @ tr.cam2world[f] for f in frames])
    info = _info(scan, tr, frames, cam2base, cfg, depth_max, (len(loops), tried, kept), t_start)
    log.info("odometry: %d frames, %d keyframes, %d pairs in %.2f s, %d skipped", len(frames), info["keyframes"],
             odo.calls, odo.seconds, len(tr.skipped))
    return cam2base, frames, info


def _info(scan: Scan, tr: KeyframeTracker, frames: tuple[int, ...], cam2base: np.ndarray, cfg: OdometryConfig,
          depth_max: float, loops: tuple[int, int, bool], t_start: float) -> dict[str, Any]:
    edges = [tr.edges[f] for f in frames if f in tr.edges]
    corr = [e.correlation for e in edges if e.correlation is not None]
    kfs = set(tr.keyframes)
    stride, leaf = tr.odo.stride, tr.odo.leaf_stride
    info: dict[str, Any] = {
        "method": f"rgbd odometry ({cfg.method}, {'frame-to-model, then ' if cfg.model else ''}"
                  f"frame-to-keyframe with recovery"
                  f"{', pose graph with loop closures' if loops[2] else ''})",
        "resolution_px": [scan.camera.width // stride, scan.camera.height // stride],
        "leaf_resolution_px": [scan.camera.width // leaf, scan.camera.height // leaf],
        "leaves_refined": tr.refined,
        "depth_max_m": round(depth_max, 4),
        "depth_max_source": "config" if cfg.depth_max_m is not None else "scan (1.2 x 99.5th percentile of depth)",
        "anchor": "frame 0 flange2base @ cam2flange",
        "keyframes": len(kfs & set(frames)),
        "loop_closures": {"tried": loops[1], "accepted": loops[0], "kept": loops[2]},
        "overlap": {"min": round(min(e.overlap for e in edges), 3),
                    "median": round(float(np.median([e.overlap for e in edges])), 3)} if edges else None,
        "fitness": {"min": round(min(e.fitness for e in edges), 3),
                    "median": round(float(np.median([e.fitness for e in edges])), 3)} if edges else None,
        "texture_correlation_min": round(min(corr), 3) if corr else None,
        "untextured_pairs": sum(1 for e in edges if e.correlation is None),
        "attempts": {k: sum(1 for e in edges if e.attempt == k) for k in dict.fromkeys(e.attempt for e in edges)},
        "pairs_computed": tr.odo.calls,
        "retries": tr.retries,
        "odometry_s": round(tr.odo.seconds, 3),
        "photometric": tr.odo.photometric + (" (auto: by the median depth)" if cfg.photometric == "auto" else ""),
        "model": None if tr.odo.model is None else {
            "voxel_m": round(tr.odo.model.voxel_m, 5), "depth_max_m": round(tr.odo.model.depth_max_m, 4),
            "frames": tr.odo.model.frames, "blocks": tr.odo.model.blocks, "seconds": round(tr.odo.model_seconds, 3)},
        "time_s": round(time.perf_counter() - t_start, 3),
        "failures": tr.failures,
        "skipped_frames": tr.skipped,
        "per_frame": [{"keyframe": f in kfs} | ({} if f not in tr.edges else _frame_info(tr.edges[f])) for f in frames],
    }
    if all(scan.frames[f].flange2base is not None for f in frames):
        # The robot recorded poses too: how far the image-only poses are from them.
        dev = [motion_size(invert_transform(scan.frames[f].flange2base @ scan.cam2flange) @ c)
               for f, c in zip(frames, cam2base)]
        dm, dd = np.array([d[0] for d in dev]), np.array([d[1] for d in dev])
        info["vs_robot"] = {"translation_m": {"median": float(np.median(dm)), "max": float(dm.max())},
                            "rotation_rad": {"median": math.radians(float(np.median(dd))),
                                             "max": math.radians(float(dd.max()))}}
    return info


def _frame_info(p: PairResult) -> dict[str, Any]:
    return {"target": p.target, "overlap": round(p.overlap, 4), "fitness": round(p.fitness, 4),
            "residual": float(p.inlier_rmse), "stride_px": p.stride_px, "attempt": p.attempt,
            "texture_correlation": None if p.correlation is None else round(p.correlation, 4)}

