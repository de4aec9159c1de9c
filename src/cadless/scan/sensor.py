"""The depth cameras the simulator models: modes, intrinsics and depth errors.

Three sensors (:data:`SENSORS`), each with the physics that sets its errors:

- **D415** (Intel RealSense, active stereo, rolling shutter): colour HFOV 69.4 deg, VFOV
  42.5 deg; depth aligned to the colour camera, so the scan's intrinsics are the colour
  ones; depth imagers HFOV about 65 deg, baseline 55 mm. Modes 1280x720 (MinZ 0.45 m) and
  848x480 (MinZ 0.31 m).
- **D435** (Intel RealSense, active stereo, global shutter, wide angle): depth FOV
  87 x 58 deg, baseline 50 mm. Modes 848x480 (MinZ ~0.18 m) and 1280x720 (MinZ 0.28 m, the
  datasheet's figure at full resolution); Intel's tuning guide gives
  ``MinZ = f_px * baseline / 126`` (126 px of disparity search), which reproduces the
  D415's 0.45 / 0.31 m and the D435's 0.28 m at 1280x720, hence ~0.18 m at 848x480. The
  images here are in the depth imager's frame (colour registered to depth, with the
  depth FOV: an idealisation; the real D435's colour camera covers 69 x 42 deg only).
- **Kinect** (Kinect v1 / PrimeSense-like structured light): 640x480, FOV 57 x 43 deg,
  IR camera focal ~580 px, projector 75 mm from the IR camera, range 0.5-4 m, depth in
  1 mm units. Disparity is measured in 1/8 pixel steps (Khoshelham and Oude Elberink,
  Sensors 2012, 12:1437): depth resolution ``z**2 / (8 f b)`` (7 mm at 2 m, 7 cm at
  5 m) and random error growing with ``z**2`` to ~4 cm at 5 m.

Noise: a stereo camera's depth RMS error is ``sigma_z = z**2 * subpixel / (f_px * b)``
(Intel's depth tuning guide; subpixel ~0.08 with good texture); for the Kinect the
disparity gets Gaussian noise of ``subpixel`` pixels and is then quantised to
``disparity_step_px``. Holes: grazing angles, dark spots, random dropouts, and (with
``shadows``) surfaces hidden from the second imager (stereo) or from the projector
(structured light).

:func:`apply_depth_errors` turns an ideal depth image into a sensor-like one;
:func:`depth_to_uint16` applies the range limits and quantises to scan units.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cadless.errors import ConfigError, InputError
from cadless.camera import CameraIntrinsics

#: Colour field of view of the D415 (degrees), horizontal and vertical.
D415_COLOR_HFOV_DEG = 69.4
D415_COLOR_VFOV_DEG = 42.5
#: Horizontal field of view of the D415 depth (stereo) imagers, degrees.
D415_DEPTH_HFOV_DEG = 65.0
#: Stereo baseline of the D415, metres.
D415_BASELINE_M = 0.055
#: Disparity search range of the RealSense D400 ASIC, pixels (MinZ = f_px * baseline / 126).
D400_DISPARITY_RANGE_PX = 126.0


@dataclass(frozen=True)
class SensorMode:
    """One streaming mode of the depth camera: aligned intrinsics, depth focal length, range.

    Attributes
    ----------
    camera : CameraIntrinsics
        The aligned colour/depth image's pinhole camera (its ``width``, ``height``, ``fx``,
        ``fy``, ``cx``, ``cy`` and ``model`` are read through as this mode's). Pixel
        ``(u, v)`` (integer column, row) looks along ``((u - cx) / fx, (v - cy) / fy, 1)`` in
        the camera optical frame (x right, y down, z forward), as in OpenCV and Open3D.
    depth_focal_px : float
        Focal length of the stereo imagers at the native resolution of this mode, pixels;
        it sets the depth noise (disparity error of ``subpixel`` pixels).
    min_range_m, max_range_m : float
        No depth is reported nearer than ``min_range_m`` or beyond ``max_range_m``, metres.
    name : str
        Human-readable name, e.g. ``"D415 1280x720"``.
    """

    camera: CameraIntrinsics
    depth_focal_px: float
    min_range_m: float
    max_range_m: float
    name: str = "D415"

    # The pinhole camera's own fields, read through (one camera type: cadless.camera).
    width = property(lambda self: self.camera.width)
    height = property(lambda self: self.camera.height)
    fx = property(lambda self: self.camera.fx)
    fy = property(lambda self: self.camera.fy)
    cx = property(lambda self: self.camera.cx)
    cy = property(lambda self: self.camera.cy)
    model = property(lambda self: self.camera.model)

    def intrinsics(self, depth_scale: float = 1000.0) -> CameraIntrinsics:
        """The scan-folder intrinsics of this mode (``depth_scale`` units per metre)."""
        return replace(self.camera, depth_scale=float(depth_scale))

    def scaled(self, factor: float) -> SensorMode:
        """The same sensor rendered at ``factor`` times the image size (tests, previews).

        Intrinsics scale with the image; ``depth_focal_px`` and the range limits stay those
        of the native mode, so depth noise and holes keep their physical size.
        """
        if not (isinstance(factor, (int, float)) and 0.0 < factor <= 4.0):
            raise ConfigError(f"image scale: expected a number in (0, 4], got {factor!r}")
        k = self.camera.scaled(float(factor))
        return SensorMode(k, self.depth_focal_px, self.min_range_m, self.max_range_m,
                          f"{self.name} scaled x{factor:g} ({k.width}x{k.height})")

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form (all fields, SI units; the camera's flattened in)."""
        cam = {k: getattr(self.camera, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}
        return {**cam, **{f.name: getattr(self, f.name) for f in fields(self) if f.name != "camera"},
                "model": self.model}


def d415_mode(width: int, height: int, min_range_m: float, max_range_m: float = 3.0) -> SensorMode:
    """Build a D415 mode from the fields of view, principal point at the image centre.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    min_range_m, max_range_m : float
        Range limits, metres.

    Returns
    -------
    SensorMode
        ``fx = (W / 2) / tan(HFOV / 2)``, ``fy = (H / 2) / tan(VFOV / 2)``,
        ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2`` (pixel centres at integers),
        ``depth_focal_px = (W / 2) / tan(65 deg / 2)``.
    """
    return SENSORS["d415"].mode(width, height, min_range_m, max_range_m)


@dataclass(frozen=True)
class SensorSpec:
    """A depth camera model: fields of view, geometry, modes and the physics of its noise.

    Attributes
    ----------
    key : str
        Short name (``--sensor``).
    model : str
        ``camera.model`` in ``scan.json``.
    hfov_deg, vfov_deg : float
        Field of view of the (aligned) images, degrees.
    depth_hfov_deg : float
        Horizontal field of view of the depth imager; sets ``depth_focal_px``.
    baseline_m : float
        Stereo baseline or projector-to-camera distance, metres (the second viewpoint
        sits at ``+baseline`` along the optical frame's x).
    modes : tuple of ((width, height), min_range_m)
        Streaming modes, the first is the default.
    max_range_m : float
        No depth beyond this, metres.
    subpixel : float
        Disparity noise RMS, pixels.
    disparity_step_px : float
        Disparity quantisation step, pixels (0: none, as the D400's 1/32 px subpixel
        steps are far below its noise).
    flying_pixel_rel : float
        Flying pixels at depth jumps larger than this fraction of the depth (on top of the
        absolute threshold): at 1-3 m neighbouring pixels of ordinary surfaces differ by
        more than 8 mm, so a structured-light sensor's edge artefacts scale with depth.
    depth_unit_m : float
        The unit the sensor's SDK stores depth in by default, metres.
    colour_noise_dn : float
        Typical colour noise of its RGB camera in good light, 8-bit levels RMS.
    """

    key: str
    model: str
    hfov_deg: float
    vfov_deg: float
    depth_hfov_deg: float
    baseline_m: float
    modes: tuple[tuple[tuple[int, int], float], ...]
    max_range_m: float
    subpixel: float
    disparity_step_px: float = 0.0
    flying_pixel_rel: float = 0.0
    depth_unit_m: float = 0.001
    colour_noise_dn: float = 1.0

    def mode(self, width: int, height: int, min_range_m: float, max_range_m: float | None = None) -> SensorMode:
        """A mode of this sensor from its fields of view (principal point at the image centre)."""
        fx = (width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        fy = (height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)
        f_depth = (width / 2.0) / math.tan(math.radians(self.depth_hfov_deg) / 2.0)
        camera = CameraIntrinsics(int(width), int(height), fx, fy, (width - 1) / 2.0, (height - 1) / 2.0,
                                  model=self.model)
        return SensorMode(camera, f_depth, float(min_range_m),
                          float(self.max_range_m if max_range_m is None else max_range_m),
                          f"{self.key.upper()} {width}x{height}")

    @functools.cached_property
    def resolutions(self) -> dict[tuple[int, int], SensorMode]:
        """Every mode, keyed by (width, height)."""
        return {res: self.mode(res[0], res[1], min_r) for res, min_r in self.modes}

    @property
    def default_resolution(self) -> tuple[int, int]:
        return self.modes[0][0]

    def noise(self, preset: DepthErrorModel) -> DepthErrorModel:
        """``preset``'s depth errors with this sensor's noise physics (kept off where the preset has none)."""
        noisy = preset.subpixel > 0
        return replace(preset, subpixel=self.subpixel if noisy else 0.0, baseline_m=self.baseline_m,
                       disparity_step_px=self.disparity_step_px if noisy else 0.0,
                       flying_pixel_rel=self.flying_pixel_rel if preset.flying_pixel_jump_m > 0 else 0.0)


#: The sensors, by ``--sensor`` key; a new one is one new entry.
SENSORS: dict[str, SensorSpec] = {
    "d415": SensorSpec("d415", "Intel RealSense D415", D415_COLOR_HFOV_DEG, D415_COLOR_VFOV_DEG,
                       D415_DEPTH_HFOV_DEG, D415_BASELINE_M, (((1280, 720), 0.45), ((848, 480), 0.31)),
                       3.0, subpixel=0.08, colour_noise_dn=1.5),
    "d435": SensorSpec("d435", "Intel RealSense D435", 87.0, 58.0, 87.0, 0.050,
                       (((848, 480), 0.18), ((1280, 720), 0.28)), 3.0, subpixel=0.08, colour_noise_dn=1.5),
    "kinect": SensorSpec("kinect", "Kinect-like structured light 640x480", 57.0, 43.0, 57.8, 0.075,
                         (((640, 480), 0.5),), 4.0, subpixel=0.06, disparity_step_px=0.125,
                         flying_pixel_rel=0.02, depth_unit_m=0.001, colour_noise_dn=3.0),
}

#: The two D415 modes of the papers, keyed by (width, height). 1280x720: fx ~ 924,
#: fy ~ 926, depth focal ~ 1005 px, min range 0.45 m; 848x480: fx ~ 612, fy ~ 617,
#: depth focal ~ 666 px, min range 0.31 m. Max range 3 m for both.
D415_MODES: dict[tuple[int, int], SensorMode] = SENSORS["d415"].resolutions


def get_sensor(key: str) -> SensorSpec:
    """The sensor named ``key`` (see :data:`SENSORS`).

    Raises
    ------
    ConfigError
        For an unknown name; the message lists the known ones.
    """
    if key not in SENSORS:
        raise ConfigError(f"sensor {key!r}: expected one of {', '.join(SENSORS)}")
    return SENSORS[key]


def get_mode(resolution: tuple[int, int] | list[int] | None, sensor: str = "d415") -> SensorMode:
    """Return the mode of ``sensor`` for ``resolution = (width, height)`` (None: its default).

    Raises
    ------
    ConfigError
        If the sensor is unknown or the resolution is not one of its modes.
    """
    spec = get_sensor(sensor)
    if resolution is None:
        return spec.resolutions[spec.default_resolution]
    try:
        key = (int(resolution[0]), int(resolution[1]))
    except (TypeError, ValueError, IndexError):
        raise ConfigError(f"resolution: expected (width, height), got {resolution!r}") from None
    if key not in spec.resolutions:
        known = ", ".join(f"{w}x{h}" for w, h in spec.resolutions)
        raise ConfigError(f"resolution: {key[0]}x{key[1]} is not a {spec.key.upper()} mode here (known: {known})")
    return spec.resolutions[key]


@dataclass(frozen=True)
class DepthErrorModel:
    """Every depth error the simulator applies; all zero means a perfect depth camera.

    Attributes
    ----------
    subpixel : float
        Stereo matching error in pixels of disparity (RMS). Depth noise is Gaussian with
        ``sigma_z = z**2 * subpixel / (depth_focal_px * baseline_m)``; 0 disables it.
        Intel quotes ~0.08 for a well-textured scene.
    baseline_m : float
        Stereo baseline, metres (55 mm on the D415).
    max_incidence_deg : float
        No depth where the angle between the viewing ray and the surface normal exceeds
        this (grazing surfaces); 90 disables it.
    dropout_fraction : float
        Fraction of the remaining valid pixels dropped at random (0..1).
    dark_threshold : float
        No depth where the observed colour intensity (mean of R, G, B, as a fraction of
        full scale, 0..1) is below this: dark spots absorb the projector pattern. 0 disables.
    flying_pixel_jump_m : float
        Pixels next to a depth discontinuity larger than this (metres, 8-neighbourhood) get a
        depth interpolated between their own and the other side's: ``z + a * (z_other - z)``,
        ``a ~ U(0, 0.5)``, so both sides of an edge bleed into the gap. 0 disables.
    depth_scale_bias : float
        Multiplicative depth scale error: reported depth = ``(1 + bias) * depth``
        (e.g. 0.001 for 0.1 %).
    disparity_step_px : float
        Structured light: the disparity ``f * b / z`` gets Gaussian noise of ``subpixel``
        pixels and is quantised to this step (1/8 px on a Kinect v1); 0: the stereo model
        above (Gaussian depth noise, no quantisation).
    flying_pixel_rel : float
        The flying-pixel threshold grows with depth: ``max(flying_pixel_jump_m,
        flying_pixel_rel * z)`` (0: absolute threshold only).
    shadows : float
        1: no depth where the second viewpoint (the other stereo imager, or the projector)
        cannot see the surface (the occlusion band beside every foreground edge); 0: off.
    """

    subpixel: float = 0.0
    baseline_m: float = D415_BASELINE_M
    max_incidence_deg: float = 90.0
    dropout_fraction: float = 0.0
    dark_threshold: float = 0.0
    flying_pixel_jump_m: float = 0.0
    depth_scale_bias: float = 0.0
    disparity_step_px: float = 0.0
    flying_pixel_rel: float = 0.0
    shadows: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "subpixel": self.subpixel >= 0.0,
            "baseline_m": self.baseline_m > 0.0,
            "max_incidence_deg": 0.0 < self.max_incidence_deg <= 90.0,
            "dropout_fraction": 0.0 <= self.dropout_fraction <= 1.0,
            "dark_threshold": 0.0 <= self.dark_threshold <= 1.0,
            "flying_pixel_jump_m": self.flying_pixel_jump_m >= 0.0,
            "depth_scale_bias": -0.5 < self.depth_scale_bias < 0.5,
            "disparity_step_px": 0.0 <= self.disparity_step_px <= 2.0,
            "flying_pixel_rel": 0.0 <= self.flying_pixel_rel <= 0.5,
            "shadows": self.shadows in (0.0, 1.0),
        }
        expected = {"subpixel": ">= 0", "baseline_m": "> 0", "max_incidence_deg": "in (0, 90]",
                    "dropout_fraction": "in [0, 1]", "dark_threshold": "in [0, 1]",
                    "flying_pixel_jump_m": ">= 0", "depth_scale_bias": "in (-0.5, 0.5)",
                    "disparity_step_px": "in [0, 2]", "flying_pixel_rel": "in [0, 0.5]", "shadows": "0 or 1"}
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"DepthErrorModel.{name}: expected a finite number, got {value!r}")
            if not ok:
                raise ConfigError(f"DepthErrorModel.{name}: expected {expected[name]}, got {value!r}")

    def noise_std_m(self, depth_m: np.ndarray | float, depth_focal_px: float) -> np.ndarray | float:
        """RMS depth error at ``depth_m`` (metres) for a depth focal length in pixels.

        Stereo: ``z**2 * subpixel / (f * b)``. Structured light: the same with the
        quantisation of the disparity added, ``sqrt(subpixel**2 + step**2 / 12)`` pixels
        (to first order in the disparity error).
        """
        disparity_px = math.sqrt(self.subpixel ** 2 + self.disparity_step_px ** 2 / 12.0) \
            if self.disparity_step_px > 0 else self.subpixel
        return np.square(depth_m) * (disparity_px / (depth_focal_px * self.baseline_m))

    def to_json(self) -> dict[str, float]:
        """Every field, by name (SI units except ``max_incidence_deg``)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@functools.lru_cache(maxsize=8)
def ray_directions(mode: SensorMode) -> np.ndarray:
    """Viewing ray of every pixel in the camera optical frame, with unit z component.

    Parameters
    ----------
    mode : SensorMode

    Returns
    -------
    (H, W, 3) float32, camera optical frame
        ``((u - cx) / fx, (v - cy) / fy, 1)``; a ray parameter along it is the depth
        along the optical axis. Read-only (cached).
    """
    u = (np.arange(mode.width, dtype=np.float64) - mode.cx) / mode.fx
    v = (np.arange(mode.height, dtype=np.float64) - mode.cy) / mode.fy
    dirs = np.empty((mode.height, mode.width, 3), dtype=np.float32)
    dirs[..., 0] = u[None, :]
    dirs[..., 1] = v[:, None]
    dirs[..., 2] = 1.0
    dirs.setflags(write=False)
    return dirs


@functools.lru_cache(maxsize=8)
def _unit_rays(mode: SensorMode) -> np.ndarray:
    """:func:`ray_directions` normalised to unit length, (H, W, 3) float32, read-only."""
    rays = ray_directions(mode)
    unit = (rays / np.linalg.norm(rays, axis=2, keepdims=True)).astype(np.float32)
    unit.setflags(write=False)
    return unit


def _neighbour_extremes(depth: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Max and min of the valid 8-neighbours of every pixel (own value where none)."""
    hi = depth.copy()
    lo = depth.copy()
    big = np.where(valid, depth, -np.inf)
    small = np.where(valid, depth, np.inf)
    h, w = depth.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            ys = slice(max(dy, 0), h + min(dy, 0))
            yd = slice(max(-dy, 0), h + min(-dy, 0))
            xs = slice(max(dx, 0), w + min(dx, 0))
            xd = slice(max(-dx, 0), w + min(-dx, 0))
            np.maximum(hi[yd, xd], big[ys, xs], out=hi[yd, xd])
            np.minimum(lo[yd, xd], small[ys, xs], out=lo[yd, xd])
    return hi, lo


def apply_depth_errors(depth_m: np.ndarray, normals_cam: np.ndarray | None, color: np.ndarray | None,
                       cfg: DepthErrorModel, rng: np.random.Generator | int | None = None, *,
                       mode: SensorMode | None = None, occluded: np.ndarray | None = None) -> np.ndarray:
    """Turn an ideal depth image into a sensor-like one.

    Applied in this order: flying pixels at depth jumps, no depth beyond the incidence
    limit, no depth in the second viewpoint's shadows (``cfg.shadows``), noise growing
    with ``z**2`` (Gaussian depth noise, or noisy quantised disparity), the scale bias,
    holes on dark colour, random dropouts. Range limits are applied later by
    :func:`depth_to_uint16`.

    Parameters
    ----------
    depth_m : (H, W) float, metres, camera optical frame z
        Ideal depth along the optical axis; 0 or non-finite = no surface.
    normals_cam : (H, W, 3) float or None, camera optical frame
        Unit surface normals at each pixel (either orientation). Needed only when
        ``cfg.max_incidence_deg < 90``.
    color : (H, W, 3) uint8 RGB or None
        The observed colour image. Needed only when ``cfg.dark_threshold > 0``.
    cfg : DepthErrorModel
    rng : numpy.random.Generator or int or None
        Source of randomness (seed or generator).
    mode : SensorMode or None
        Gives the viewing rays and the stereo focal length; default: the D415 mode whose
        size matches the image.
    occluded : (H, W) bool or None
        Pixels the second viewpoint cannot see; None: :func:`stereo_occlusion` of the
        ideal depth (used only when ``cfg.shadows`` is on).

    Returns
    -------
    (H, W) float32, metres
        Depth with errors; 0 where there is no depth.

    Raises
    ------
    InputError
        If shapes disagree, a needed input is missing, or no mode matches the image size.
    """
    depth = np.asarray(depth_m)
    mode = _mode_of(depth, mode)
    h, w = depth.shape
    gen = np.random.default_rng(rng)
    z = np.array(depth, dtype=np.float32)  # copy
    valid = np.isfinite(z) & (z > 0)
    z[~valid] = 0.0

    if cfg.flying_pixel_jump_m > 0:
        _flying_pixels(z, valid, cfg, gen)

    if cfg.max_incidence_deg < 90.0:
        valid &= _within_incidence(normals_cam, mode, cfg.max_incidence_deg)

    if cfg.shadows:
        hidden = stereo_occlusion(z, valid, mode.fx, cfg.baseline_m) if occluded is None else occluded
        valid &= ~np.asarray(hidden, dtype=bool)

    if cfg.disparity_step_px > 0:
        z = _quantised_disparity_depth(z, valid, cfg, mode.depth_focal_px, gen)
    elif cfg.subpixel > 0:
        sigma = cfg.noise_std_m(z, mode.depth_focal_px).astype(np.float32)
        z += sigma * gen.standard_normal((h, w), dtype=np.float32)

    if cfg.depth_scale_bias != 0:
        z *= np.float32(1.0 + cfg.depth_scale_bias)

    if cfg.dark_threshold > 0:
        valid &= _bright_enough(color, (h, w), cfg.dark_threshold)

    if cfg.dropout_fraction > 0:
        valid &= gen.random((h, w), dtype=np.float32) >= cfg.dropout_fraction

    z[~valid] = 0.0
    z[z < 0] = 0.0
    return z


def _mode_of(depth: np.ndarray, mode: SensorMode | None) -> SensorMode:
    """The sensor mode of an (H, W) depth image: ``mode`` checked, or the D415's of that size."""
    if depth.ndim != 2:
        raise InputError(f"depth_m: expected an (H, W) array, got shape {depth.shape}")
    h, w = depth.shape
    if mode is None:
        if (w, h) not in D415_MODES:
            raise InputError(f"apply_depth_errors: no D415 mode is {w}x{h}; pass mode=")
        mode = D415_MODES[(w, h)]
    if (mode.width, mode.height) != (w, h):
        raise InputError(f"depth_m: size {w}x{h} differs from mode {mode.width}x{mode.height}")
    return mode


def _flying_pixels(z: np.ndarray, valid: np.ndarray, cfg: DepthErrorModel, gen: np.random.Generator) -> None:
    """Move the pixels at a depth jump a random part (0..0.5) of the way across it, in place."""
    hi, lo = _neighbour_extremes(z, valid)
    jump = cfg.flying_pixel_jump_m if cfg.flying_pixel_rel == 0 else \
        np.maximum(np.float32(cfg.flying_pixel_jump_m), np.float32(cfg.flying_pixel_rel) * z)
    up = valid & (hi - z > jump)      # foreground pixel next to background
    down = valid & (z - lo > jump)    # background pixel next to foreground
    other = np.where(up, hi, lo)
    edge = up | down
    n_edge = int(np.count_nonzero(edge))
    if n_edge:
        a = gen.uniform(0.0, 0.5, n_edge).astype(np.float32)
        z[edge] = z[edge] + a * (other[edge] - z[edge])


def _within_incidence(normals_cam: np.ndarray | None, mode: SensorMode, max_incidence_deg: float) -> np.ndarray:
    """(H, W) bool: pixels whose surface is seen within ``max_incidence_deg`` of its normal."""
    if normals_cam is None:
        raise InputError("apply_depth_errors: max_incidence_deg < 90 needs normals_cam")
    n = np.asarray(normals_cam, dtype=np.float32)
    if n.shape != (mode.height, mode.width, 3):
        raise InputError(f"normals_cam: expected shape {(mode.height, mode.width, 3)}, got {n.shape}")
    cos_incidence = np.abs(np.einsum("ijk,ijk->ij", n, _unit_rays(mode)))
    return cos_incidence >= np.float32(math.cos(math.radians(max_incidence_deg)))


def _bright_enough(color: np.ndarray | None, shape: tuple[int, int], dark_threshold: float) -> np.ndarray:
    """(H, W) bool: pixels bright enough to give depth (summed RGB at least ``dark_threshold``
    of full white)."""
    if color is None:
        raise InputError("apply_depth_errors: dark_threshold > 0 needs the colour image")
    c = np.asarray(color)
    if c.shape != (*shape, 3) or c.dtype != np.uint8:
        raise InputError(f"color: expected ({shape[0]}, {shape[1]}, 3) uint8, got {c.shape} {c.dtype}")
    intensity_sum = c[..., 0].astype(np.uint16) + c[..., 1] + c[..., 2]
    return intensity_sum >= np.uint16(min(765, math.ceil(dark_threshold * 765.0)))


def stereo_occlusion(depth_m: np.ndarray, valid: np.ndarray, fx_px: float, baseline_m: float,
                     tolerance_px: float = 0.5) -> np.ndarray:
    """Pixels a second viewpoint ``baseline_m`` along +x cannot see (stereo/projector shadows).

    The second camera (the other imager, or the projector) is the first one translated
    along its x axis, so each image row is an epipolar line: pixel ``u`` of disparity
    ``d = fx b / z`` lands at ``u - d`` in the second view. Along a visible surface that
    position grows with ``u``; a pixel is hidden when some pixel to its right lands at or
    left of it (something nearer is in the way, or the surface faces away from the second
    viewpoint). Exact for pixel-sampled surfaces; occluders outside the image are missed.

    Parameters
    ----------
    depth_m : (H, W) float, metres
        Ideal depth; only ``valid`` pixels occlude.
    valid : (H, W) bool
    fx_px : float
        Horizontal focal length of the image, pixels.
    baseline_m : float
        Distance to the second viewpoint, metres.
    tolerance_px : float
        Ordering violations smaller than this are ignored (sampling).

    Returns
    -------
    (H, W) bool
    """
    z = np.asarray(depth_m, dtype=np.float32)
    h, w = z.shape
    disparity = np.where(valid, np.float32(fx_px * baseline_m) / np.where(valid, z, np.float32(1.0)), np.float32(0.0))
    landing = np.arange(w, dtype=np.float32)[None, :] - disparity
    landing = np.where(valid, landing, np.float32(np.inf))
    # Smallest landing position of the pixels strictly to the right of each pixel.
    right = np.minimum.accumulate(landing[:, ::-1], axis=1)[:, ::-1]
    right = np.concatenate([right[:, 1:], np.full((h, 1), np.inf, dtype=np.float32)], axis=1)
    return valid & (right < landing - np.float32(tolerance_px))


def _quantised_disparity_depth(z: np.ndarray, valid: np.ndarray, cfg: DepthErrorModel, focal_px: float,
                               gen: np.random.Generator) -> np.ndarray:
    """Structured-light depth: disparity ``f b / z`` + N(0, subpixel), rounded to the step."""
    fb = np.float32(focal_px * cfg.baseline_m)
    disparity = np.where(valid, fb / np.where(valid, z, np.float32(1.0)), np.float32(0.0))
    if cfg.subpixel > 0:
        disparity += np.float32(cfg.subpixel) * gen.standard_normal(z.shape, dtype=np.float32)
    step = np.float32(cfg.disparity_step_px)
    disparity = np.rint(disparity / step) * step
    out = np.where(valid & (disparity > 0), fb / np.maximum(disparity, step), np.float32(0.0))
    return out.astype(np.float32)


def depth_to_uint16(depth_m: np.ndarray, mode: SensorMode, depth_scale: float = 1000.0) -> np.ndarray:
    """Quantise depth to scan units, with the sensor's range limits.

    Parameters
    ----------
    depth_m : (H, W) float, metres
        0 or non-finite = no depth.
    mode : SensorMode
        Gives ``min_range_m`` and ``max_range_m``.
    depth_scale : float
        Units per metre (1000: millimetres, the D415 default).

    Returns
    -------
    (H, W) uint16
        ``round(depth_m * depth_scale)``; 0 where there is no depth, nearer than
        ``min_range_m``, beyond ``max_range_m`` or beyond the uint16 range.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(z) & (z >= mode.min_range_m) & (z <= mode.max_range_m)
    q = np.rint(np.where(ok, z, 0.0) * depth_scale)
    q[(q > 65535) | (q < 0)] = 0
    return q.astype(np.uint16)
