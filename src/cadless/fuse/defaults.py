"""Fusion defaults derived from the scan itself, each recorded with the reason it was chosen.

A fixed voxel, depth range, flying-pixel threshold and weight threshold serve one sensor
at one distance. These are derived from what the scan shows, with the physics stated:

depth noise
    A triangulating sensor (active stereo, structured light) has ``sigma(z) = z**2 *
    subpixel / (f_px * baseline)``: the D415 0.08 px / 55 mm (Intel's depth tuning guide),
    the Kinect v1 ``1.425e-3 z**2`` (Khoshelham and Elberink 2012, 640x480). A camera
    this module does not know gets the D415's figures at the scan's focal length.
depth range (:func:`valid_depth_range_m`)
    The range holding 99 % of the valid depth samples, widened by 4 sigma at each end.
flying pixels
    Relative to depth, see :func:`cadless.fuse.depth.relative_jump_mask`.
voxel
    The papers' 1.3 mm for the D415 in their cell is the reference, and the default:
    finer voxels measured better on every scan tried (the simulated cell at 0.5-0.8 m with
    D415, D435 and Kinect-like sensors, the APC shelf, a Kinect room at 1-4 m: a voxel
    scaled with the depth noise lost 2-6 % of coverage within 2 mm at full resolution,
    mean errors within 0.2 mm either way), so the depth noise sets the truncation and the
    flying-pixel threshold, not the voxel. The voxel is coarser only where the
    data or the budget demands it: when the depth samples on the surface are sparser than
    the voxel (one view's spacing is ``z / (f_px sqrt(density))``, ``density`` the share of
    valid pixels around a valid one, a registered depth image of a lower-resolution sensor
    has holes in a grid; the views that see a point, at different sub-pixel phases, add
    their samples: the fused spacing is ``z / (f_px sqrt(views x density))``), and when
    the working volume's surface shell would need more than ``fusion.auto_max_blocks``
    (16384) voxel blocks, about a second of fusion on 2 cores (memory and time grow with
    the inverse voxel squared). Sizes are steps of a sqrt(2) ladder from 1.3 mm (1.3,
    1.84, 2.6, 3.7, 5.2 ... mm; memory changes by 2x per step), so that scans of the same
    cell a few centimetres nearer or farther get the same voxel.
truncation
    At least 4 voxels, 3 sigma of the noise at the far end (90th percentile) of the working
    volume's depth, and the 90th percentile of the disagreement between views (pose and
    calibration errors: a band narrower than that carves one view's surface with another's).
weight threshold
    The number of frames that observe a surface sample is measured by reprojecting
    samples into the other views. A threshold of 2 removes what one frame alone saw; it is
    chosen when even the least-observed 5 % of the surface (rims, steep sides) is seen by
    7.15 frames or more, else 1: marching cubes puts surface in a cube only when all 8 of
    its corners pass the threshold, and with Poisson-distributed observations of mean
    7.15 all 8 corners have 2 or more in 95 % of the cubes.

:func:`derive_fusion_config` fills the fields of a :class:`FusionConfig` left ``None``;
fields the user set are kept as they are.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.fuse.config import DEFAULT_TRUNC_VOXELS, DEFAULT_VOXEL_M, FusionConfig
from cadless.geometry import AxisBox, invert_transform, transform_points
from cadless.scan.depth_scale import PLAUSIBLE_MEDIAN_DEPTH_M, check_depth_scale
from cadless.camera import CameraIntrinsics, pixel_rays

#: The reference voxel: the papers' 1.3 mm for the D415 in their cell.
REFERENCE_VOXEL_M = DEFAULT_VOXEL_M
#: Ratio between neighbouring voxel sizes of the ladder.
VOXEL_LADDER_STEP = math.sqrt(2.0)
#: Share of the valid depth the derived range holds, and its widening in noise sigmas.
RANGE_COVERAGE = 0.99
RANGE_SIGMAS = 4.0
#: Truncation: noise sigmas at the far end of the working volume's depth.
TRUNC_SIGMAS = 3.0
#: Least observations of the least-observed 5 % of the surface for a weight threshold of 2:
#: the Poisson mean at which all 8 corners of a cube get >= 2 observations with 95 %
#: probability (P(N <= 1) = 1 - 0.95 ** (1 / 8)).
WEIGHT2_MIN_OBSERVATIONS = 7.15
WEIGHT_PERCENTILE = 5.0
#: Views sampled for the statistics (evenly spread; reprojection costs views squared).
STATS_MAX_VIEWS = 16
#: Depth samples per image row of a sampled view.
STATS_SAMPLES_PER_ROW = 160
#: Two views agree on a point when their depths differ by less than this or 4 sigma.
AGREEMENT_GATE_M = 0.02


@dataclass(frozen=True)
class SensorNoise:
    """Depth noise of a triangulating sensor: ``sigma(z) = z**2 * subpixel / (f_px * baseline_m)``."""

    name: str
    subpixel: float
    baseline_m: float
    reference: str

    def noise_m_per_m2(self, fx_px: float) -> float:
        """The coefficient ``sigma(z) / z**2`` at focal length ``fx_px`` (pixels), 1/m."""
        return self.subpixel / (float(fx_px) * self.baseline_m)


#: Sensors recognised in ``scan.json`` (``camera.model`` or ``source.sensor``), by lower-case key.
SENSORS: dict[str, SensorNoise] = {
    "d415": SensorNoise("Intel RealSense D415", 0.08, 0.055, "Intel depth tuning guide: subpixel 0.08 px, "
                        "baseline 55 mm"),
    # Khoshelham and Elberink 2012: sigma = 1.425e-3 z^2 at 640x480 (f 525 px): subpixel 0.056 at 75 mm.
    "kinect": SensorNoise("Microsoft Kinect v1", 0.056, 0.075, "Khoshelham and Elberink 2012: sigma = "
                          "1.425e-3 z^2 at 640x480"),
}
GENERIC_SENSOR = SENSORS["d415"]


@dataclass(frozen=True)
class Derived:
    """One default derived from the scan: the config field, its value and why."""

    field: str
    value: Any
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "reason": self.reason}


def sensor_noise(camera: CameraIntrinsics, meta: dict[str, Any] | None = None) -> tuple[SensorNoise, bool]:
    """The noise model of the scan's camera, and whether the camera was recognised.

    Looks for a key of :data:`SENSORS` in ``camera.model`` and in ``scan.json``
    ``source.sensor``; an unknown camera gets :data:`GENERIC_SENSOR`.
    """
    source = (meta or {}).get("source") or {}
    names = f"{camera.model} {source.get('sensor', '') if isinstance(source, dict) else ''}".lower()
    for key, model in SENSORS.items():
        if key in names:
            return model, True
    return GENERIC_SENSOR, False


@dataclass(frozen=True, eq=False)
class DepthSamples:
    """Valid depth samples of a few evenly spread views of a scan.

    Attributes
    ----------
    z_m : (N,) float64
        Depth of each sample, metres.
    points_base : (N, 3) float64 or None
        The samples in the base frame (when poses were given).
    view : (N,) int64
        Index (into the scan's frames) of the view each sample comes from.
    views : (V,) int64
        The views sampled.
    valid_fraction : float
        Share of all sampled pixels that hold depth.
    local_density : float
        Median share of valid pixels in the 5x5 neighbourhood of a valid pixel (of 4 of
        the views): the density of the samples on the surfaces that are seen at all.
    """

    z_m: np.ndarray
    points_base: np.ndarray | None
    view: np.ndarray
    views: np.ndarray
    valid_fraction: float
    local_density: float


def sample_depths(depths: Sequence[np.ndarray], camera: CameraIntrinsics,
                  cam2base: np.ndarray | None = None, max_views: int = STATS_MAX_VIEWS) -> DepthSamples:
    """Sample the valid depth of at most ``max_views`` evenly spread views.

    Parameters
    ----------
    depths : sequence of N (H, W) uint16
        Depth images in scan units.
    camera : CameraIntrinsics
    cam2base : (N, 4, 4) float64, optional
        Camera poses; with them the samples are also given in the base frame.
    max_views : int

    Returns
    -------
    DepthSamples

    Raises
    ------
    InputError
        If no sampled view holds any depth.
    """
    import cv2  # start-up: OpenCV on first use

    n = len(depths)
    views = np.unique(np.linspace(0, n - 1, min(n, max_views)).round().astype(np.int64))
    s = max(1, camera.width // STATS_SAMPLES_PER_ROW)
    v, u = np.mgrid[0:camera.height:s, 0:camera.width:s]
    rays = pixel_rays(camera, u.ravel(), v.ravel())
    zs, pts, idx, density = [], [], [], []
    total = 0
    density_views = set(views[np.unique(np.linspace(0, len(views) - 1, min(len(views), 4)).round().astype(int))])
    for i in views:
        d = np.asarray(depths[i])
        z = d[::s, ::s].ravel() / camera.depth_scale
        ok = z > 0
        total += z.size
        zs.append(z[ok])
        idx.append(np.full(int(ok.sum()), i, np.int64))
        if cam2base is not None:
            pts.append(transform_points(cam2base[i], rays[ok] * z[ok, None]))
        if i in density_views:  # full-resolution neighbourhoods: 4 views are plenty
            valid = (d > 0).astype(np.float32)
            if valid.any():
                density.append(cv2.blur(valid, (5, 5))[valid > 0][::17])
    z_all = np.concatenate(zs)
    if z_all.size == 0:
        raise InputError(f"depth statistics: none of the {len(views)} sampled depth images holds any depth")
    return DepthSamples(z_all, np.concatenate(pts) if cam2base is not None else None, np.concatenate(idx),
                        views, float(z_all.size / total),
                        float(np.median(np.concatenate(density))) if density else 1.0)


def depth_range_m(z_m: np.ndarray, noise_m_per_m2: float, coverage: float = RANGE_COVERAGE,
                  k_sigma: float = RANGE_SIGMAS) -> tuple[float, float]:
    """The depth range holding ``coverage`` of the samples, widened by ``k_sigma`` sigma.

    Parameters
    ----------
    z_m : (N,) float64, metres
        Valid depth samples.
    noise_m_per_m2 : float
        ``sigma(z) = noise_m_per_m2 * z**2``.

    Returns
    -------
    (lo, hi) : float, metres
    """
    tail = 50.0 * (1.0 - coverage)
    lo, hi = np.percentile(z_m, [tail, 100.0 - tail])
    return (max(0.0, float(lo - k_sigma * noise_m_per_m2 * lo * lo)),
            float(hi + k_sigma * noise_m_per_m2 * hi * hi))


def valid_depth_range_m(depths: Sequence[np.ndarray], camera: CameraIntrinsics,
                        meta: dict[str, Any] | None = None) -> tuple[float, float]:
    """The valid depth range of a scan, from its depth distribution (for fusion and odometry).

    The range that holds 99 % of the valid depth of (at most 16) evenly spread frames,
    widened by 4 sigma of the camera's depth noise at each end (:func:`sensor_noise`).

    Parameters
    ----------
    depths : sequence of (H, W) uint16
        Depth images in scan units.
    camera : CameraIntrinsics
    meta : dict, optional
        ``Scan.meta`` (its ``source.sensor`` names the camera of imported datasets).

    Returns
    -------
    (depth_min_m, depth_max_m) : float, metres

    Raises
    ------
    InputError
        If no frame has depth.
    """
    samples = sample_depths(depths, camera)
    model, _ = sensor_noise(camera, meta)
    return depth_range_m(samples.z_m, model.noise_m_per_m2(camera.fx))


@dataclass(frozen=True)
class Observations:
    """How the views see a scan's surface: observation counts and agreement.

    Attributes
    ----------
    p5 : float
        5th percentile over surface samples of the number of frames (of the whole scan,
        scaled from the sampled views) that observe the sample.
    median : float
        The median of the same count.
    disagreement_median_m, disagreement_p90_m : float
        Median and 90th percentile of the depth difference between a sample and another
        view's depth at its pixel, over pairs that agree within the gate, metres. The
        difference of two views' errors: ``median / (0.6745 sqrt(2))`` bounds the noise of
        one view from above (pose and calibration errors add to it).
    """

    p5: float
    median: float
    disagreement_median_m: float
    disagreement_p90_m: float
    pairs: int = 0
    unit_m: float = 0.0

    def noise_bound_m(self) -> float:
        """Upper bound on one view's depth error from the disagreement, metres (inf if unmeasured).

        Never below the quantisation noise of one depth unit (``unit / sqrt(12)``).
        """
        if self.pairs == 0:
            return math.inf
        return max(self.disagreement_median_m / (0.6745 * math.sqrt(2.0)), self.unit_m / math.sqrt(12.0))


def observations(samples: DepthSamples, cam2base: np.ndarray, camera: CameraIntrinsics,
                 depths: Sequence[np.ndarray], noise_m_per_m2: float, frames: int,
                 area: AxisBox | None = None, max_points: int = 40_000) -> Observations:
    """Count, for samples on the surface, the frames that observe them (see :class:`Observations`).

    A sample is observed by a view when it projects inside the image onto a valid depth
    within ``max(2 cm, 4 sigma(z))`` of its own depth in that view.
    """
    keep = np.ones(len(samples.z_m), bool) if area is None else area.contains(samples.points_base)
    idx = np.flatnonzero(keep)
    if len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).round().astype(np.int64)]
    if len(idx) == 0:
        return Observations(1.0, 1.0, 0.0, 0.0, 0, 1.0 / camera.depth_scale)
    pts = samples.points_base[idx]
    count = np.zeros(len(idx), np.int64)
    diffs = []
    for j in samples.views:
        p = transform_points(invert_transform(cam2base[j]), pts)
        z = p[:, 2]
        front = z > 1e-3
        zs = np.where(front, z, 1.0)
        u = np.floor(camera.fx * p[:, 0] / zs + camera.cx + 0.5).astype(np.int64)
        v = np.floor(camera.fy * p[:, 1] / zs + camera.cy + 0.5).astype(np.int64)
        inside = front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        d = np.zeros(len(p))
        d[inside] = np.asarray(depths[j])[v[inside], u[inside]] / camera.depth_scale
        gate = np.maximum(AGREEMENT_GATE_M, 4.0 * noise_m_per_m2 * z * z)
        diff = np.abs(d - z)
        seen = inside & (d > 0) & (diff < gate)
        count += seen
        other = seen & (samples.view[idx] != j)
        diffs.append(diff[other])
    scale = frames / len(samples.views)
    diff_all = np.concatenate(diffs)
    med, p90 = np.percentile(diff_all, [50, 90]) if diff_all.size else (0.0, 0.0)
    return Observations(float(np.percentile(count, WEIGHT_PERCENTILE) * scale), float(np.median(count) * scale),
                        float(med), float(p90), int(diff_all.size), 1.0 / camera.depth_scale)


def estimate_blocks(volume: AxisBox, voxel_m: float, block_resolution: int, trunc_voxels: float) -> int:
    """Upper estimate of the voxel blocks a scan of ``volume`` allocates: its surface shell.

    The surfaces inside a box (table, part, walls) have at most a few times the box's
    footprint in area; the truncation band is one or two blocks thick.
    """
    block_m = voxel_m * block_resolution
    sx, sy, sz = volume.size_m / block_m + 1
    area_blocks = 2 * (sx * sy + sx * sz + sy * sz)
    return int(area_blocks * (1 + 2 * trunc_voxels / block_resolution))


def fits_memory(volume: AxisBox, voxel_m: float, cfg: FusionConfig, trunc_voxels: float) -> bool:
    """Whether :func:`estimate_blocks` of ``volume`` fits ``cfg.max_memory_gb``."""
    bytes_per_block = 20 * cfg.block_resolution ** 3  # tsdf, weight, colour: 5 float32 a voxel
    return estimate_blocks(volume, voxel_m, cfg.block_resolution, trunc_voxels) * bytes_per_block \
        <= cfg.max_memory_gb * 1e9


def fill_static_defaults(cfg: FusionConfig, camera: CameraIntrinsics,
                         meta: dict[str, Any] | None = None) -> FusionConfig:
    """Fill what can be filled without looking at the depth: noise model, voxel, truncation, range.

    For library use of :class:`~cadless.fuse.tsdf.TSDFVolume` without a scan at hand:
    :data:`DEFAULT_VOXEL_M`, 4 voxels, 0-3 m, the camera's noise model. The weight
    threshold stays None (the volume then uses 1 up to 12 frames, else 2).
    """
    model, _ = sensor_noise(camera, meta)
    lo, hi = cfg.depth_range_m
    return dataclasses.replace(
        cfg, voxel_size_m=cfg.voxel_m, trunc_voxel_multiplier=cfg.trunc_voxels, depth_min_m=lo, depth_max_m=hi,
        noise_m_per_m2=model.noise_m_per_m2(camera.fx) if cfg.noise_m_per_m2 is None else cfg.noise_m_per_m2)


def derive_fusion_config(cfg: FusionConfig, camera: CameraIntrinsics, depths: Sequence[np.ndarray],
                         cam2base: np.ndarray, area: AxisBox | None = None,
                         meta: dict[str, Any] | None = None, where: str = "scan.json"
                         ) -> tuple[FusionConfig, list[Derived]]:
    """Fill the fields of ``cfg`` left None from the scan; say why for each.

    Parameters
    ----------
    cfg : FusionConfig
    camera : CameraIntrinsics
    depths : sequence of N (H, W) uint16
        Depth images in scan units.
    cam2base : (N, 4, 4) float64
        Camera poses (for the working volume's depth and the observation counts).
    area : AxisBox, optional
        The working volume; the voxel and truncation follow the depth inside it.
    meta : dict, optional
        ``Scan.meta`` (``source.sensor``).
    where : str
        The scan's ``scan.json``, for the depth-scale error.

    Returns
    -------
    cfg : FusionConfig
        Every field resolved.
    derived : list of Derived
        What was derived, with the reasons (empty when the user set everything).

    Raises
    ------
    InputError
        If no frame has depth, or the median depth is implausible for the depth scale.
    """
    samples = sample_depths(depths, camera, cam2base)
    _check_scale(samples, camera, where)
    in_area = samples.z_m if area is None else samples.z_m[area.contains(samples.points_base)]
    where = "the working volume" if area is not None and in_area.size >= 100 else "all views"
    if in_area.size < 100:
        in_area = samples.z_m
    model, known = sensor_noise(camera, meta)
    noise_model = model.noise_m_per_m2(camera.fx)
    obs = observations(samples, cam2base, camera, depths, cfg.noise_m_per_m2 or noise_model, len(depths),
                       area if where == "the working volume" else None)
    out: list[Derived] = []
    if cfg.noise_m_per_m2 is None:
        z = float(np.median(in_area))
        measured = obs.noise_bound_m() / (z * z)
        noise = round(min(noise_model, measured), 7)
        who = model.name if known else f"camera {camera.model!r} not known: the D415's figures"
        out.append(Derived("fusion.noise_m_per_m2", noise, (
            f"sigma(z) = {noise * 1e3:.3g} mm/m^2 z^2: the smaller of the model {noise_model * 1e3:.3g} ({who}: "
            f"subpixel {model.subpixel:g} px / (fx {camera.fx:.0f} px x baseline {model.baseline_m * 1e3:g} mm); "
            f"{model.reference}) and the bound from the views' disagreement, {obs.noise_bound_m() * 1e3:.2f} mm "
            f"at {z:.2f} m ({measured * 1e3:.3g} mm/m^2)")))
        cfg = dataclasses.replace(cfg, noise_m_per_m2=noise)
    cfg, more = _derive_range(cfg, samples)
    out += more
    cfg, more = _derive_voxel(cfg, camera, samples, in_area, where, area, obs)
    out += more
    cfg, more = _derive_trunc_weight(cfg, in_area, obs, len(depths))
    out += more
    if cfg.edge_filter and cfg.edge_jump_m is None:
        z = float(np.median(in_area))
        jump = (z * math.tan(math.radians(cfg.edge_max_incidence_deg)) / camera.fx
                + 4 * math.sqrt(2) * cfg.noise_m_per_m2 * z * z)
        out.append(Derived("fusion.edge_jump_m", None, f"flying pixels: a jump larger than z tan("
                           f"{cfg.edge_max_incidence_deg:g} deg) / fx + 4 sqrt(2) sigma(z) between neighbours "
                           f"({jump * 1e3:.1f} mm at {z:.2f} m), relative to depth"))
    return cfg.check(), out


def _check_scale(samples: DepthSamples, camera: CameraIntrinsics, where: str) -> None:
    lo, hi = PLAUSIBLE_MEDIAN_DEPTH_M
    med = float(np.median(samples.z_m))
    if not lo <= med <= hi:
        check_depth_scale(np.array([med * camera.depth_scale]), camera.depth_scale,
                          f"{where} camera.depth_scale", "camera.depth_scale")


def _derive_range(cfg: FusionConfig, samples: DepthSamples) -> tuple[FusionConfig, list[Derived]]:
    if cfg.depth_min_m is not None and cfg.depth_max_m is not None:
        return cfg, []
    lo, hi = depth_range_m(samples.z_m, cfg.noise_m_per_m2)
    lo, hi = round(lo, 3), round(hi, 3) + 0.001
    why = (f"99 % of the valid depth of {len(samples.views)} views lies in {lo:.3f}-{hi:.3f} m "
           f"(widened by {RANGE_SIGMAS:g} sigma)")
    out = []
    if cfg.depth_min_m is None:
        cfg = dataclasses.replace(cfg, depth_min_m=lo if cfg.depth_max_m is None or lo < cfg.depth_max_m else 0.0)
        out.append(Derived("fusion.depth_min_m", cfg.depth_min_m, why))
    if cfg.depth_max_m is None:
        cfg = dataclasses.replace(cfg, depth_max_m=max(hi, cfg.depth_min_m + 0.01))
        out.append(Derived("fusion.depth_max_m", cfg.depth_max_m, why))
    return cfg, out


def ladder_voxel_m(ratio: float) -> float:
    """:data:`REFERENCE_VOXEL_M` times ``ratio``, rounded to the nearest step of the sqrt(2) ladder."""
    steps = round(math.log(max(ratio, 1e-6)) / math.log(VOXEL_LADDER_STEP))
    return float(np.clip(round(REFERENCE_VOXEL_M * VOXEL_LADDER_STEP ** steps, 5), 0.0002, 0.05))


def _derive_voxel(cfg: FusionConfig, camera: CameraIntrinsics, samples: DepthSamples, in_area: np.ndarray,
                  where: str, area: AxisBox | None, obs: Observations) -> tuple[FusionConfig, list[Derived]]:
    if cfg.voxel_size_m is not None:
        return cfg, []
    z = float(np.median(in_area))
    sigma = cfg.noise_m_per_m2 * z * z
    density = min(1.0, max(samples.local_density, 0.05))
    spacing = z / (camera.fx * math.sqrt(density))
    # Views at different sub-pixel phases sample the surface between each other's pixels:
    # the samples on it add up over the views that see it. A sample's observation count is
    # its own view plus each other seeing view whose pixel there holds depth (a share
    # `density`): views seeing it x density = count - 1 + density.
    fused = z / (camera.fx * math.sqrt(max(density, obs.median - 1.0 + density)))
    r_lateral = fused / REFERENCE_VOXEL_M
    voxel = ladder_voxel_m(max(1.0, r_lateral))
    reason = (f"{REFERENCE_VOXEL_M * 1e3:g} mm (the papers' D415 cell) unless the depth samples are sparser: fused "
              f"sample spacing {fused * 1e3:.2f} mm at the median depth {z:.3f} m of {where} (one view's "
              f"{spacing * 1e3:.2f} mm: fx {camera.fx:.0f} px, {100 * density:.0f} % of the pixels around a valid one "
              f"hold depth; fused over the views that see the surface, median {obs.median:.1f} observations), on the "
              f"sqrt(2) ladder; the depth noise there (sigma {sigma * 1e3:.2f} mm) sets the truncation")
    trunc = cfg.trunc_voxels
    if area is not None:
        first = voxel
        while voxel < 0.05 and not (fits_memory(area, voxel, cfg, trunc)
                                    and estimate_blocks(area, voxel, cfg.block_resolution, trunc) <= cfg.auto_max_blocks):
            voxel = round(voxel * VOXEL_LADDER_STEP, 5)
        if voxel != first:
            reason += (f"; coarsened to {voxel * 1e3:.2f} mm: the working volume ({_mm(area.size_m)} mm) needs at most "
                       f"fusion.auto_max_blocks = {cfg.auto_max_blocks} voxel blocks (and fusion.max_memory_gb = "
                       f"{cfg.max_memory_gb:g}) at that size")
    return dataclasses.replace(cfg, voxel_size_m=voxel), [Derived("fusion.voxel_size_m", voxel, reason)]


def _mm(size_m: np.ndarray) -> str:
    return " x ".join(f"{v * 1e3:.0f}" for v in size_m)


def _derive_trunc_weight(cfg: FusionConfig, in_area: np.ndarray, obs: Observations | None,
                         frames: int) -> tuple[FusionConfig, list[Derived]]:
    out = []
    if cfg.trunc_voxel_multiplier is None:
        voxel = cfg.voxel_m
        z_far = float(np.percentile(in_area, 90))
        noise_m = TRUNC_SIGMAS * cfg.noise_m_per_m2 * z_far ** 2
        need = max(DEFAULT_TRUNC_VOXELS * voxel, noise_m, obs.disagreement_p90_m)
        mult = float(min(32.0, math.ceil(2.0 * need / voxel - 1e-9) / 2.0))
        out.append(Derived("fusion.trunc_voxel_multiplier", mult, (
            f"{mult:g} voxels = {mult * voxel * 1e3:.1f} mm: at least {DEFAULT_TRUNC_VOXELS:g} voxels, "
            f"{TRUNC_SIGMAS:g} sigma of the noise at {z_far:.2f} m ({noise_m * 1e3:.1f} mm) and the 90th "
            f"percentile of the disagreement between views ({obs.disagreement_p90_m * 1e3:.1f} mm)")))
        cfg = dataclasses.replace(cfg, trunc_voxel_multiplier=mult)
    if cfg.weight_threshold is None:
        w = 2.0 if obs.p5 >= WEIGHT2_MIN_OBSERVATIONS else 1.0
        out.append(Derived("fusion.weight_threshold", w, (
            f"the least-observed 5 % of the surface is seen by {obs.p5:.1f} of {frames} frames (median "
            f"{obs.median:.1f}); " + ("2 drops what one frame alone saw and keeps 95 % of the cubes there"
                                      if w == 2 else f"2 would drop more than 5 % of the cubes there (needs "
                                      f"{WEIGHT2_MIN_OBSERVATIONS:g})"))))
        cfg = dataclasses.replace(cfg, weight_threshold=w)
    return cfg, out
