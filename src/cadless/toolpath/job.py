"""The typed planning job: the job file's ``area``/``areas``, ``path``, ``process``, ``tool``
and ``limits`` sections, converted from millimetres/degrees to SI in this one place.

:func:`plan_job_from` takes the raw sections that :class:`cadless.config.Job` keeps and
returns a frozen :class:`PlanJob`; every bad value raises a one-line
:class:`~cadless.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.errors import ConfigError
from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.safeio import short

MM = 1e-3
DEG = math.pi / 180.0

AREA_MODES = ("center", "face", "edges", "color", "box", "polygon", "region", "polyline")
#: Modes of areas drawn by hand on the model (``cadless pick``); see :mod:`cadless.select.drawn`.
DRAWN_MODES = ("polygon", "region", "polyline")
#: Most points a drawn area may list (a lasso, a painted stroke, a polyline).
MAX_DRAWN_POINTS = 2000
GROW_MODES = ("planar", "smooth")
FACES = ("top", "front", "back", "left", "right")
#: Keys each area mode accepts (besides ``mode`` and ``label``).
AREA_KEYS: dict[str, tuple[str, ...]] = {
    "center": ("size_mm", "angle_deg", "top_tolerance_deg"),
    "face": ("face", "top_tolerance_deg"),
    "edges": ("angle_deg", "min_length_mm", "radius_mm", "near_mm"),
    "color": ("rgb", "tolerance", "min_area_mm2"),
    "box": ("min_mm", "max_mm"),
    "polygon": ("points_mm", "normal", "tolerance_deg"),
    "region": ("seed_mm", "grow", "angle_deg", "plane_mm", "paint_mm", "radius_mm", "tolerance_deg"),
    "polyline": ("points_mm",),
}
PATH_KEYS = ("pattern", "stepover_mm", "point_spacing_mm", "angle_deg", "margin_mm", "max_waypoints",
             "approach_mm")
PROCESS_KEYS = ("speed_mm_s", "force_n", "approach_speed_mm_s", "retract_speed_mm_s", "travel_speed_mm_s")
TOOL_KEYS = ("tcp_mm", "tcp_rotvec_deg", "payload_kg", "cog_mm")

#: Largest length a job may give, mm: twice the UR5e's 850 mm reach covers any area or
#: box it can work; a larger value is a typo (or metres read as micrometres).
MAX_LENGTH_MM = 2000.0
#: Smallest stepover, mm: the zigzag planner rasterises the area in 0.5 mm cells
#: (``planners.GRID_M``); closer lines would fall into the same raster column.
MIN_STEPOVER_MM = 0.5
#: Smallest waypoint spacing, mm (below the reconstruction's noise; the controller
#: blends steps shorter than this anyway).
MIN_SPACING_MM = 0.2
#: Largest neighbourhood of the edge score, mm: the score averages normals over it (the
#: default 4 mm is about 3 voxels); a radius of several centimetres spans whole faces of a
#: small part and makes the neighbour search quadratic in the points.
MAX_EDGE_RADIUS_MM = 20.0
#: Most contact waypoints in one segment (a URScript program of a few hundred kB).
MAX_SEGMENT_WAYPOINTS = 10000
#: Shortest plausible TCP offset from the flange, mm: a force-controlled tool sticks out
#: of the flange by centimetres; 0.1 mm is metres typed as millimetres.
MIN_TCP_MM = 10.0
#: Longest plausible TCP offset and centre of gravity from the flange, mm.
MAX_TCP_MM = 500.0
#: UR5e rated payload, kg.
MAX_PAYLOAD_KG = 5.0
#: Most raw waypoints a planner may lay out for one region before resampling (the
#: estimate from the region's extent, stepover and spacing is checked before any path is
#: built); 100,000 waypoints cost about 0.5 GB while they are projected onto the surface.
MAX_RAW_WAYPOINTS = 100_000


@dataclass(frozen=True)
class AreaSpec:
    """Which part of the workpiece to work (SI units).

    Attributes
    ----------
    mode : str
        ``center``, ``face``, ``edges``, ``color``, ``box``, or one drawn by hand:
        ``polygon``, ``region``, ``polyline`` (:mod:`cadless.select.drawn`).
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

    def describe(self) -> str:
        """The mode and its parameters in job-file units, for error messages."""
        m = self.mode
        if m == "center":
            return f"center (size_mm {[round(v / MM, 1) for v in self.size_m]})"
        if m == "face":
            return f"face {self.face}"
        if m == "edges":
            near = "" if self.near_m is None else f", near_mm {[round(v / MM, 1) for v in self.near_m]}"
            return f"edges (angle_deg {self.angle_rad / DEG:.0f}, min_length_mm {self.min_length_m / MM:.0f}{near})"
        if m == "color":
            return f"color (rgb {[round(c) for c in self.rgb]}, tolerance {self.tolerance:g})"
        if m in DRAWN_MODES:
            return _describe_drawn(self)
        return f"box (min_mm {[round(v / MM, 1) for v in self.min_m]}, max_mm {[round(v / MM, 1) for v in self.max_m]})"


@dataclass(frozen=True)
class PathSpec:
    """How to cover a selected area.

    Attributes
    ----------
    pattern : str
        Planner name: ``zigzag`` or ``spot`` (``edges`` areas always use ``edge``).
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
    """

    pattern: str = "zigzag"
    stepover_m: float = 0.005
    point_spacing_m: float = 0.002
    angle_rad: float | None = None
    margin_m: float | None = None
    max_waypoints: int = 1000
    approach_m: float = 0.020

    @property
    def inset_m(self) -> float:
        return self.stepover_m / 2.0 if self.margin_m is None else self.margin_m

    def with_pattern(self, pattern: str) -> PathSpec:
        """The same spec with another pattern (for estimates)."""
        from dataclasses import replace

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
    """

    tcp2flange: np.ndarray = field(default_factory=lambda: make_transform(None, (0.0, 0.0, 0.100)))
    payload_kg: float = 0.5
    cog_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.050]))


@dataclass(frozen=True)
class AreaJob:
    """One area with the path and process to cover it."""

    area: AreaSpec
    path: PathSpec
    process: ProcessSpec


@dataclass(frozen=True, eq=False)
class PlanJob:
    """Everything planning needs: areas in execution order, the tool and the safety limits."""

    areas: tuple[AreaJob, ...]
    tool: ToolSpec
    limits: Any  # cadless.robot.safety.SafetyLimits (kept untyped here to avoid a cycle)


def _describe_drawn(a: AreaSpec) -> str:
    """``polygon``, ``region`` and ``polyline`` areas in job-file units, for messages."""
    n = len(a.points_m)
    if a.mode == "polygon":
        return f"polygon ({n} points)"
    if a.mode == "polyline":
        p = np.asarray(a.points_m)
        return f"polyline ({n} points, {np.linalg.norm(np.diff(p, axis=0), axis=1).sum() / MM:.0f} mm)"
    if a.seed_m is not None:
        return f"region ({a.grow} from seed_mm {[round(v / MM, 1) for v in a.seed_m]})"
    return f"region (painted, {n} points, radius_mm {a.brush_radius_m / MM:g})"


# ------------------------------------------------------------------------------- parsing


def _num(d: dict[str, Any], key: str, where: str, default: float, lo: float | None = 0.0,
         hi: float | None = None, strict: bool = True) -> float:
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


def _length(d: dict[str, Any], key: str, where: str, default_mm: float, lo: float = 0.0,
            strict: bool = True) -> float:
    """A length in millimetres (``lo`` < v <= :data:`MAX_LENGTH_MM`), returned in metres."""
    return _num(d, key, where, default_mm, lo=lo, hi=MAX_LENGTH_MM, strict=strict) * MM


def _angle(d: dict[str, Any], key: str, where: str, default_deg: float, hi: float = 360.0) -> float:
    """An angle in degrees within [-hi, hi], returned in radians."""
    v = _num(d, key, where, default_deg, lo=None, hi=hi)
    if v < -hi:
        raise ConfigError(f"{where}.{key}: expected at least {-hi:g}, got {v:g}")
    return v * DEG


def _vec(d: dict[str, Any], key: str, where: str, n: int, default: Any,
         bound: float | None = None) -> tuple[float, ...]:
    if key not in d or d[key] is None:
        return tuple(default)
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
        raise ConfigError(f"{where}.{key}: expected {n} numbers, got {short(v)}")
    if bound is not None and any(abs(x) > bound for x in v):
        raise ConfigError(f"{where}.{key}: expected numbers within +-{bound:g}, got {short(v)}")
    return tuple(float(x) for x in v)


def _mapping(v: Any, where: str) -> dict[str, Any]:
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: expected a mapping, got {short(v)}")
    return v


def _unknown(d: dict[str, Any], known: tuple[str, ...], where: str) -> None:
    # keys as short strings: YAML keys may be numbers or None, which do not sort with str
    extra = sorted(short(k, 40)[1:-1] if isinstance(k, str) else short(k, 40) for k in set(d) - set(known))
    if extra:
        raise ConfigError(f"{where}: unknown keys {extra}; expected some of {list(known)}")


def parse_area(d: Any, where: str = "area") -> AreaSpec:
    """An :class:`AreaSpec` from a job file's ``area`` mapping (millimetres, degrees)."""
    d = _mapping(d, where)
    mode = d.get("mode", "center")
    if not isinstance(mode, str) or mode not in AREA_MODES:
        raise ConfigError(f"{where}.mode: expected one of {', '.join(AREA_MODES)}, got {short(mode)}")
    _unknown(d, ("mode", "label", "path", "process") + AREA_KEYS[mode], where)
    label = d.get("label", mode)
    if not isinstance(label, str) or len(label) > 80:
        raise ConfigError(f"{where}.label: expected a string of at most 80 characters, got {short(label)}")
    kw: dict[str, Any] = {"mode": mode, "label": label}
    base = AreaSpec()
    if mode == "center":
        size = _vec(d, "size_mm", where, 2, [v / MM for v in base.size_m])
        if min(size) <= 0 or max(size) > MAX_LENGTH_MM:
            raise ConfigError(f"{where}.size_mm: expected 2 numbers in (0, {MAX_LENGTH_MM:g}], got {list(size)}")
        kw["size_m"] = (size[0] * MM, size[1] * MM)
        kw["angle_rad"] = _angle(d, "angle_deg", where, 0.0)
    if mode in ("center", "face"):
        kw["top_tolerance_rad"] = _num(d, "top_tolerance_deg", where, 45.0, hi=89.0) * DEG
    if mode == "face":
        face = d.get("face", "top")
        if not isinstance(face, str) or face not in FACES:
            raise ConfigError(f"{where}.face: expected one of {', '.join(FACES)}, got {short(face)}")
        kw["face"] = face
    if mode == "edges":
        kw["angle_rad"] = _num(d, "angle_deg", where, 30.0, hi=150.0) * DEG
        kw["min_length_m"] = _length(d, "min_length_mm", where, base.min_length_m / MM)
        kw["radius_m"] = _num(d, "radius_mm", where, base.radius_m / MM, hi=MAX_EDGE_RADIUS_MM) * MM
        if d.get("near_mm") is not None:
            kw["near_m"] = _point_mm(d, "near_mm", where)
    if mode in DRAWN_MODES:
        kw.update(_parse_drawn(d, mode, where))
    if mode == "color":
        if "rgb" not in d:
            raise ConfigError(f"{where}.rgb: color mode needs a reference colour rgb: [r, g, b] (0..255)")
        rgb = _vec(d, "rgb", where, 3, base.rgb)
        if min(rgb) < 0 or max(rgb) > 255:
            raise ConfigError(f"{where}.rgb: expected 3 numbers in 0..255, got {list(rgb)}")
        kw["rgb"] = rgb
        # CIELAB Delta E between any two sRGB colours is below 260
        kw["tolerance"] = _num(d, "tolerance", where, base.tolerance, hi=300.0)
        kw["min_area_m2"] = _num(d, "min_area_mm2", where, base.min_area_m2 / MM**2, strict=False,
                                 hi=MAX_LENGTH_MM ** 2) * MM**2
    if mode == "box":
        if "min_mm" not in d or "max_mm" not in d:
            raise ConfigError(f"{where}: box mode needs min_mm: [x, y, z] and max_mm: [x, y, z] (base frame)")
        lo = _vec(d, "min_mm", where, 3, (), bound=MAX_LENGTH_MM)
        hi = _vec(d, "max_mm", where, 3, (), bound=MAX_LENGTH_MM)
        if any(h <= l for l, h in zip(lo, hi)):
            raise ConfigError(f"{where}: max_mm must exceed min_mm on every axis, got {list(lo)} .. {list(hi)}")
        kw["min_m"] = tuple(v * MM for v in lo)
        kw["max_m"] = tuple(v * MM for v in hi)
    return AreaSpec(**kw)


def _points_mm(d: dict[str, Any], key: str, where: str, least: int) -> tuple[tuple[float, float, float], ...]:
    """A list of [x, y, z] millimetre points (``least`` .. MAX_DRAWN_POINTS of them), in metres."""
    v = d.get(key)
    if not isinstance(v, list) or not least <= len(v) <= MAX_DRAWN_POINTS:
        raise ConfigError(f"{where}.{key}: expected a list of {least} to {MAX_DRAWN_POINTS} points [x, y, z] "
                          f"(mm, base frame), got {short(v)}")
    return tuple(_point_mm({key: p}, key, f"{where}.{key}[{i}]") for i, p in enumerate(v))


def _point_mm(d: dict[str, Any], key: str, where: str) -> tuple[float, float, float]:
    """One [x, y, z] point in millimetres (base frame, within the robot's cell), in metres."""
    p = _vec(d, key, where, 3, ())
    if max(abs(c) for c in p) > MAX_LENGTH_MM:
        raise ConfigError(f"{where}.{key}: expected coordinates within +-{MAX_LENGTH_MM:g} mm of the robot base, "
                          f"got {list(p)} (millimetres, not micrometres?)")
    return (p[0] * MM, p[1] * MM, p[2] * MM)


def _parse_drawn(d: dict[str, Any], mode: str, where: str) -> dict[str, Any]:
    """The keys of an area drawn by hand (``polygon``, ``region``, ``polyline``), in SI."""
    kw: dict[str, Any] = {}
    if mode == "polyline":
        kw["points_m"] = _points_mm(d, "points_mm", where, 2)
        return kw
    kw["normal_tolerance_rad"] = _num(d, "tolerance_deg", where, 45.0, hi=89.0) * DEG
    if mode == "polygon":
        kw["points_m"] = _points_mm(d, "points_mm", where, 3)
        if d.get("normal") is not None:
            n = np.asarray(_vec(d, "normal", where, 3, ()))
            if np.linalg.norm(n) < 1e-6:
                raise ConfigError(f"{where}.normal: expected a direction [x, y, z], got {n.tolist()}")
            kw["normal"] = tuple(float(c) for c in n / np.linalg.norm(n))
        return kw
    seeded, painted = d.get("seed_mm") is not None, d.get("paint_mm") is not None
    if seeded == painted:
        raise ConfigError(f"{where}: a region needs either seed_mm: [x, y, z] (grown from a point) or "
                          "paint_mm: [[x, y, z], ...] (painted), not both or neither")
    if painted:
        kw["points_m"] = _points_mm(d, "paint_mm", where, 1)
        kw["brush_radius_m"] = _num(d, "radius_mm", where, 5.0, hi=100.0) * MM
        return kw
    kw["seed_m"] = _point_mm(d, "seed_mm", where)
    grow = d.get("grow", "planar")
    if grow not in GROW_MODES:
        raise ConfigError(f"{where}.grow: expected one of {', '.join(GROW_MODES)}, got {short(grow)}")
    kw["grow"] = grow
    kw["angle_rad"] = _num(d, "angle_deg", where, 15.0 if grow == "planar" else 8.0, hi=89.0) * DEG
    kw["plane_tolerance_m"] = _num(d, "plane_mm", where, 2.0, hi=100.0) * MM
    return kw


def parse_path(d: Any, where: str = "path") -> PathSpec:
    """A :class:`PathSpec` from a job file's ``path`` mapping (millimetres, degrees)."""
    from cadless.toolpath.planners import PLANNERS

    d = _mapping(d, where)
    _unknown(d, PATH_KEYS, where)
    base = PathSpec()
    pattern = d.get("pattern", base.pattern)
    if not isinstance(pattern, str) or pattern not in PLANNERS:
        raise ConfigError(f"{where}.pattern: expected one of {', '.join(PLANNERS)}, got {short(pattern)}")
    stepover = _length(d, "stepover_mm", where, base.stepover_m / MM)
    if stepover < MIN_STEPOVER_MM * MM:
        raise ConfigError(f"{where}.stepover_mm: expected at least {MIN_STEPOVER_MM:g} mm (the planner's "
                          f"raster cell), got {stepover / MM:g}")
    spacing = _length(d, "point_spacing_mm", where, base.point_spacing_m / MM)
    if spacing < MIN_SPACING_MM * MM:
        raise ConfigError(f"{where}.point_spacing_mm: expected at least {MIN_SPACING_MM:g} mm, got {spacing / MM:g}")
    angle = d.get("angle_deg")
    margin = d.get("margin_mm")
    mw = d.get("max_waypoints", base.max_waypoints)
    if isinstance(mw, bool) or not isinstance(mw, int) or not 2 <= mw <= MAX_SEGMENT_WAYPOINTS:
        raise ConfigError(f"{where}.max_waypoints: expected an integer in 2..{MAX_SEGMENT_WAYPOINTS}, got {short(mw)}")
    return PathSpec(
        pattern=pattern, stepover_m=stepover, point_spacing_m=spacing,
        angle_rad=None if angle is None else _angle(d, "angle_deg", where, 0.0),
        margin_m=None if margin is None else _length(d, "margin_mm", where, 0.0, strict=False),
        max_waypoints=mw, approach_m=_length(d, "approach_mm", where, base.approach_m / MM))


def parse_process(d: Any, where: str = "process") -> ProcessSpec:
    """A :class:`ProcessSpec` from a job file's ``process`` mapping (mm/s, newtons).

    Values are only checked for type and sign here; :func:`cadless.robot.safety.check_process`
    holds them against the safety limits.
    """
    d = _mapping(d, where)
    _unknown(d, PROCESS_KEYS, where)
    b = ProcessSpec()
    return ProcessSpec(
        speed_m_s=_num(d, "speed_mm_s", where, b.speed_m_s / MM) * MM,
        force_n=_num(d, "force_n", where, b.force_n),
        approach_speed_m_s=_num(d, "approach_speed_mm_s", where, b.approach_speed_m_s / MM) * MM,
        retract_speed_m_s=_num(d, "retract_speed_mm_s", where, b.retract_speed_m_s / MM) * MM,
        travel_speed_m_s=_num(d, "travel_speed_mm_s", where, b.travel_speed_m_s / MM) * MM)


def parse_tool(d: Any, where: str = "tool") -> ToolSpec:
    """A :class:`ToolSpec` from a job file's ``tool`` mapping.

    ``tcp_mm`` (flange frame, default [0, 0, 100]; its length must be 10..500 mm),
    ``tcp_rotvec_deg`` (rotation vector in degrees, default [0, 0, 0], at most 180 deg),
    ``payload_kg`` (default 0.5, at most the UR5e's 5 kg), ``cog_mm`` (default [0, 0, 50],
    at most 500 mm from the flange).
    """
    d = _mapping(d, where)
    _unknown(d, TOOL_KEYS, where)
    tcp = np.array(_vec(d, "tcp_mm", where, 3, (0.0, 0.0, 100.0)))
    rv = np.array(_vec(d, "tcp_rotvec_deg", where, 3, (0.0, 0.0, 0.0)))
    payload = _num(d, "payload_kg", where, 0.5, strict=False, hi=MAX_PAYLOAD_KG)
    cog = np.array(_vec(d, "cog_mm", where, 3, (0.0, 0.0, 50.0)))
    length = float(np.linalg.norm(tcp))
    if length > MAX_TCP_MM:
        raise ConfigError(f"{where}.tcp_mm: a TCP {length:.0f} mm from the flange is implausible "
                          f"(expected {MIN_TCP_MM:g}..{MAX_TCP_MM:g} mm; millimetres, not metres?)")
    if length < MIN_TCP_MM:
        raise ConfigError(f"{where}.tcp_mm: a TCP {length:g} mm from the flange is implausible for a contact "
                          f"tool (expected {MIN_TCP_MM:g}..{MAX_TCP_MM:g} mm; metres typed as millimetres?)")
    if np.linalg.norm(rv) > 180.0 + 1e-9:
        raise ConfigError(f"{where}.tcp_rotvec_deg: a rotation of {np.linalg.norm(rv):.0f} deg; expected at most "
                          "180 deg (degrees, not radians?)")
    if np.linalg.norm(cog) > MAX_TCP_MM:
        raise ConfigError(f"{where}.cog_mm: a centre of gravity {np.linalg.norm(cog):.0f} mm from the flange is "
                          f"implausible (expected at most {MAX_TCP_MM:g} mm)")
    return ToolSpec(make_transform(rotvec_to_matrix(rv * DEG), tcp * MM), payload, cog * MM)


def estimate_raw_waypoints(extent_u_m: float, extent_v_m: float, spec: PathSpec) -> int:
    """Waypoints a planner lays out over a region before resampling (an upper estimate).

    Parameters
    ----------
    extent_u_m, extent_v_m : float, metres
        The region's extent along and across the raster lines (for ``spot``: any two
        perpendicular extents of the spiral's disc).
    spec : PathSpec

    Returns
    -------
    int
        ``zigzag``: lines ``extent_v / stepover + 1`` of ``extent_u / spacing + 1`` points;
        ``spot``: the disc area over ``stepover x spacing``; ``edge``: the perimeter over
        the spacing.
    """
    u, v = max(extent_u_m, 0.0), max(extent_v_m, 0.0)
    if spec.pattern == "spot":
        r = 0.5 * math.hypot(u, v)
        n = math.pi * r * r / (spec.stepover_m * spec.point_spacing_m) + 2 * math.pi * r / spec.point_spacing_m
    elif spec.pattern == "edge":
        n = 2 * (u + v) / spec.point_spacing_m
    else:
        n = (v / spec.stepover_m + 1) * (u / spec.point_spacing_m + 1)
    return int(math.ceil(n)) + 1


def check_waypoint_budget(extent_u_m: float, extent_v_m: float, spec: PathSpec, where: str,
                          limit: int = MAX_RAW_WAYPOINTS, error: type | None = None) -> int:
    """Refuse a region whose path would have more than ``limit`` raw waypoints.

    Returns
    -------
    int
        The estimate.

    Raises
    ------
    ResourceLimitError (or ``error``)
        With the estimate, the region's extent and which job values to raise.
    """
    from cadless.errors import ResourceLimitError

    n = estimate_raw_waypoints(extent_u_m, extent_v_m, spec)
    if n > limit:
        raise (error or ResourceLimitError)(
            f"{where}: about {n} waypoints over {extent_u_m / MM:.0f} x {extent_v_m / MM:.0f} mm at stepover "
            f"{spec.stepover_m / MM:g} mm and spacing {spec.point_spacing_m / MM:g} mm, more than the {limit} "
            "allowed; raise path.stepover_mm or path.point_spacing_mm, or select a smaller area")
    return n


def plan_job_from(area: Any = None, path: Any = None, process: Any = None, areas: Any = None,
                  tool: Any = None, limits: Any = None) -> PlanJob:
    """Build and validate the typed :class:`PlanJob` from the job file's raw sections.

    Parameters
    ----------
    area : mapping
        The ``area`` section (one area), used when ``areas`` is absent.
    path, process : mapping
        Defaults for every area (contracts section 5).
    areas : list of mappings, optional
        Several areas, in execution order; each is an ``area`` mapping that may carry its
        own ``path`` and ``process`` mappings, overriding the job's keys.
    tool, limits : mapping, optional
        See :func:`parse_tool` and :func:`cadless.robot.safety.parse_limits`.

    Raises
    ------
    ConfigError
        Naming the field, on any bad value, and when a process or path asks for more than
        the safety limits allow (see :func:`cadless.robot.safety.check_process` and
        :func:`cadless.robot.safety.check_path`).
        Also a ``center`` area whose size, stepover and spacing give more waypoints than
        :data:`MAX_RAW_WAYPOINTS` (other modes are checked on the selected region, before
        its path is built, with ResourceLimitError).
    """
    from cadless.robot.safety import check_path, check_process, parse_limits

    path = _mapping(path, "path")
    process = _mapping(process, "process")
    if areas is not None:
        if not isinstance(areas, list) or not areas:
            raise ConfigError(f"areas: expected a non-empty list of area mappings, got {short(areas)}")
        if len(areas) > 100:
            raise ConfigError(f"areas: {len(areas)} areas; at most 100 in one job")
        raw = [(a, f"areas[{i}]") for i, a in enumerate(areas)]
    else:
        raw = [(area if area is not None else {"mode": "center", "size_mm": [60, 40]}, "area")]
    lim = parse_limits(limits)
    jobs = []
    for a, where in raw:
        a = _mapping(a, where)
        spec = parse_area(a, where)
        path_where = f"{where}.path" if "path" in a else "path"
        p = parse_path({**path, **_mapping(a.get("path"), f"{where}.path")}, path_where)
        pr = parse_process({**process, **_mapping(a.get("process"), f"{where}.process")},
                           f"{where}.process" if "process" in a else "process")
        check_process(pr, lim, f"{where}.process" if "process" in a else "process")
        check_path(p, lim, path_where)
        if spec.mode == "center":
            check_waypoint_budget(max(spec.size_m), min(spec.size_m), p, f"{where} ({spec.describe()})",
                                  error=ConfigError)
        jobs.append(AreaJob(spec, p, pr))
    return PlanJob(tuple(jobs), parse_tool(tool), lim)
