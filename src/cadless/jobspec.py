"""The typed planning job (SI units): the spec dataclasses, and the readers of job-file values.

A job file (contracts section 5) is millimetres and degrees; :func:`cadless.toolpath.job.plan_job_from`
converts it, in one place, into these frozen dataclasses. This module is a leaf: it knows no
selector, planner or registry (those validate the names: :mod:`cadless.select.registry`,
:data:`cadless.toolpath.planners.PLANNERS`), so the selectors, the planners and the safety
limits may all import it.

The ``read_*`` helpers read one value of a job-file mapping and raise a one-line
:class:`~cadless.errors.ConfigError` naming the field (``area.size_mm: expected 2 numbers``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from cadless.errors import ConfigError
from cadless.geometry import make_transform
from cadless.safeio import short

MM = 1e-3
DEG = math.pi / 180.0
#: Largest length a job may give, mm: twice the UR5e's 850 mm reach covers any area or
#: box it can work; a larger value is a typo (or metres read as micrometres).
MAX_LENGTH_MM = 2000.0
#: Where path lengths are measured (``path.layout``), and the orders of raster lines (``path.order``).
PATH_LAYOUTS = ("surface", "chart")
PATH_ORDERS = ("snake", "raster")

#: A value a job file may hold (after YAML): what the ``read_*`` helpers take apart.
JobValue = object
#: Option values of a registered area mode that has no field of its own in :class:`AreaSpec`.
OptionValue = float | str | tuple[float, ...] | tuple[tuple[float, ...], ...] | None


@dataclass(frozen=True)
class AreaSpec:
    """Which part of the workpiece to work (SI units).

    Attributes
    ----------
    mode : str
        The selector (a key of :data:`cadless.select.registry.SELECTORS`): ``center``,
        ``face``, ``edges``, ``color``, ``box``, one drawn by hand: ``polygon``,
        ``region``, ``polyline`` (:mod:`cadless.select.drawn`), or a registered one.
    size_m : (2,) float, metres
        ``center``: extent along base x and y (rotated by ``angle_rad`` about z).
    angle_rad : float
        ``center``: rotation of the rectangle about base z. ``edges``: smallest angle
        between neighbouring normals that makes an edge. ``region`` grown ``planar``:
        largest angle of a normal from the seed's; ``smooth``: largest angle between the
        normals of neighbouring points.
    top_tolerance_rad : float
        ``center``/``face``: largest angle of a top-face normal from base +z.
    face : str
        ``face``: ``top``, ``front``, ``back``, ``left`` or ``right`` (contracts section 5).
    rgb : (3,) float, 0..255
        ``color``: reference colour.
    tolerance : float
        ``color``: largest CIELAB colour difference (Delta E, CIE76) to the reference.
    min_area_m2 : float
        ``color``: smallest spot kept, square metres.
    min_length_m : float
        ``edges``: shortest edge polyline kept, metres.
    radius_m : float
        ``edges``: neighbourhood radius of the normal-variation test, metres.
    min_m, max_m : (3,) float, metres, base frame
        ``box`` bounds.
    label : str
        Name in messages and logs (default: the mode).
    near_m : (3,) float, metres, base frame, or None
        ``edges``: keep only the edge polyline nearest this point (an edge picked on the model).
    points_m : tuple of (3,) float, metres, base frame
        ``polygon``: the outline's vertices on the surface; ``polyline``: the path's
        vertices in order; ``region`` painted: the brush's centres.
    normal : (3,) float, unit, base frame, or None
        ``polygon``: the direction the selected surface faces (the view direction of a
        lasso, reversed); None: the outline's best-fit plane normal, turned up.
    normal_tolerance_rad : float
        ``polygon``, painted ``region``: largest angle of a point's normal from ``normal``
        (from the surface normal under the brush when painted).
    seed_m : (3,) float, metres, base frame, or None
        ``region`` grown from a click: the clicked point (None: a painted region).
    grow : str
        ``region``: ``planar`` (normals near the seed's and within ``plane_tolerance_m`` of
        its plane) or ``smooth`` (normals turn slowly from point to point).
    plane_tolerance_m : float, metres
        ``region`` ``planar``: largest distance from the seed's tangent plane.
    brush_radius_m : float, metres
        ``region`` painted: radius of the brush around each of ``points_m``.
    options : tuple of (str, value)
        Parameters of a registered mode that has no field here (SI units, as its parser
        made them); read them with :meth:`option`.
    description : str
        The mode and its parameters in job-file units, for messages (set by the mode's
        parser; :meth:`describe`).
    """

    mode: str = "center"
    size_m: tuple[float, float] = (0.060, 0.040)
    angle_rad: float = 0.0
    top_tolerance_rad: float = 45.0 * DEG
    face: str = "top"
    rgb: tuple[float, float, float] = (200.0, 30.0, 30.0)
    tolerance: float = 20.0
    min_area_m2: float = 20e-6
    min_length_m: float = 0.020
    radius_m: float = 0.004
    min_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    label: str = ""
    near_m: tuple[float, float, float] | None = None
    points_m: tuple[tuple[float, float, float], ...] = ()
    normal: tuple[float, float, float] | None = None
    normal_tolerance_rad: float = 45.0 * DEG
    seed_m: tuple[float, float, float] | None = None
    grow: str = "planar"
    plane_tolerance_m: float = 0.002
    brush_radius_m: float = 0.005
    options: tuple[tuple[str, OptionValue], ...] = ()
    description: str = ""

    def describe(self) -> str:
        """The mode and its parameters in job-file units, for error messages."""
        return self.description or self.mode

    def option(self, name: str, default: OptionValue | None = None) -> OptionValue | None:
        """The value of option ``name`` of a registered mode (``default`` when absent)."""
        return dict(self.options).get(name, default)


@dataclass(frozen=True)
class PathSpec:
    """How to cover a selected area.

    Attributes
    ----------
    pattern : str
        Planner name (a key of :data:`cadless.toolpath.planners.PLANNERS`): ``zigzag`` or
        ``spot`` (``edges`` areas always use ``edge``).
    stepover_m : float, metres
        Distance between neighbouring raster lines / spiral turns (the tool's working width).
    point_spacing_m : float, metres
        Distance between consecutive waypoints along the path.
    angle_rad : float or None
        Raster direction about the area's normal; None: along the area's long side.
    margin_m : float or None
        Inset from the area's border; None: half the stepover (the tool stays inside).
    max_waypoints : int
        Most contact waypoints in one segment; a longer pass gets a larger spacing.
    approach_m : float, metres
        Distance of the approach and retract poses from the surface, along tool z.
    layout : str
        ``surface``: stepover, spacing and inset measured on the surface (the region
        developed, :mod:`cadless.toolpath.develop`); ``chart``: on the flat projection of
        the region (the planners before issue 14; the stepover grows on slopes).
    order : str
        ``snake``: the raster lines of an area in one pass, alternating direction;
        ``raster``: every line its own pass, all in the same direction (a retract and an
        approach between lines).
    lead_m : float, metres
        Radius of the lead-in and lead-out arcs (0: none): the first and last contact
        waypoints of each pass come in and go out along a quarter arc on the surface, so
        the touch-down and lift-off fall inside the area, off the pass.
    min_segment_m : float, metres
        Passes shorter than this (in contact) are dropped, unless none would be left.
    join_m : float, metres
        Consecutive passes of an area whose end and start are closer than this along the
        surface are joined into one (the gap followed in contact; 0: never).
    """

    pattern: str = "zigzag"
    stepover_m: float = 0.005
    point_spacing_m: float = 0.002
    angle_rad: float | None = None
    margin_m: float | None = None
    max_waypoints: int = 1000
    approach_m: float = 0.020
    layout: str = "surface"
    order: str = "snake"
    lead_m: float = 0.0
    min_segment_m: float = 0.0
    join_m: float = 0.0

    @property
    def inset_m(self) -> float:
        return self.stepover_m / 2.0 if self.margin_m is None else self.margin_m

    def with_pattern(self, pattern: str) -> PathSpec:
        """The same spec with another pattern (for estimates)."""
        return replace(self, pattern=pattern)


@dataclass(frozen=True)
class ProcessSpec:
    """Speeds and force of the contact operation (SI).

    Attributes
    ----------
    speed_m_s : float
        Tool speed along the path in contact.
    force_n : float
        Contact force along tool z.
    approach_speed_m_s : float
        Touch-stop speed towards the surface.
    retract_speed_m_s : float
        Speed leaving the surface.
    travel_speed_m_s : float
        Free-motion speed to the approach poses.
    """

    speed_m_s: float = 0.020
    force_n: float = 10.0
    approach_speed_m_s: float = 0.005
    retract_speed_m_s: float = 0.050
    travel_speed_m_s: float = 0.100


@dataclass(frozen=True, eq=False)
class ToolSpec:
    """The tool on the flange.

    Attributes
    ----------
    tcp2flange : (4, 4) float64
        Tool centre point in the flange frame (default: 100 mm along flange z).
    payload_kg : float
    cog_m : (3,) float64, metres, flange frame
    radius_m : float, metres
        Radius of the tool's cylinder along tool z behind the TCP (collision check).
    length_m : float, metres
        Its length from the TCP towards the flange.
    pad_m : float, metres
        Thickness of the pad's contact layer at the TCP: the only part of the tool that may
        touch the workpiece during a contact pass (collision check).
    """

    tcp2flange: np.ndarray = field(default_factory=lambda: make_transform(None, (0.0, 0.0, 0.100)))
    payload_kg: float = 0.5
    cog_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.050]))
    radius_m: float = 0.020
    length_m: float = 0.100
    pad_m: float = 0.005


@dataclass(frozen=True)
class AreaJob:
    """One area with the path and process to cover it."""

    area: AreaSpec
    path: PathSpec
    process: ProcessSpec


# ------------------------------------------------------------------------------ job-file values


def read_number(d: dict[str, JobValue], key: str, where: str, default: float, lo: float | None = 0.0,
                hi: float | None = None, strict: bool = True) -> float:
    """``d[key]`` as a finite number (``lo`` < v, or <= with ``strict`` False; v <= ``hi``); ``default`` if absent."""
    if key not in d or d[key] is None:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}.{key}: expected a number, got {short(v)}")
    v = float(v)
    if lo is not None and (v <= lo if strict else v < lo):
        raise ConfigError(f"{where}.{key}: expected a number {'>' if strict else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"{where}.{key}: expected at most {hi:g}, got {v:g}")
    return v


def read_length(d: dict[str, JobValue], key: str, where: str, default_mm: float, lo: float = 0.0,
                strict: bool = True) -> float:
    """A length in millimetres (``lo`` < v <= :data:`MAX_LENGTH_MM`), returned in metres."""
    return read_number(d, key, where, default_mm, lo=lo, hi=MAX_LENGTH_MM, strict=strict) * MM


def read_angle(d: dict[str, JobValue], key: str, where: str, default_deg: float, hi: float = 360.0) -> float:
    """An angle in degrees within [-hi, hi], returned in radians."""
    v = read_number(d, key, where, default_deg, lo=None, hi=hi)
    if v < -hi:
        raise ConfigError(f"{where}.{key}: expected at least {-hi:g}, got {v:g}")
    return v * DEG


def read_vector(d: dict[str, JobValue], key: str, where: str, n: int, default: tuple[float, ...] | list[float],
                bound: float | None = None) -> tuple[float, ...]:
    """``d[key]`` as ``n`` finite numbers (each within +-``bound``); ``default`` if absent."""
    if key not in d or d[key] is None:
        return tuple(default)
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
        raise ConfigError(f"{where}.{key}: expected {n} numbers, got {short(v)}")
    if bound is not None and any(abs(x) > bound for x in v):
        raise ConfigError(f"{where}.{key}: expected numbers within +-{bound:g}, got {short(v)}")
    return tuple(float(x) for x in v)


def read_point(d: dict[str, JobValue], key: str, where: str) -> tuple[float, float, float]:
    """``d[key]``: one [x, y, z] point in millimetres (base frame, within the robot's cell), in metres."""
    p = read_vector(d, key, where, 3, ())
    if max(abs(c) for c in p) > MAX_LENGTH_MM:
        raise ConfigError(f"{where}.{key}: expected coordinates within +-{MAX_LENGTH_MM:g} mm of the robot base, "
                          f"got {list(p)} (millimetres, not micrometres?)")
    return (p[0] * MM, p[1] * MM, p[2] * MM)


def read_points(d: dict[str, JobValue], key: str, where: str, least: int,
                most: int) -> tuple[tuple[float, float, float], ...]:
    """``d[key]``: a list of ``least`` .. ``most`` [x, y, z] millimetre points, in metres."""
    v = d.get(key)
    if not isinstance(v, list) or not least <= len(v) <= most:
        raise ConfigError(f"{where}.{key}: expected a list of {least} to {most} points [x, y, z] "
                          f"(mm, base frame), got {short(v)}")
    return tuple(read_point({key: p}, key, f"{where}.{key}[{i}]") for i, p in enumerate(v))


def read_mapping(v: JobValue, where: str) -> dict[str, JobValue]:
    """A job section as a mapping (None: empty)."""
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: expected a mapping, got {short(v)}")
    return v


def check_keys(d: dict[str, JobValue], known: tuple[str, ...], where: str) -> None:
    """Refuse keys of ``d`` that are not in ``known``, naming them and the known ones."""
    # keys as short strings: YAML keys may be numbers or None, which do not sort with str
    extra = sorted(short(k, 40)[1:-1] if isinstance(k, str) else short(k, 40) for k in set(d) - set(known))
    if extra:
        raise ConfigError(f"{where}: unknown keys {extra}; expected some of {list(known)}")
