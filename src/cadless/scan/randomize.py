"""``cadless simulate --randomize SEED``: draw every scene family of the cell from a seed.

:func:`randomize` returns a :class:`~cadless.scan.simulate.SimConfig` whose scene the UR5e
can scan (every view reachable); a draw that is not is replaced by the next one of the
same seed, so the result is a function of the seed (and the pins) alone. Families can be
*pinned* (a value chosen by the caller, e.g. ``{"texture": "checker"}``), in which case
the family's own parameters (the checker's period, contrast, ...) are still drawn; exact
field overrides are applied last.

Families, their values and the ranges drawn (the physical reasons: ``docs/simulator.md``):

==================  ==================================================================
``sensor``          d415 (45 %), d435 (30 %), kinect (25 %); a mode of the sensor
``depth_unit_m``    0.001 or 0.0001 (the Kinect stores 1 mm only)
``workpiece``       any built-in or procedural part (uniform); procedural sizes 60-200 mm
                    across, 20-150 mm high
placement           0.38-0.58 m from the robot base, within +-35 deg of straight ahead,
                    any yaw
``texture``         table: none, low_contrast, checker, stripes, wood, speckle (uniform)
``part_texture``    the same kinds on the part, a light metal colour, specular 0-0.3
``lighting``        lens (50 %) or lens+room: ambient 0.15-0.45, lens light 0.5-0.9 up to
                    6 cm from the lens, a ceiling lamp 0.2-0.6 at 1.5-2.5 m up, scaled by
                    an auto exposure to 85-115 % of full scale; colour noise 0.5-1.5x the
                    sensor's; exposure jitter 0-5 % per frame
``path``            half_rectangle, ring, two_rings, random (uniform)
``capture``         continuous sweep (40 % of half_rectangle and ring paths, 5-25 mm per
                    frame at 50-250 mm/s) or stop-and-go (5-12 views)
``calibration_views``  30 % of the stop-and-go paths
elevation           45-70 deg; ring span 150-250 deg centred within +-30 deg of the near
                    side; second ring 15-25 deg above or below (30-82 deg)
``standoff_m``      sensor min range + 0.02 m up to the smaller of its max range and 0.8 m
                    (farther is out of the UR5e's reach over a table part)
``mount``           along (50 %), tilted 15-45 deg (30 %), sideways 75-90 deg (20 %);
                    any roll; the camera 20-120 mm from the flange centre, in front of it,
                    its housing at least 20 mm behind the default TCP (100 mm) along the tool
``errors``          none (15 %), mild (35 %), moderate (25 %), harsh (25 %): hand-eye,
                    depth scale (random sign) and robot pose noise within the level's ranges
                    (:data:`cadless.scan.simulate.ERROR_LEVELS`)
==================  ==================================================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from cadless.errors import ConfigError, UnreachableError
from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.jobspec import ToolSpec
from cadless.robot.mount import workable_mount
from cadless.scan.paths import CONTINUOUS_KINDS, PathOptions
from cadless.scan.sensor import SENSORS, get_sensor
from cadless.scan.simulate import (
    ERROR_LEVELS,
    PRESETS,
    ContinuousConfig,
    PoseError,
    SimConfig,
    prepare_scan,
)
from cadless.scan.textures import TEXTURE_KINDS, LightingConfig, TextureConfig
from cadless.scan.workpieces import BUILTIN_WORKPIECES, PROCEDURAL_SIZE_RANGE_M

#: Families that can be pinned, and the values each takes (None: any value of its type).
FAMILIES: dict[str, tuple[Any, ...] | None] = {
    "sensor": tuple(SENSORS),
    "resolution": None,
    "depth_unit_m": (0.001, 0.0001),
    "workpiece": None,
    "texture": TEXTURE_KINDS,
    "part_texture": TEXTURE_KINDS,
    "lighting": ("lens", "lens+room"),
    "path": ("half_rectangle", "ring", "two_rings", "random"),
    "capture": ("stop_and_go", "continuous"),
    "calibration_views": (False, True),
    "views": None,
    "step_m": None,
    "standoff_m": None,
    "mount": ("along", "tilted", "sideways"),
    "errors": tuple(ERROR_LEVELS),
}
MOUNTS = ("along", "tilted", "sideways")
#: Attempts before giving up on a seed (each a full redraw), see :func:`randomize`.
MAX_ATTEMPTS = 60


def _pick(rng: np.random.Generator, values: tuple[Any, ...], weights: tuple[float, ...] | None = None) -> Any:
    p = None if weights is None else np.asarray(weights) / np.sum(weights)
    return values[int(rng.choice(len(values), p=p))]


class _Draw:
    """One attempt: draws a family unless it is pinned (then its value is the pin)."""

    def __init__(self, rng: np.random.Generator, pins: Mapping[str, Any]):
        self.rng, self.pins = rng, pins

    def family(self, name: str, values: tuple[Any, ...], weights: tuple[float, ...] | None = None) -> Any:
        drawn = _pick(self.rng, values, weights)  # drawn even when pinned: the other draws stay put
        return self.pins.get(name, drawn)

    def uniform(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))


def texture(d: _Draw, kind: str, albedo: tuple[float, float, float], metal: bool) -> TextureConfig:
    """A texture of ``kind`` with drawn period, contrast, orientation and finish."""
    rng = d.rng
    period = {"checker": d.uniform(0.01, 0.06), "stripes": d.uniform(0.01, 0.06), "speckle": d.uniform(0.001, 0.01),
              "low_contrast": d.uniform(0.005, 0.02)}.get(kind, 0.03)
    contrast = {"checker": d.uniform(0.15, 0.5), "stripes": d.uniform(0.15, 0.5), "speckle": d.uniform(0.1, 0.4),
                "low_contrast": d.uniform(0.02, 0.06)}.get(kind, 0.3)
    return TextureConfig(kind=kind, albedo=albedo, contrast=contrast, period_m=period, sharp=bool(rng.random() < 0.5),
                         angle_rad=d.uniform(0.0, math.pi), offset_m=(d.uniform(0, 0.1), d.uniform(0, 0.1)),
                         seed=int(rng.integers(1 << 30)),
                         specular=d.uniform(0.0, 0.3) if metal else 0.0, shininess=d.uniform(15.0, 80.0))


def _lighting(d: _Draw, colour_noise_dn: float) -> LightingConfig:
    room = d.family("lighting", FAMILIES["lighting"]) == "lens+room"
    lamp = (d.uniform(-1.0, 1.0), d.uniform(-1.2, 0.4), d.uniform(1.5, 2.5))
    ambient, lens, lamp_strength = d.uniform(0.15, 0.45), d.uniform(0.5, 0.9), d.uniform(0.2, 0.6) if room else 0.0
    # Auto exposure: the camera scales its gain so that a surface facing every light is
    # at 85-115 % of full scale (not clipped across the image).
    gain = d.uniform(0.85, 1.15) / (ambient + lens + lamp_strength)
    return LightingConfig(ambient=ambient * gain, diffuse=lens * gain,
                          lens_light_cam_m=(d.uniform(-0.05, 0.05), d.uniform(-0.06, 0.0), 0.0),
                          room_light_base_m=lamp if room else None, room_diffuse=lamp_strength * gain,
                          colour_noise_dn=colour_noise_dn * d.uniform(0.5, 1.5), exposure_jitter=d.uniform(0.0, 0.05))


def mount(d: _Draw) -> tuple[tuple[float, ...], ...]:
    """A camera mount (cam2flange): along, tilted or sideways, any roll, 20-120 mm out, then moved
    back along the tool axis where its housing would reach within 20 mm of the default TCP
    (:func:`cadless.robot.mount.workable_mount`: such a camera meets every face the pad touches)."""
    kind = d.family("mount", MOUNTS, (0.5, 0.3, 0.2))
    tilt = {"along": 0.0, "tilted": d.uniform(15.0, 45.0), "sideways": d.uniform(75.0, 90.0)}[kind]
    axis_angle = d.uniform(0.0, 2.0 * math.pi)
    tilt_axis = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
    rot = rotvec_to_matrix(tilt_axis * math.radians(tilt)) @ rotvec_to_matrix([0.0, 0.0, d.uniform(0, 2 * math.pi)])
    direction = d.rng.standard_normal(3)
    direction[2] = abs(direction[2]) + 0.3       # in front of the flange face
    direction /= np.linalg.norm(direction)
    offset = direction * d.uniform(0.02, 0.12)
    # A cell works surfaces only with the camera behind the tool's tip (cadless.robot.mount).
    m = workable_mount(make_transform(rot, offset), ToolSpec().tcp2flange)
    return tuple(tuple(float(x) for x in row) for row in m)


def _errors(d: _Draw, sensor: str) -> dict[str, Any]:
    level = d.family("errors", tuple(ERROR_LEVELS), (0.15, 0.35, 0.25, 0.25))
    r = ERROR_LEVELS[level]
    bias = d.uniform(*r["scale"]) * (1.0 if d.rng.random() < 0.5 else -1.0)
    depth = dataclasses.replace(get_sensor(sensor).noise(PRESETS["d415"].depth_errors), depth_scale_bias=bias,
                                shadows=1.0)
    return {"hand_eye_error": PoseError(d.uniform(*r["hand_eye_m"]), d.uniform(*r["hand_eye_deg"])),
            "robot_pose_noise": PoseError(d.uniform(*r["robot_m"]), d.uniform(*r["robot_deg"])),
            "depth_errors": depth}


def _part(d: _Draw) -> dict[str, Any]:
    name = d.family("workpiece", tuple(BUILTIN_WORKPIECES))
    lo, hi = PROCEDURAL_SIZE_RANGE_M
    dx, dy, dz = (d.uniform(lo[i], hi[i]) for i in range(3))
    if name in ("cylinder", "sphere_cap"):
        dy = dx
    if name == "sphere_cap":
        dz = min(dz, 0.5 * dx)
    if name == "cylinder_lying":
        dx, dz = max(dx, 0.08), min(dy, 0.12)
        dy = dz
    kw: dict[str, Any] = {"workpiece": name, "part_seed": int(d.rng.integers(1 << 30))}
    if name in ("cylinder", "cylinder_lying", "sphere_cap", "wedge", "l_shape", "extruded_polygon"):
        kw["part_size_m"] = (dx, dy, dz)
    r, az = d.uniform(0.38, 0.58), math.radians(d.uniform(-35.0, 35.0))
    kw["position_m"] = (r * math.sin(az), -r * math.cos(az))
    kw["yaw_rad"] = d.uniform(0.0, 2.0 * math.pi)
    return kw


def _path(d: _Draw, sensor_min: float, sensor_max: float) -> dict[str, Any]:
    capture = d.family("capture", FAMILIES["capture"], (0.6, 0.4))
    any_path = d.family("path", FAMILIES["path"])
    sweep_path = d.family("path", CONTINUOUS_KINDS)
    if capture == "continuous" and "path" in d.pins and d.pins["path"] not in CONTINUOUS_KINDS:
        if "capture" in d.pins:
            raise ConfigError(f"randomize: a continuous sweep cannot follow a {d.pins['path']!r} path "
                              f"(only {' or '.join(CONTINUOUS_KINDS)})")
        capture = "stop_and_go"    # the pinned path wins over a drawn capture mode
    path = sweep_path if capture == "continuous" else any_path
    sweep = capture == "continuous"
    e1 = math.radians(d.uniform(45.0, 70.0))
    e2 = e1 + math.radians(d.uniform(15.0, 25.0)) * (1.0 if d.rng.random() < 0.5 else -1.0)
    e2 = min(max(e2, math.radians(30.0)), math.radians(82.0))
    opts = PathOptions(span_rad=math.radians(d.uniform(150.0, 250.0)),
                       center_azimuth_rad=math.radians(d.uniform(-30.0, 30.0)), second_elevation_rad=e2,
                       seed=int(d.rng.integers(1 << 30)))
    views = int(d.pins.get("views", int(d.rng.integers(5, 13))))
    calib = bool(d.family("calibration_views", (False, True), (0.7, 0.3))) and not sweep
    standoff = d.pins.get("standoff_m", d.uniform(sensor_min + 0.02, min(sensor_max, 0.8)))
    step = d.pins.get("step_m", d.uniform(0.005, 0.025))
    kw: dict[str, Any] = {"path": path, "path_options": opts, "elevation_rad": e1, "views": views,
                          "calibration_views": calib, "standoff_m": standoff,
                          "mode": "continuous" if sweep else "stop_and_go"}
    speed = d.uniform(0.05, 0.25)
    if sweep:
        kw["continuous"] = ContinuousConfig(n_frames=None, step_m=step, speed_m_s=speed)
    return kw


def draw_config(seed: int, attempt: int = 0, pins: Mapping[str, Any] | None = None,
                overrides: Mapping[str, Any] | None = None) -> SimConfig:
    """One draw of every family (no reachability check); see :func:`randomize`."""
    pins = dict(pins or {})
    for k, v in pins.items():
        if k not in FAMILIES:
            raise ConfigError(f"randomize: unknown family {k!r}; known: {', '.join(FAMILIES)}")
        if FAMILIES[k] is not None and v not in FAMILIES[k]:
            raise ConfigError(f"randomize family {k}: {v!r} is not one of {', '.join(map(str, FAMILIES[k]))}")
    d = _Draw(np.random.default_rng([int(seed), int(attempt), 0x53696D]), pins)  # "Sim"
    sensor = d.family("sensor", tuple(SENSORS), (0.45, 0.3, 0.25))
    spec = get_sensor(sensor)
    resolution = tuple(pins.get("resolution", _pick(d.rng, tuple(r for r, _ in spec.modes))))
    unit = 0.001 if sensor == "kinect" and "depth_unit_m" not in pins else d.family("depth_unit_m", (0.001, 0.0001))
    kw: dict[str, Any] = {"sensor": sensor, "resolution": resolution, "depth_unit_m": unit, **_part(d)}
    kw["table_texture"] = texture(d, d.family("texture", TEXTURE_KINDS),
                                  tuple(d.uniform(0.3, 0.7) * np.array([1.0, d.uniform(0.8, 1.0), d.uniform(0.6, 1.0)])),
                                  metal=False)
    grey = d.uniform(0.5, 0.8)
    kw["part_texture"] = texture(d, d.family("part_texture", TEXTURE_KINDS),
                                 (grey, grey * d.uniform(0.97, 1.02), grey * d.uniform(0.97, 1.04)), metal=True)
    kw["lighting"] = _lighting(d, spec.colour_noise_dn)
    mode = spec.resolutions[resolution]
    kw.update(_path(d, mode.min_range_m, mode.max_range_m))
    kw["cam2flange"] = mount(d)
    kw.update(_errors(d, sensor))
    kw["texture_filtering"] = True
    kw["seed"] = int(seed)
    kw.update(overrides or {})
    return SimConfig(**kw)


def randomize(seed: int, pins: Mapping[str, Any] | None = None, overrides: Mapping[str, Any] | None = None,
              max_attempts: int = MAX_ATTEMPTS) -> SimConfig:
    """A random scene the UR5e can scan, drawn from ``seed`` alone.

    Parameters
    ----------
    seed : int
        Seed of the draw and of the rendering noise (``SimConfig.seed``).
    pins : mapping or None
        Family values to keep fixed (keys of :data:`FAMILIES`), e.g.
        ``{"texture": "checker", "path": "ring", "sensor": "d435", "depth_unit_m": 0.001}``.
    overrides : mapping or None
        :class:`SimConfig` fields set exactly, after the draw (e.g. ``image_scale``,
        ``position_m``).
    max_attempts : int
        Redraws (each from the seed and the attempt number) before giving up.

    Returns
    -------
    SimConfig
        The first draw whose every view is reachable (checked by planning the scan).

    Raises
    ------
    ConfigError
        For an unknown family or value, a contradictory pin, or when no draw in
        ``max_attempts`` is reachable (naming the last reason).
    """
    last = None
    for attempt in range(max_attempts):
        cfg = draw_config(seed, attempt, pins, overrides)
        try:
            prepare_scan(cfg)
        except UnreachableError as exc:
            last = exc
            continue
        return cfg
    raise ConfigError(f"randomize seed {seed}: no reachable scene in {max_attempts} draws with pins "
                      f"{dict(pins or {})}; last reason: {last}")
