"""The simulated cell: a UR5e with a D415 on its flange scanning a workpiece on a table.

:func:`simulate` writes a scan folder (contracts section 1) with ground truth in ``truth/``.

The cell (base frame = the UR5e base, on the table top):

- table top at z = 0, 1.2 x 0.8 m (x in [-0.6, 0.6], y in [-0.75, 0.05]), with a
  procedural wood-like texture (grain + speckle, mid grey-brown) so that RGB-D odometry
  has photometric structure to track; a floor 0.75 m below with a coarser texture;
- the workpiece resting on the table at ``position_m`` (default 0.47 m in front of the
  robot, where a UR5e reaches every view of all the built-in parts), light metal grey,
  optionally with a painted spot;
- the camera on the flange through :data:`DEFAULT_CAM2FLANGE`; light from next to the
  lens: colour = albedo x (ambient + Lambertian from the light).

Poses. The robot is commanded with the *reported* (calibrated) hand-eye, so
``flange2base_true = cam2base_planned @ inv(cam2flange_reported)``; the images are
rendered from the *true* camera pose ``flange2base_true @ cam2flange_true``; ``scan.json``
gets the *reported* flange poses ``flange2base_true @ noise_k`` and the reported
hand-eye ``cam2flange_true @ hand_eye_error``. ``truth/truth.json`` keeps everything.

Each error source draws from its own random stream (spawned from the seed), so switching
one error on or off leaves the others' draws unchanged.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import ConfigError
from cadless.geometry import (
    check_transform,
    invert_transform,
    make_transform,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from cadless.scan.folder import ScanWriter
from cadless.scan.render import RenderScene, Surface, _rotate
from cadless.scan.scanpath import ScanPathConfig
from cadless.scan.paths import CONTINUOUS_KINDS, PATH_KINDS, PathOptions, PlannedViews, ViewRequest, plan_views
from cadless.scan.sensor import (
    DepthErrorModel,
    SensorMode,
    apply_depth_errors,
    depth_to_uint16,
    get_mode,
    get_sensor,
)
from cadless.scan.textures import Albedo, LightingConfig, TextureConfig, make_texture, wood_texture
from cadless.scan.workpieces import (
    BUILTIN_WORKPIECES,
    PaintedSpot,
    box,
    Workpiece,
    get_workpiece,
    placement,
    top_height_at,
)

log = logging.getLogger(__name__)

#: Default workpiece position on the table (footprint centre), metres, base frame.
DEFAULT_POSITION_M = (0.0, -0.47)
#: Table top: size (x, y) and centre (x, y), metres, base frame; top at z = 0.
TABLE_SIZE_M = (1.2, 0.8)
TABLE_CENTER_M = (0.0, -0.35)
TABLE_THICKNESS_M = 0.04
#: Floor height, metres, base frame.
FLOOR_Z_M = -0.75
#: True hand-eye of the simulated cell: camera optical axis along the flange z, camera 70 mm
#: off the flange axis (on the side that is "down" in its images) and 40 mm in front of the
#: flange face, rotated 180 deg about the flange z. Camera optical frame -> flange.
DEFAULT_CAM2FLANGE = make_transform(rotvec_to_matrix([0.0, 0.0, math.pi]), (0.0, -0.07, 0.04))
#: Albedos (linear, 0..1).
WORKPIECE_ALBEDO = (0.74, 0.75, 0.77)
TABLE_ALBEDO = (0.56, 0.47, 0.38)
FLOOR_ALBEDO = (0.36, 0.36, 0.38)
#: Table texture resolution, metres per texel.
TEXEL_M = 0.0005
#: The workpiece's look in the original cell: uniform light metal grey, matte.
DEFAULT_PART_TEXTURE = TextureConfig(kind="none", albedo=WORKPIECE_ALBEDO)

_GEOM_TABLE, _GEOM_FLOOR, _GEOM_WORKPIECE = "table", "floor", "workpiece"


@dataclass(frozen=True)
class PoseError:
    """Size of a rigid-pose error.

    Attributes
    ----------
    translation_m : float
        Metres. Hand-eye error: exact length of the offset (random direction). Robot pose
        noise: RMS length of the per-frame offset (isotropic Gaussian).
    rotation_deg : float
        Degrees. Hand-eye error: exact angle (random axis). Robot pose noise: RMS angle.
    """

    translation_m: float = 0.0
    rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("translation_m", "rotation_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"pose error {name}: expected a number >= 0, got {v!r}")


@dataclass(frozen=True)
class Preset:
    """A named set of simulated errors."""

    depth_errors: DepthErrorModel
    hand_eye_error: PoseError
    robot_pose_noise: PoseError
    description: str = ""


_D415_DEPTH = DepthErrorModel(subpixel=0.08, baseline_m=0.055, max_incidence_deg=75.0,
                              dropout_fraction=0.01, dark_threshold=0.05, flying_pixel_jump_m=0.010,
                              depth_scale_bias=0.001)

#: Error presets: ``ideal`` (a perfect sensor and robot), ``d415`` (a well-calibrated D415
#: cell) and ``harsh`` (3x the scale bias, a poorer hand-eye calibration).
PRESETS: dict[str, Preset] = {
    "ideal": Preset(DepthErrorModel(), PoseError(), PoseError(), "no errors at all"),
    "d415": Preset(_D415_DEPTH, PoseError(0.0003, 0.05), PoseError(0.0001, 0.01),
                   "D415 noise (subpixel 0.08), no depth beyond 75 deg incidence, 1 % dropouts, "
                   "flying pixels at jumps > 10 mm, holes on dark colour, 0.1 % scale bias; hand-eye "
                   "0.3 mm / 0.05 deg; robot pose noise 0.1 mm / 0.01 deg RMS"),
    "harsh": Preset(dataclasses.replace(_D415_DEPTH, depth_scale_bias=0.003), PoseError(0.0008, 0.15),
                    PoseError(0.0001, 0.01), "as d415 with 0.3 % scale bias and hand-eye 0.8 mm / 0.15 deg"),
}


@dataclass(frozen=True)
class ContinuousConfig:
    """Continuous capture: give two independent quantities of Eq. 1 (the rest follow).

    Attributes
    ----------
    n_frames : float or None
        Images in the scan.
    step_m : float or None
        Path length between images, metres.
    speed_m_s : float or None
        Camera speed, m/s.
    time_s : float or None
        Scanning time, seconds.
    fps : float or None
        Frame rate, images per second.
    """

    n_frames: float | None = 100
    step_m: float | None = None
    speed_m_s: float | None = 0.15
    time_s: float | None = None
    fps: float | None = None

    def as_kwargs(self) -> dict[str, float | None]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SimConfig:
    """Everything :func:`simulate` needs; each field has a CLI-friendly default.

    The defaults are the original cell (the papers' box, the wood table, the half
    rectangle, a D415 at 1280x720, 0.1 mm depth units); :func:`cadless.scan.randomize.
    randomize` draws every scene family. Ranges and their physical reasons:
    ``docs/simulator.md``.

    Attributes
    ----------
    workpiece : str
        A built-in or procedural part (:data:`cadless.scan.workpieces.BUILTIN_WORKPIECES`)
        or a path to a mesh file (STL, PLY, ...).
    mesh_scale : float
        Units of a mesh file to metres (0.001 for millimetres).
    part_size_m : (3,) float or None
        Bounding box of a procedural part, metres; None: its default size.
    part_seed : int
        Shape seed of the random extruded polygon.
    position_m : (2,) float or None
        Workpiece footprint centre on the table, metres, base frame. None:
        :data:`DEFAULT_POSITION_M`.
    yaw_rad : float
        Workpiece rotation about the table normal, radians.
    working_area_center_m : (2,) float or None
        Where the cameras look, metres, base frame. None: the workpiece position.
    sensor : str
        ``"d415"``, ``"d435"`` or ``"kinect"`` (:data:`cadless.scan.sensor.SENSORS`).
    resolution : (int, int) or None
        A mode of the sensor, e.g. (1280, 720) or (848, 480) for the D415; None: the
        sensor's first mode (D415 1280x720, D435 848x480, Kinect 640x480).
    image_scale : float
        Render at this fraction of the mode's size with scaled intrinsics (for tests and
        quick previews; noise and range limits stay those of the mode). 1 for real scans.
    views : int
        Stop-and-go views: top + ``views - 1`` (``random``: ``views`` views).
    mode : str
        ``"stop_and_go"`` (one image per view after a stop) or ``"continuous"`` (images
        along the path at the rate given by ``continuous``).
    path : str
        Scan path family, one of :data:`cadless.scan.paths.PATH_KINDS`.
    path_options : PathOptions
        Ring span and centre, second ring elevation, random-view ranges and seed.
    calibration_views : bool
        Add views that make the hand-eye and the depth scale observable (stop-and-go).
    plan_views : tuple of (4, 4) nested tuples or None
        ``path == "plan"``: the commanded flange poses of the views (a scan plan's).
    continuous : ContinuousConfig
        Eq. 1 parameters of continuous capture.
    elevation_rad, standoff_m, speed_m_s, stop_s : see :class:`ScanPathConfig`
        ``speed_m_s`` and ``stop_s`` are the stop-and-go motion.
    preset : str
        Error preset, a key of :data:`PRESETS`.
    depth_errors : DepthErrorModel or None
        Overrides the preset's depth errors (None: the preset's, with the sensor's noise
        physics).
    hand_eye_error, robot_pose_noise : PoseError or None
        Override the preset's.
    spot : PaintedSpot or None
        A painted disk on the workpiece top.
    cam2flange : (4, 4) nested tuple or None
        True hand-eye (the camera mount); None: :data:`DEFAULT_CAM2FLANGE`.
    depth_unit_m : float
        Depth image unit (the D415's "depth units" option): 0.0001 m (100 um), which a
        close-range D415 set-up uses, or 0.001 m, the SDK default and what most datasets
        store (it quantises a flat face at a constant depth by up to 0.5 mm).
    table_texture, part_texture : TextureConfig
        The table's and the workpiece's albedo pattern and finish.
    lighting : LightingConfig
        Lights, colour noise and exposure changes.
    texture_filtering : bool
        Band-limit textures to the pixel footprint (False: point samples, as the original
        cell rendered them).
    seed : int
        Seed of every random draw of the rendering (noise, errors).
    """

    workpiece: str = "box"
    mesh_scale: float = 1.0
    part_size_m: tuple[float, float, float] | None = None
    part_seed: int = 0
    position_m: tuple[float, float] | None = None
    yaw_rad: float = 0.0
    working_area_center_m: tuple[float, float] | None = None
    sensor: str = "d415"
    resolution: tuple[int, int] | None = None
    image_scale: float = 1.0
    views: int = 8
    mode: str = "stop_and_go"
    path: str = "half_rectangle"
    path_options: PathOptions = field(default_factory=PathOptions)
    calibration_views: bool = False
    plan_views: tuple[tuple[tuple[float, ...], ...], ...] | None = None
    continuous: ContinuousConfig = field(default_factory=ContinuousConfig)
    elevation_rad: float = ScanPathConfig.elevation_rad
    standoff_m: float | None = None
    speed_m_s: float = ScanPathConfig.speed_m_s
    stop_s: float = ScanPathConfig.stop_s
    preset: str = "d415"
    depth_errors: DepthErrorModel | None = None
    hand_eye_error: PoseError | None = None
    robot_pose_noise: PoseError | None = None
    spot: PaintedSpot | None = None
    cam2flange: tuple[tuple[float, ...], ...] | None = None
    depth_unit_m: float = 0.0001
    table_texture: TextureConfig = field(default_factory=TextureConfig)
    part_texture: TextureConfig = DEFAULT_PART_TEXTURE
    lighting: LightingConfig = field(default_factory=LightingConfig)
    texture_filtering: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(f"simulator preset {self.preset!r}: expected one of {', '.join(PRESETS)}")
        if self.mode not in ("stop_and_go", "continuous"):
            raise ConfigError(f"simulator mode {self.mode!r}: expected 'stop_and_go' or 'continuous'")
        if self.path not in PATH_KINDS:
            raise ConfigError(f"simulator path {self.path!r}: expected one of {', '.join(PATH_KINDS)}")
        if self.mode == "continuous" and self.path not in CONTINUOUS_KINDS:
            raise ConfigError(f"simulator path {self.path!r}: continuous sweeps follow "
                              f"{' or '.join(CONTINUOUS_KINDS)}")
        if self.mode == "continuous" and self.calibration_views:
            raise ConfigError("simulator calibration_views: only for stop-and-go paths")
        if self.path == "plan" and not self.plan_views:
            raise ConfigError("simulator path 'plan' needs plan_views (cadless simulate --plan PLAN.json)")
        for name in ("seed", "part_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ConfigError(f"simulator {name}: expected an integer >= 0, got {v!r}")
        for name in ("position_m", "working_area_center_m"):
            v = getattr(self, name)
            if v is not None and (len(v) != 2 or not all(math.isfinite(float(c)) for c in v)):
                raise ConfigError(f"simulator {name}: expected (x, y) metres, got {v!r}")
        if self.part_size_m is not None and (len(self.part_size_m) != 3 or not all(
                0.005 <= float(c) <= 1.0 for c in self.part_size_m)):
            raise ConfigError(f"simulator part_size_m: expected 3 lengths in 0.005..1 m, got {self.part_size_m!r}")
        if not math.isfinite(self.yaw_rad):
            raise ConfigError(f"simulator yaw_rad: expected a finite number, got {self.yaw_rad!r}")
        if not (1e-6 <= self.depth_unit_m <= 0.01):
            raise ConfigError(f"simulator depth_unit_m: expected 1e-6 to 0.01 m, got {self.depth_unit_m!r}")
        self.scan_path_config()  # validates the path settings
        self.sensor_mode()  # validates the sensor, resolution and image_scale
        if self.plan_views is not None:
            for i, m in enumerate(self.plan_views):
                check_transform(m, f"simulator plan_views[{i}]")

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form (nested dataclasses as objects, tuples as lists); see :meth:`from_dict`."""
        def plain(v: Any) -> Any:
            if dataclasses.is_dataclass(v):
                return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, (tuple, list, np.ndarray)):
                return [plain(x) for x in v]
            if isinstance(v, np.generic):
                return v.item()
            return v
        return plain(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimConfig:
        """Build from a plain dict (e.g. parsed YAML/JSON, or :meth:`to_json` output).

        Raises
        ------
        ConfigError
            On an unknown key or a bad value; the message lists the known keys.
        """
        if not isinstance(d, dict):
            raise ConfigError(f"simulator config: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"simulator config: unknown key(s) {', '.join(unknown)}; "
                              f"known: {', '.join(sorted(known))}")
        nested = {"continuous": ContinuousConfig, "depth_errors": DepthErrorModel, "hand_eye_error": PoseError,
                  "robot_pose_noise": PoseError, "spot": PaintedSpot, "path_options": PathOptions,
                  "table_texture": TextureConfig, "part_texture": TextureConfig, "lighting": LightingConfig}
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k in nested and isinstance(v, dict):
                try:
                    v = nested[k](**{kk: tuple(vv) if isinstance(vv, list) else vv for kk, vv in v.items()})
                except TypeError as exc:
                    raise ConfigError(f"simulator config {k}: {exc}") from None
            elif k == "cam2flange" and v is not None:
                v = tuple(tuple(float(x) for x in row) for row in v)
            elif k == "plan_views" and v is not None:
                v = tuple(tuple(tuple(float(x) for x in row) for row in m) for m in v)
            elif isinstance(v, list):
                v = tuple(v)
            kw[k] = v
        return cls(**kw)

    def resolved_errors(self) -> Preset:
        """The preset with this config's overrides applied (depth noise from the sensor's physics)."""
        p = PRESETS[self.preset]
        depth = get_sensor(self.sensor).noise(p.depth_errors) if self.depth_errors is None else self.depth_errors
        return Preset(depth,
                      p.hand_eye_error if self.hand_eye_error is None else self.hand_eye_error,
                      p.robot_pose_noise if self.robot_pose_noise is None else self.robot_pose_noise,
                      p.description)

    def scan_path_config(self) -> ScanPathConfig:
        """The :class:`ScanPathConfig` these settings describe."""
        return ScanPathConfig(n_views=self.views, elevation_rad=self.elevation_rad,
                              standoff_m=self.standoff_m, speed_m_s=self.speed_m_s, stop_s=self.stop_s)

    def view_request(self) -> ViewRequest:
        """What the path planner is asked for (:func:`cadless.scan.paths.plan_views`)."""
        return ViewRequest(self.path, self.mode, self.scan_path_config(), self.path_options, self.calibration_views,
                           self.continuous.as_kwargs() if self.mode == "continuous" else None)

    def sensor_mode(self) -> SensorMode:
        """The sensor mode images are rendered in (scaled when ``image_scale != 1``)."""
        mode = get_mode(self.resolution, self.sensor)
        return mode if self.image_scale == 1.0 else mode.scaled(self.image_scale)


# ---------------------------------------------------------------------------------- scene


def _table_mesh() -> tuple[np.ndarray, np.ndarray]:
    slab = box((TABLE_SIZE_M[0], TABLE_SIZE_M[1], TABLE_THICKNESS_M))
    v = slab.vertices + np.array([TABLE_CENTER_M[0], TABLE_CENTER_M[1], -TABLE_THICKNESS_M])
    return v, slab.triangles


def _floor_mesh() -> tuple[np.ndarray, np.ndarray]:
    s = 3.0
    v = np.array([[-s, -s, FLOOR_Z_M], [s, -s, FLOOR_Z_M], [s, s, FLOOR_Z_M], [-s, s, FLOOR_Z_M]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _grey(albedo: Albedo, mean_from: Sequence[float], to: Sequence[float]) -> Albedo:
    """The pattern of ``albedo`` in the grey of ``to`` (the original cell's floor)."""
    norm, target = np.float32(np.mean(mean_from)), np.asarray(to, dtype=np.float32)

    def grey(u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        a = albedo(u, v) if footprint_m is None else albedo(u, v, footprint_m)
        return a.mean(axis=1, keepdims=True) / norm * target
    return grey


def _spot_overlay(spot: PaintedSpot, workpiece2base: np.ndarray) -> Any:
    b2w = invert_transform(workpiece2base).astype(np.float32)
    rgb = np.asarray(spot.rgb, dtype=np.float32) / 255.0

    def overlay(points_base: np.ndarray, normals_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p_wp = _rotate(points_base, b2w[:3, :3]) + b2w[:3, 3]
        n_wp = _rotate(normals_base, b2w[:3, :3])
        return spot.contains(p_wp, n_wp), rgb
    return overlay


def cell_scene(workpiece: Workpiece, workpiece2base: np.ndarray, spot: PaintedSpot | None = None,
               table_texture: TextureConfig = TextureConfig(), part_texture: TextureConfig = DEFAULT_PART_TEXTURE,
               lighting: LightingConfig = LightingConfig(), filter_textures: bool = False) -> RenderScene:
    """The cell as a ray-casting scene: table, floor and the workpiece (surface names
    ``"table"``, ``"floor"``, ``"workpiece"``).

    The table's texture is laid out in the table plane from its corner; the floor repeats
    the table's pattern 4x coarser in grey when the table is wood (else its own wood in
    grey); the workpiece's texture is projected along the workpiece frame's axes.
    """
    corner = make_transform(None, (TABLE_CENTER_M[0] - TABLE_SIZE_M[0] / 2, TABLE_CENTER_M[1] - TABLE_SIZE_M[1] / 2,
                                   0.0))
    wood = dataclasses.replace(table_texture, kind="wood") if table_texture.kind == "wood" else \
        TextureConfig(albedo=TABLE_ALBEDO)
    if table_texture.kind == "wood":
        table_albedo = wood_texture(table_texture, TABLE_SIZE_M, TEXEL_M, tile=False)
    else:
        table_albedo = make_texture(table_texture)
    floor_albedo = _grey(wood_texture(wood, TABLE_SIZE_M, TEXEL_M, scale=4.0, tile=True), wood.albedo, FLOOR_ALBEDO)
    wv = workpiece.vertices_in(workpiece2base)
    surfaces = [
        Surface(_GEOM_TABLE, *_table_mesh(), table_albedo, corner, "planar",
                table_texture.specular, table_texture.shininess),
        Surface(_GEOM_FLOOR, *_floor_mesh(), floor_albedo, corner, "planar"),
        Surface(_GEOM_WORKPIECE, wv, workpiece.triangles, make_texture(part_texture), workpiece2base, "triplanar",
                part_texture.specular, part_texture.shininess,
                None if spot is None else _spot_overlay(spot, workpiece2base)),
    ]
    return RenderScene(surfaces, lighting, filter_textures)


def _Scene(workpiece: Workpiece, workpiece2base: np.ndarray, spot: PaintedSpot | None) -> RenderScene:
    """The default cell (as before the scene families), for tests: see :func:`cell_scene`."""
    return cell_scene(workpiece, workpiece2base, spot)


# ---------------------------------------------------------------------------------- errors


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def hand_eye_error_transform(err: PoseError, rng: np.random.Generator) -> np.ndarray:
    """Error ``E`` with ``cam2flange_reported = cam2flange_true @ E``: exact size, random direction.

    Returns
    -------
    (4, 4) float64
        Translation of length ``err.translation_m``, rotation of angle ``err.rotation_deg``.
    """
    t = _random_unit(rng) * err.translation_m
    w = _random_unit(rng) * math.radians(err.rotation_deg)
    return make_transform(rotvec_to_matrix(w), t)


def robot_noise_transforms(err: PoseError, n: int, rng: np.random.Generator) -> np.ndarray:
    """Per-frame noise ``N_k`` with ``flange2base_reported = flange2base_true @ N_k``.

    Isotropic Gaussian translation and rotation vector, per-axis std ``x / sqrt(3)`` so
    that the RMS length is ``translation_m`` and the RMS angle ``rotation_deg``.

    Returns
    -------
    (n, 4, 4) float64
    """
    t = rng.standard_normal((n, 3)) * (err.translation_m / math.sqrt(3.0))
    w = rng.standard_normal((n, 3)) * (math.radians(err.rotation_deg) / math.sqrt(3.0))
    return np.array([make_transform(rotvec_to_matrix(w[k]), t[k]) for k in range(n)])


# ---------------------------------------------------------------------------------- main


def _rng_streams(rng: np.random.Generator | int | None, seed: int) -> tuple[int, list[np.random.Generator]]:
    """Seed and the independent streams: hand-eye error, robot noise, depth noise, colour."""
    if isinstance(rng, np.random.Generator):
        return seed, rng.spawn(4)
    s = seed if rng is None else int(rng)
    return s, [np.random.default_rng(c) for c in np.random.SeedSequence(s).spawn(4)]


def _progress_bar(progress: Any, total: int) -> tuple[Any, Callable[[int], None]]:
    from tqdm import tqdm  # start-up: tqdm only for a progress bar

    if callable(progress):
        return None, lambda k: progress(k, total)
    disable = (not sys.stderr.isatty()) if progress is None else (not progress)
    bar = tqdm(total=total, desc="simulate", unit="frame", disable=disable)
    return bar, lambda k: bar.update(1)


def _mat(m: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(m)]


@dataclass(frozen=True, eq=False)
class PreparedScan:
    """Everything of a simulated scan but its images: the scene, the poses, the errors.

    Attributes
    ----------
    cfg : SimConfig
    seed : int
    errors : Preset
        The resolved errors.
    mode : SensorMode
    workpiece : Workpiece
    workpiece2base : (4, 4) float64
    cam2flange_true, cam2flange_reported, hand_eye_err : (4, 4) float64
        ``cam2flange_reported = cam2flange_true @ hand_eye_err``.
    views : PlannedViews
        Commanded poses, joints, times, acquisition.
    flange2base_true, flange2base_reported, cam2base_true : (N, 4, 4) float64
    spot : dict or None
        Base-frame description of the painted spot.
    depth_rng, colour_rng : numpy.random.Generator
        The streams left for rendering.
    """

    cfg: SimConfig
    seed: int
    errors: Preset
    mode: SensorMode
    workpiece: Workpiece
    workpiece2base: np.ndarray
    cam2flange_true: np.ndarray
    cam2flange_reported: np.ndarray
    hand_eye_err: np.ndarray
    views: PlannedViews
    flange2base_true: np.ndarray
    flange2base_reported: np.ndarray
    cam2base_true: np.ndarray
    spot: dict[str, Any] | None
    depth_rng: np.random.Generator
    colour_rng: np.random.Generator


def prepare_scan(cfg: SimConfig, rng: np.random.Generator | int | None = None) -> PreparedScan:
    """Place the part, draw the calibration errors and plan every view (no rendering).

    Raises
    ------
    ConfigError, InputError, UnreachableError
        As :func:`simulate`.
    """
    seed, (g_hand_eye, g_robot, g_depth, g_colour) = _rng_streams(rng, int(cfg.seed))
    errors = cfg.resolved_errors()
    mode = cfg.sensor_mode()
    workpiece = get_workpiece(cfg.workpiece, cfg.mesh_scale, cfg.part_size_m, cfg.part_seed)
    position = DEFAULT_POSITION_M if cfg.position_m is None else tuple(float(c) for c in cfg.position_m)
    workpiece2base = placement(position, cfg.yaw_rad)
    vertices_base = workpiece.vertices_in(workpiece2base)
    center = position if cfg.working_area_center_m is None else tuple(cfg.working_area_center_m)
    _check_on_table(vertices_base, workpiece.name)
    spot = _spot_truth(cfg.spot, workpiece, workpiece2base)

    cam2flange_true = DEFAULT_CAM2FLANGE if cfg.cam2flange is None else \
        check_transform(cfg.cam2flange, "simulator cam2flange")
    hand_eye_err = hand_eye_error_transform(errors.hand_eye_error, g_hand_eye)
    cam2flange_reported = cam2flange_true @ hand_eye_err
    plan = None if cfg.plan_views is None else np.array(cfg.plan_views, dtype=np.float64)
    views = plan_views(cfg.view_request(), center, workpiece.height_m, vertices_base[:, :2], mode.min_range_m,
                       mode.max_range_m, cam2flange_reported, plan)
    flange2base_true = views.flange2base
    noise = robot_noise_transforms(errors.robot_pose_noise, len(flange2base_true), g_robot)
    return PreparedScan(cfg, seed, errors, mode, workpiece, workpiece2base, cam2flange_true, cam2flange_reported,
                        hand_eye_err, views, flange2base_true, flange2base_true @ noise,
                        flange2base_true @ cam2flange_true, spot, g_depth, g_colour)


def render_frame(scene: RenderScene, cam2base: np.ndarray, mode: SensorMode, depth_errors: DepthErrorModel,
                 lighting: LightingConfig, depth_scale: float, depth_rng: np.random.Generator,
                 colour_rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One frame as the sensor records it: (H, W, 3) uint8 RGB and (H, W) uint16 depth units.

    Exposure gain and colour noise come from ``colour_rng`` (only when the lighting has
    them), depth errors from ``depth_rng``.
    """
    gain = 1.0 if lighting.exposure_jitter == 0 else 1.0 + lighting.exposure_jitter * float(colour_rng.uniform(-1, 1))
    noise = None if lighting.colour_noise_dn == 0 else \
        colour_rng.standard_normal((mode.height, mode.width, 3), dtype=np.float32) * np.float32(lighting.colour_noise_dn)
    r = scene.render(cam2base, mode, gain=gain, colour_noise=noise)
    depth_m = apply_depth_errors(r["depth_m"], r["normals_cam"], r["color"], depth_errors, depth_rng, mode=mode)
    return r["color"], depth_to_uint16(depth_m, mode, depth_scale)


def simulate(out_dir: str | os.PathLike, cfg: SimConfig = SimConfig(),
             rng: np.random.Generator | int | None = None,
             progress: bool | Callable[[int, int], None] | None = None) -> Path:
    """Simulate a scan of the cell and write it as a scan folder with ground truth.

    Parameters
    ----------
    out_dir : path
        The scan folder to create (written atomically; replaced if it exists).
    cfg : SimConfig
    rng : numpy.random.Generator or int or None
        Randomness; None uses ``cfg.seed``, an int is used as the seed (and recorded).
    progress : bool or callable or None
        None: a tqdm bar on stderr when stderr is a terminal; True/False force it on/off;
        a callable is called as ``progress(frames_done, frames_total)``.

    Returns
    -------
    Path
        ``out_dir``, absolute.

    Raises
    ------
    ConfigError
        Bad settings (unknown preset or resolution, inconsistent Eq. 1 values, ...).
    InputError
        The workpiece file cannot be used.
    UnreachableError
        A view (or a point of the continuous path) cannot be reached by the UR5e; the
        message names the view and the reason.
    """
    t_start = time.perf_counter()
    p = prepare_scan(cfg, rng)
    mode, n = p.mode, len(p.views.time_s)
    intrinsics = mode.intrinsics(1.0 / cfg.depth_unit_m)
    scene = cell_scene(p.workpiece, p.workpiece2base, cfg.spot, cfg.table_texture, cfg.part_texture, cfg.lighting,
                       cfg.texture_filtering)
    log.info("simulating %d frames (%s, %s, %s, %dx%d, preset %s, seed %d) of %r at (%.3f, %.3f) m", n, cfg.mode,
             cfg.path, cfg.sensor, mode.width, mode.height, cfg.preset, p.seed, p.workpiece.name,
             *p.workpiece2base[:2, 3])
    bar, tick = _progress_bar(progress, n)
    t_render = 0.0
    try:
        with ScanWriter(out_dir, intrinsics, p.cam2flange_reported, robot_model="UR5e") as writer:
            for k in range(n):
                t0 = time.perf_counter()
                color, depth = render_frame(scene, p.cam2base_true[k], mode, p.errors.depth_errors, cfg.lighting,
                                            intrinsics.depth_scale, p.depth_rng, p.colour_rng)
                t_render += time.perf_counter() - t0
                writer.add_frame(color, depth, time_s=float(p.views.time_s[k]), flange2base=p.flange2base_reported[k])
                tick(k + 1)
            families = scene_families(cfg)
            writer.meta["acquisition"] = p.views.acquisition
            writer.meta["simulator"] = {"preset": cfg.preset, "seed": p.seed, "workpiece": p.workpiece.name,
                                        "image_scale": cfg.image_scale, "sensor": cfg.sensor, "families": families,
                                        "config": cfg.to_json()}
            truth = _truth_doc(p, intrinsics, families)
            writer.truth_path("truth.json").write_text(json.dumps(truth, indent=1))
            write_stl(writer.truth_path("workpiece.stl"), p.workpiece.vertices_in(p.workpiece2base),
                      p.workpiece.triangles)
    finally:
        if bar is not None:
            bar.close()
    out = Path(out_dir).absolute()
    log.info("wrote %s: %d frames in %.2f s (rendering + errors %.2f s)", out, n, time.perf_counter() - t_start,
             t_render)
    return out


def _check_on_table(vertices_base: np.ndarray, name: str) -> None:
    lo = np.array(TABLE_CENTER_M) - np.array(TABLE_SIZE_M) / 2
    hi = np.array(TABLE_CENTER_M) + np.array(TABLE_SIZE_M) / 2
    xy = vertices_base[:, :2]
    if np.any(xy < lo) or np.any(xy > hi):
        raise ConfigError(f"workpiece {name!r} does not fit on the table (x {lo[0]:.2f}..{hi[0]:.2f} m, "
                          f"y {lo[1]:.2f}..{hi[1]:.2f} m) at this position")
    if np.any(np.hypot(xy[:, 0], xy[:, 1]) < 0.1):
        raise ConfigError(f"workpiece {name!r} overlaps the robot base (within 0.1 m of the origin)")


def write_stl(path: Path, vertices_base: np.ndarray, triangles: np.ndarray) -> None:
    """Write a triangle mesh (base frame, metres) as binary STL with normals."""
    import open3d as o3d  # start-up: Open3D on first use

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices_base),
                                     o3d.utility.Vector3iVector(triangles.astype(np.int32)))
    mesh.compute_triangle_normals()
    mesh.compute_vertex_normals()
    if not o3d.io.write_triangle_mesh(str(path), mesh):
        raise OSError(f"{path}: could not write the workpiece mesh")


def _spot_truth(spot_cfg: PaintedSpot | None, workpiece: Workpiece, workpiece2base: np.ndarray
                ) -> dict[str, Any] | None:
    """Base-frame description of the painted spot; raises if it misses the workpiece."""
    if spot_cfg is None:
        return None
    cxy = spot_cfg.center_xy_m
    z = top_height_at(workpiece, cxy)
    if z is None:
        raise ConfigError(f"painted spot centre {tuple(cxy)} m (workpiece frame) is outside the "
                          f"footprint of {workpiece.name!r}")
    center_base = workpiece2base[:3, :3] @ np.array([cxy[0], cxy[1], z]) + workpiece2base[:3, 3]
    return {"center_m": [float(c) for c in center_base], "radius_m": float(spot_cfg.radius_m),
            "rgb": [int(c) for c in spot_cfg.rgb]}


def _truth_doc(p: PreparedScan, intrinsics: Any, families: dict[str, str]) -> dict[str, Any]:
    cfg, mode, errors, v = p.cfg, p.mode, p.errors, p.views
    robot_noise = errors.robot_pose_noise
    return {
        "format": "cadless-truth",
        "version": 1,
        "scene": "cell",
        "preset": cfg.preset,
        "seed": int(p.seed),
        "families": families,
        "config": cfg.to_json(),
        "workpiece": {"name": p.workpiece.name, "stl": "workpiece.stl", "workpiece2base": _mat(p.workpiece2base),
                      "size_m": [float(s) for s in p.workpiece.size_m], "spot": p.spot},
        "table": {"height_m": 0.0, "normal": [0.0, 0.0, 1.0], "size_m": list(TABLE_SIZE_M),
                  "center_m": list(TABLE_CENTER_M), "floor_height_m": FLOOR_Z_M},
        "camera": {"width": intrinsics.width, "height": intrinsics.height, "fx": intrinsics.fx,
                   "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy,
                   "depth_scale": intrinsics.depth_scale, "min_range_m": mode.min_range_m,
                   "max_range_m": mode.max_range_m, "depth_focal_px": mode.depth_focal_px,
                   "model": mode.model, "sensor": cfg.sensor,
                   "baseline_m": errors.depth_errors.baseline_m},
        "cam2flange_true": _mat(p.cam2flange_true),
        "cam2flange_reported": _mat(p.cam2flange_reported),
        "hand_eye_error": {"translation_m": [float(c) for c in p.hand_eye_err[:3, 3]],
                           "rotation_rad": [float(c) for c in matrix_to_rotvec(p.hand_eye_err[:3, :3])],
                           "convention": "cam2flange_reported = cam2flange_true @ error"},
        "errors": {**errors.depth_errors.to_json(),
                   "robot_pose_noise": {"translation_m": robot_noise.translation_m,
                                        "rotation_rad": math.radians(robot_noise.rotation_deg),
                                        "convention": "flange2base_reported = flange2base_true @ noise, "
                                                      "isotropic Gaussian, these are RMS sizes"}},
        "aim_m": None if v.aim_base is None else [float(c) for c in v.aim_base],
        "frames": [{"cam2base": _mat(p.cam2base_true[k]), "flange2base_true": _mat(p.flange2base_true[k]),
                    "flange2base_reported": _mat(p.flange2base_reported[k]),
                    "joints_rad": [float(q) for q in v.joints_rad[k]], "time_s": float(v.time_s[k]),
                    "label": v.labels[k]}
                   for k in range(len(v.time_s))],
    }


# ---------------------------------------------------------------------------------- families

#: Calibration error levels: (low, high) of the hand-eye translation (m) and rotation
#: (deg), the |depth scale bias| and the robot pose noise RMS (m, deg). ``mild`` brackets
#: the ``d415`` preset, ``harsh`` the ``harsh`` preset. Why these sizes: a careful
#: ChArUco hand-eye calibration leaves ~0.2-1 mm / 0.05-0.2 deg; a D400's depth scale is
#: off by 0.1-0.5 % after self-calibration (Intel quotes <= 2 % absolute error at 2 m);
#: a UR5e repeats to +-0.03 mm, and its reported flange pose wanders by ~0.1 mm /
#: 0.01 deg between stops (encoder resolution, deflection).
ERROR_LEVELS: dict[str, dict[str, tuple[float, float]]] = {
    "none": {"hand_eye_m": (0.0, 0.0), "hand_eye_deg": (0.0, 0.0), "scale": (0.0, 0.0),
             "robot_m": (0.0, 0.0), "robot_deg": (0.0, 0.0)},
    "mild": {"hand_eye_m": (0.0001, 0.0003), "hand_eye_deg": (0.02, 0.05), "scale": (0.0003, 0.001),
             "robot_m": (0.00005, 0.0001), "robot_deg": (0.005, 0.01)},
    "moderate": {"hand_eye_m": (0.0003, 0.0006), "hand_eye_deg": (0.05, 0.1), "scale": (0.001, 0.002),
                 "robot_m": (0.0001, 0.0001), "robot_deg": (0.01, 0.01)},
    "harsh": {"hand_eye_m": (0.0006, 0.001), "hand_eye_deg": (0.1, 0.2), "scale": (0.002, 0.004),
              "robot_m": (0.0001, 0.0002), "robot_deg": (0.01, 0.02)},
}


def error_level(hand_eye: PoseError, scale_bias: float) -> str:
    """The smallest level of :data:`ERROR_LEVELS` whose upper bounds hold these errors."""
    for name, r in ERROR_LEVELS.items():
        if (hand_eye.translation_m <= r["hand_eye_m"][1] + 1e-12 and hand_eye.rotation_deg <= r["hand_eye_deg"][1]
                + 1e-9 and abs(scale_bias) <= r["scale"][1] + 1e-12):
            return name
    return "beyond harsh"


def mount_kind(cam2flange: np.ndarray) -> str:
    """``along`` (optical axis within 10 deg of the flange axis), ``tilted`` (10-60 deg) or ``sideways``."""
    angle = math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(cam2flange)[2, 2])))))
    return "along" if angle < 10 else "tilted" if angle <= 60 else "sideways"


def scene_families(cfg: SimConfig) -> dict[str, str]:
    """The value of every scene family of ``cfg``, as short labels (the benchmark's rows)."""
    errors = cfg.resolved_errors()
    tex = cfg.table_texture
    native = get_mode(cfg.resolution, cfg.sensor)
    periodic = tex.kind in ("checker", "stripes")
    c2f = DEFAULT_CAM2FLANGE if cfg.cam2flange is None else np.asarray(cfg.cam2flange)
    standoff = cfg.standoff_m
    return {
        "part": cfg.workpiece if cfg.workpiece in BUILTIN_WORKPIECES else "mesh file",
        "texture": tex.kind + (("-sharp" if tex.sharp else "-smooth") if periodic else ""),
        "part_texture": cfg.part_texture.kind,
        "lighting": "lens+room" if cfg.lighting.room_diffuse > 0 and cfg.lighting.room_light_base_m else "lens",
        "depth_unit": f"{cfg.depth_unit_m * 1e3:g} mm",
        "path": cfg.path + ("+calibration" if cfg.calibration_views else ""),
        "capture": "sweep" if cfg.mode == "continuous" else "stop-and-go",
        "sensor": f"{cfg.sensor} {native.width}x{native.height}",
        "standoff": "auto" if standoff is None else ("< 0.45 m" if standoff < 0.45 else "0.45-0.6 m" if standoff < 0.6
                                                     else "0.6-0.75 m" if standoff < 0.75 else ">= 0.75 m"),
        "mount": mount_kind(c2f),
        "errors": error_level(errors.hand_eye_error, errors.depth_errors.depth_scale_bias),
    }
