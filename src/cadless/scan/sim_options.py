"""``cadless simulate`` options (millimetres, degrees) to a :class:`SimConfig`.

This is the one place the simulator's CLI units are converted. Without ``randomize`` the
options change the default cell (the papers' one); with ``randomize = SEED`` every family
is drawn (:func:`cadless.scan.randomize.randomize`) and the family options given *pin*
their family (``--texture checker`` keeps a checker table but draws its period), while
the exact options (``--position-mm``, ``--yaw-deg``, ``--spot``, ``--image-scale``,
``--plan``, the Eq. 1 values) override the drawn values.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import ConfigError
from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.scan.plan import read_scan_plan
from cadless.scan.randomize import randomize
from cadless.scan.sensor import get_sensor
from cadless.scan.simulate import (
    DEFAULT_CAM2FLANGE,
    PRESETS,
    WORKPIECE_ALBEDO,
    ContinuousConfig,
    PaintedSpot,
    PoseError,
    SimConfig,
)
from cadless.scan.textures import LightingConfig, TextureConfig
from cadless.geometry import rotation_angle_rad

#: The mounts ``--mount`` names without ``--randomize`` (with it, they are drawn):
#: ``along`` the original cell's, ``tilted`` 30 deg toward the flange's +y, ``sideways``
#: looking along the flange's +y, 50 mm beside and 60 mm in front of the flange face.
_TILT = rotvec_to_matrix([-math.radians(30.0), 0.0, 0.0]) @ DEFAULT_CAM2FLANGE[:3, :3]
_SIDE = rotvec_to_matrix([-math.radians(90.0), 0.0, 0.0]) @ DEFAULT_CAM2FLANGE[:3, :3]
MOUNT_PRESETS: dict[str, np.ndarray] = {
    "along": DEFAULT_CAM2FLANGE,
    "tilted": make_transform(_TILT, (0.0, -0.07, 0.04)),
    "sideways": make_transform(_SIDE, np.array([0.0, 0.0, 0.06]) - 0.05 * _SIDE[:, 1]),
}
#: ``--errors LEVEL`` without ``--randomize``: hand-eye (m, deg), depth scale bias, robot
#: noise (m, deg). ``mild`` is the ``d415`` preset's, ``harsh`` the ``harsh`` preset's.
ERROR_NOMINAL: dict[str, tuple[float, float, float, float, float]] = {
    "none": (0.0, 0.0, 0.0, 0.0, 0.0),
    "mild": (0.0003, 0.05, 0.001, 0.0001, 0.01),
    "moderate": (0.0005, 0.1, 0.002, 0.0001, 0.01),
    "harsh": (0.0008, 0.15, 0.003, 0.0001, 0.01),
}
#: ``--lighting lens+room`` without ``--randomize``: a ceiling lamp 2 m above the table.
ROOM_LIGHT = LightingConfig(room_light_base_m=(0.3, -0.3, 2.0), room_diffuse=0.4)


@dataclass(frozen=True)
class SimOptions:
    """The options of ``cadless simulate`` (None: not given). Units as on the command line.

    ``seed`` seeds the rendering noise and errors (default 0; with ``randomize``, the
    randomize seed); ``randomize`` draws every family from its seed.
    """

    workpiece: str | None = None
    preset: str | None = None
    views: int | None = None
    continuous: bool = False
    frames: int | None = None
    step_mm: float | None = None
    speed_mm_s: float | None = None
    duration_s: float | None = None
    fps: float | None = None
    resolution: str | tuple[int, int] | None = None
    position_mm: Sequence[float] | None = None
    yaw_deg: float | None = None
    spot: bool = False
    mesh_unit: str = "m"
    seed: int | None = None
    sensor: str | None = None
    depth_unit_mm: float | None = None
    texture: str | None = None
    texture_period_mm: float | None = None
    part_texture: str | None = None
    lighting: str | None = None
    path: str | None = None
    plan: str | None = None
    calibration_views: bool = False
    mount: str | None = None
    errors: str | None = None
    standoff_mm: float | None = None
    image_scale: float | None = None
    randomize: int | None = None


def _resolution(value: str | tuple[int, int] | None) -> tuple[int, int] | None:
    if value is None or not isinstance(value, str):
        return None if value is None else (int(value[0]), int(value[1]))
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise ConfigError(f"resolution {value!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    return w, h


def _continuous(o: SimOptions) -> ContinuousConfig | None:
    """Eq. 1 values, or None for stop-and-go; raises on contradictory options."""
    cont_given = any(v is not None for v in (o.frames, o.step_mm, o.duration_s, o.fps))
    if not (o.continuous or cont_given):
        return None
    if not o.continuous:
        raise ConfigError("--frames/--step-mm/--duration-s/--fps describe continuous capture; add --continuous")
    if o.views is not None:
        raise ConfigError("--views is for stop-and-go capture; continuous capture takes --frames or --step-mm")
    given = {"n_frames": None if o.frames is None else float(o.frames),
             "step_m": None if o.step_mm is None else o.step_mm * 1e-3,
             "speed_m_s": None if o.speed_mm_s is None else o.speed_mm_s * 1e-3,
             "time_s": o.duration_s, "fps": o.fps}
    if given["n_frames"] is None and given["step_m"] is None:
        given["n_frames"] = 100.0
    if given["speed_m_s"] is None and given["time_s"] is None and given["fps"] is None:
        given["speed_m_s"] = ContinuousConfig.speed_m_s
    return ContinuousConfig(**given)


#: A plan's ``cam2flange`` this close to a preset mount is a calibration of that mount
#: (metres, radians): hand-eye errors are millimetres, different mounts centimetres.
CALIBRATION_OF_MOUNT_M = 0.01
CALIBRATION_OF_MOUNT_RAD = math.radians(3.0)


def _true_mount(plan_cam2flange: np.ndarray) -> np.ndarray:
    """The simulated camera mount behind a plan's ``cam2flange``.

    A plan carries the hand-eye *calibration* the robot is commanded with (a rescan plan:
    the scan's reported ``cam2flange``). Near a preset mount it is a calibration of that
    mount, which stays the true one (the seed's hand-eye error applies again, so a rescan
    of a simulated scan has the same calibration); otherwise it is taken as the mount.
    """
    c = np.asarray(plan_cam2flange, dtype=np.float64)
    for mount in MOUNT_PRESETS.values():
        if (np.linalg.norm(mount[:3, 3] - c[:3, 3]) <= CALIBRATION_OF_MOUNT_M
                and rotation_angle_rad(mount[:3, :3], c[:3, :3]) <= CALIBRATION_OF_MOUNT_RAD):
            return mount
    return c


def _exact(o: SimOptions) -> dict[str, Any]:
    """Fields set exactly by the options, random or not."""
    scales = {"m": 1.0, "mm": 0.001, "cm": 0.01, "in": 0.0254}
    if o.mesh_unit not in scales:
        raise ConfigError(f"mesh unit {o.mesh_unit!r}: expected one of {', '.join(scales)}")
    kw: dict[str, Any] = {"mesh_scale": scales[o.mesh_unit], "seed": int(o.seed or 0)}
    if o.position_mm is not None:
        kw["position_m"] = (float(o.position_mm[0]) * 1e-3, float(o.position_mm[1]) * 1e-3)
    if o.yaw_deg is not None:
        kw["yaw_rad"] = math.radians(float(o.yaw_deg))
    if o.spot:
        kw["spot"] = PaintedSpot()
    if o.image_scale is not None:
        kw["image_scale"] = float(o.image_scale)
    if o.plan is not None:
        if o.path not in (None, "plan"):
            raise ConfigError(f"--plan gives the views; it cannot be combined with --path {o.path}")
        plan = read_scan_plan(o.plan)
        kw["path"] = "plan"
        kw["plan_views"] = tuple(tuple(tuple(float(x) for x in row) for row in v.flange2base) for v in plan.views)
        if plan.cam2flange is not None and o.mount is None:
            kw["cam2flange"] = tuple(tuple(float(x) for x in row) for row in _true_mount(plan.cam2flange))
    cont = _continuous(o)
    if cont is not None:
        kw["mode"], kw["continuous"] = "continuous", cont
    elif o.speed_mm_s is not None:
        kw["speed_m_s"] = o.speed_mm_s * 1e-3
    return kw


def _pins(o: SimOptions) -> dict[str, Any]:
    """Family values the options fix (for ``--randomize``)."""
    pins: dict[str, Any] = {}
    for name, value in (("sensor", o.sensor), ("resolution", _resolution(o.resolution)),
                        ("workpiece", o.workpiece), ("texture", o.texture), ("part_texture", o.part_texture),
                        ("lighting", o.lighting), ("path", o.path if o.plan is None else None),
                        ("mount", o.mount), ("errors", o.errors), ("views", o.views)):
        if value is not None:
            pins[name] = value
    if o.depth_unit_mm is not None:
        pins["depth_unit_m"] = float(o.depth_unit_mm) * 1e-3
    if o.standoff_mm is not None:
        pins["standoff_m"] = float(o.standoff_mm) * 1e-3
    if o.calibration_views:
        pins["calibration_views"] = True
    if o.continuous:
        pins["capture"] = "continuous"
    return pins


def _fixed(o: SimOptions) -> dict[str, Any]:
    """Without ``--randomize``: the default cell with the family options applied."""
    kw: dict[str, Any] = {"workpiece": o.workpiece or "box", "preset": o.preset or "d415"}
    if o.sensor is not None:
        kw["sensor"] = o.sensor
    if o.resolution is not None:
        kw["resolution"] = _resolution(o.resolution)
    if o.depth_unit_mm is not None:
        kw["depth_unit_m"] = float(o.depth_unit_mm) * 1e-3
    period = None if o.texture_period_mm is None else float(o.texture_period_mm) * 1e-3
    if o.texture is not None and o.texture != "wood":
        kw["table_texture"] = TextureConfig(kind=o.texture, albedo=(0.5, 0.45, 0.38), period_m=period or 0.03)
    if o.part_texture is not None:
        kw["part_texture"] = TextureConfig(kind=o.part_texture, albedo=WORKPIECE_ALBEDO, period_m=period or 0.03)
    if o.texture is not None or o.part_texture is not None:
        kw["texture_filtering"] = True
    if o.lighting == "lens+room":
        kw["lighting"] = ROOM_LIGHT
    elif o.lighting not in (None, "lens"):
        raise ConfigError(f"--lighting {o.lighting!r}: expected lens or lens+room")
    if o.path is not None:
        kw["path"] = o.path
    if o.calibration_views:
        kw["calibration_views"] = True
    if o.mount is not None:
        if o.mount not in MOUNT_PRESETS:
            raise ConfigError(f"--mount {o.mount!r}: expected one of {', '.join(MOUNT_PRESETS)}")
        kw["cam2flange"] = tuple(tuple(float(x) for x in row) for row in MOUNT_PRESETS[o.mount])
    if o.errors is not None:
        if o.errors not in ERROR_NOMINAL:
            raise ConfigError(f"--errors {o.errors!r}: expected one of {', '.join(ERROR_NOMINAL)}")
        he_m, he_deg, bias, rn_m, rn_deg = ERROR_NOMINAL[o.errors]
        kw["hand_eye_error"], kw["robot_pose_noise"] = PoseError(he_m, he_deg), PoseError(rn_m, rn_deg)
        kw["depth_errors"] = dataclasses.replace(PRESETS[o.preset or "d415"].depth_errors, depth_scale_bias=bias)
    if o.standoff_mm is not None:
        kw["standoff_m"] = float(o.standoff_mm) * 1e-3
    if _continuous(o) is None:
        kw["views"] = 8 if o.views is None else int(o.views)
    return kw


def sim_config_from_options(opts: SimOptions | None = None, **kwargs: Any) -> SimConfig:
    """Build a :class:`SimConfig` from user-facing options (millimetres, degrees).

    Give a :class:`SimOptions` or its fields as keywords. For continuous capture, any two
    of ``frames``/``step_mm`` and ``speed_mm_s``/``duration_s``/``fps`` fix the rest by
    the papers' Eq. 1 (defaults: 100 frames at 150 mm/s).

    Raises
    ------
    ConfigError
        For an unknown value, options that contradict each other, or (``randomize``) no
        reachable scene for the seed and pins.
    InputError
        For an unreadable or invalid ``plan`` file.
    """
    o = dataclasses.replace(opts or SimOptions(), **kwargs)
    if o.randomize is None:
        kw = _fixed(o)
        kw.update(_exact(o))
        if kw.get("depth_errors") is not None and kw.get("sensor", "d415") != "d415":
            kw["depth_errors"] = get_sensor(kw["sensor"]).noise(kw["depth_errors"])
        return SimConfig(**kw)
    if o.preset is not None:
        raise ConfigError("--preset fixes every error; with --randomize use --errors none|mild|moderate|harsh")
    exact = _exact(o)
    exact["seed"] = int(o.randomize if o.seed is None else o.seed)
    if o.texture_period_mm is not None:
        raise ConfigError("--texture-period-mm is for a fixed texture; with --randomize the period is drawn")
    return randomize(int(o.randomize), _pins(o), exact)
