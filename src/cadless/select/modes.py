"""The built-in area modes: each selector of :mod:`cadless.select.regions` with its job-file
keys, their reader and its description, as :class:`~cadless.select.types.SelectorEntry`
values in :data:`BUILTIN` (what :mod:`cadless.select.registry` starts from).

Each reader takes a job file's ``area`` mapping (millimetres, degrees) and returns
:class:`~cadless.jobspec.AreaSpec` fields in SI units, raising a one-line
:class:`~cadless.errors.ConfigError` that names the field. The drawn modes (``polygon``,
``region``, ``polyline``) are what ``cadless pick`` writes: their geometry is base-frame
millimetres (:mod:`cadless.select.drawn`).
"""

from __future__ import annotations

import numpy as np

from cadless.errors import ConfigError
from cadless.jobspec import (
    DEG,
    MAX_LENGTH_MM,
    MM,
    AreaSpec,
    JobValue,
    OptionValue,
    read_angle,
    read_length,
    read_number,
    read_point,
    read_points,
    read_vector,
)
from cadless.safeio import short
from cadless.select.regions import (
    FACES,
    MAX_EDGE_RADIUS_MM,
    select_box,
    select_center,
    select_color,
    select_edges,
    select_face,
    select_polygon,
    select_polyline,
    select_region,
)
from cadless.select.types import SelectorEntry

#: Most points a drawn area may list (a lasso, a painted stroke, a polyline).
MAX_DRAWN_POINTS = 2000
#: How a ``region`` grows from its seed (:mod:`cadless.select.drawn`).
GROW_MODES = ("planar", "smooth")

Values = dict[str, OptionValue]




def _parse_top_tolerance(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    return {"top_tolerance_rad": read_number(d, "top_tolerance_deg", where, 45.0, hi=89.0) * DEG}


def _parse_center(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    size = read_vector(d, "size_mm", where, 2, [v / MM for v in AreaSpec().size_m])
    if min(size) <= 0 or max(size) > MAX_LENGTH_MM:
        raise ConfigError(f"{where}.size_mm: expected 2 numbers in (0, {MAX_LENGTH_MM:g}], got {list(size)}")
    return {"size_m": (size[0] * MM, size[1] * MM), "angle_rad": read_angle(d, "angle_deg", where, 0.0),
            **_parse_top_tolerance(d, where)}


def _parse_face(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    kw = _parse_top_tolerance(d, where)
    face = d.get("face", "top")
    if not isinstance(face, str) or face not in FACES:
        raise ConfigError(f"{where}.face: expected one of {', '.join(FACES)}, got {short(face)}")
    return {**kw, "face": face}


def _parse_edges(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    base = AreaSpec()
    kw: Values = {"angle_rad": read_number(d, "angle_deg", where, 30.0, hi=150.0) * DEG,
                  "min_length_m": read_length(d, "min_length_mm", where, base.min_length_m / MM),
                  "radius_m": read_number(d, "radius_mm", where, base.radius_m / MM, hi=MAX_EDGE_RADIUS_MM) * MM}
    if d.get("near_mm") is not None:
        kw["near_m"] = read_point(d, "near_mm", where)
    return kw


def _parse_color(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    base = AreaSpec()
    if "rgb" not in d:
        raise ConfigError(f"{where}.rgb: color mode needs a reference colour rgb: [r, g, b] (0..255)")
    rgb = read_vector(d, "rgb", where, 3, base.rgb)
    if min(rgb) < 0 or max(rgb) > 255:
        raise ConfigError(f"{where}.rgb: expected 3 numbers in 0..255, got {list(rgb)}")
    # CIELAB Delta E between any two sRGB colours is below 260
    return {"rgb": rgb, "tolerance": read_number(d, "tolerance", where, base.tolerance, hi=300.0),
            "min_area_m2": read_number(d, "min_area_mm2", where, base.min_area_m2 / MM**2, strict=False,
                                       hi=MAX_LENGTH_MM ** 2) * MM**2}


def _parse_box(d: dict[str, JobValue], where: str) -> dict[str, OptionValue]:
    if "min_mm" not in d or "max_mm" not in d:
        raise ConfigError(f"{where}: box mode needs min_mm: [x, y, z] and max_mm: [x, y, z] (base frame)")
    lo = read_vector(d, "min_mm", where, 3, (), bound=MAX_LENGTH_MM)
    hi = read_vector(d, "max_mm", where, 3, (), bound=MAX_LENGTH_MM)
    if any(h <= l for l, h in zip(lo, hi)):
        raise ConfigError(f"{where}: max_mm must exceed min_mm on every axis, got {list(lo)} .. {list(hi)}")
    return {"min_m": tuple(v * MM for v in lo), "max_m": tuple(v * MM for v in hi)}


def _mm_list(values: tuple[float, ...]) -> list[float]:
    return [round(v / MM, 1) for v in values]


def _parse_polyline(d: dict[str, JobValue], where: str) -> Values:
    return {"points_m": read_points(d, "points_mm", where, 2, MAX_DRAWN_POINTS)}


def _parse_polygon(d: dict[str, JobValue], where: str) -> Values:
    kw: Values = {"normal_tolerance_rad": read_number(d, "tolerance_deg", where, 45.0, hi=89.0) * DEG,
                  "points_m": read_points(d, "points_mm", where, 3, MAX_DRAWN_POINTS)}
    if d.get("normal") is not None:
        n = np.asarray(read_vector(d, "normal", where, 3, ()))
        if np.linalg.norm(n) < 1e-6:
            raise ConfigError(f"{where}.normal: expected a direction [x, y, z], got {n.tolist()}")
        kw["normal"] = tuple(float(c) for c in n / np.linalg.norm(n))
    return kw


def _parse_region(d: dict[str, JobValue], where: str) -> Values:
    kw: Values = {"normal_tolerance_rad": read_number(d, "tolerance_deg", where, 45.0, hi=89.0) * DEG}
    seeded, painted = d.get("seed_mm") is not None, d.get("paint_mm") is not None
    if seeded == painted:
        raise ConfigError(f"{where}: a region needs either seed_mm: [x, y, z] (grown from a point) or "
                          "paint_mm: [[x, y, z], ...] (painted), not both or neither")
    if painted:
        kw["points_m"] = read_points(d, "paint_mm", where, 1, MAX_DRAWN_POINTS)
        kw["brush_radius_m"] = read_number(d, "radius_mm", where, 5.0, hi=100.0) * MM
        return kw
    kw["seed_m"] = read_point(d, "seed_mm", where)
    grow = d.get("grow", "planar")
    if grow not in GROW_MODES:
        raise ConfigError(f"{where}.grow: expected one of {', '.join(GROW_MODES)}, got {short(grow)}")
    kw["grow"] = grow
    kw["angle_rad"] = read_number(d, "angle_deg", where, 15.0 if grow == "planar" else 8.0, hi=89.0) * DEG
    kw["plane_tolerance_m"] = read_number(d, "plane_mm", where, 2.0, hi=100.0) * MM
    return kw


def _describe_edges(s: AreaSpec) -> str:
    near = "" if s.near_m is None else f", near_mm {_mm_list(s.near_m)}"
    return f"edges (angle_deg {s.angle_rad / DEG:.0f}, min_length_mm {s.min_length_m / MM:.0f}{near})"


def _describe_polyline(s: AreaSpec) -> str:
    p = np.asarray(s.points_m)
    return f"polyline ({len(p)} points, {np.linalg.norm(np.diff(p, axis=0), axis=1).sum() / MM:.0f} mm)"


def _describe_region(s: AreaSpec) -> str:
    if s.seed_m is not None:
        return f"region ({s.grow} from seed_mm {_mm_list(s.seed_m)})"
    return f"region (painted, {len(s.points_m)} points, radius_mm {s.brush_radius_m / MM:g})"


#: The built-in modes (contracts section 5), in the order the job-file errors list them.
BUILTIN: dict[str, SelectorEntry] = {
    "center": SelectorEntry(select_center, ("size_mm", "angle_deg", "top_tolerance_deg"), _parse_center,
                            lambda s: f"center (size_mm {_mm_list(s.size_m)})"),
    "face": SelectorEntry(select_face, ("face", "top_tolerance_deg"), _parse_face, lambda s: f"face {s.face}"),
    "edges": SelectorEntry(select_edges, ("angle_deg", "min_length_mm", "radius_mm", "near_mm"), _parse_edges,
                           _describe_edges, planner="edge", sharp=True),
    "color": SelectorEntry(select_color, ("rgb", "tolerance", "min_area_mm2"), _parse_color,
                           lambda s: f"color (rgb {[round(c) for c in s.rgb]}, tolerance {s.tolerance:g})"),
    "box": SelectorEntry(select_box, ("min_mm", "max_mm"), _parse_box,
                         lambda s: f"box (min_mm {_mm_list(s.min_m)}, max_mm {_mm_list(s.max_m)})"),
    "polygon": SelectorEntry(select_polygon, ("points_mm", "normal", "tolerance_deg"), _parse_polygon,
                             lambda s: f"polygon ({len(s.points_m)} points)"),
    "region": SelectorEntry(select_region, ("seed_mm", "grow", "angle_deg", "plane_mm", "paint_mm", "radius_mm",
                                            "tolerance_deg"), _parse_region, _describe_region),
    "polyline": SelectorEntry(select_polyline, ("points_mm",), _parse_polyline, _describe_polyline,
                              planner="edge"),
}
