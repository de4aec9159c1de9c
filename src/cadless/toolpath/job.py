"""Reading the job file's planning sections: ``area``/``areas``, ``path``, ``process``, ``tool``
and ``limits``, converted from millimetres/degrees to SI in this one place.

:func:`plan_job_from` takes the raw sections that :class:`cadless.config.Job` keeps and
returns a frozen :class:`PlanJob` of the spec dataclasses of :mod:`cadless.jobspec`; every
bad value raises a one-line :class:`~cadless.errors.ConfigError` naming the field. Area
modes are read through their registry (:func:`cadless.select.registry.parse_area`), path
patterns are checked against :data:`cadless.toolpath.planners.PLANNERS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadless.errors import ConfigError, ResourceLimitError
from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.jobspec import (
    DEG,
    MAX_LENGTH_MM,
    MM,
    PATH_LAYOUTS,
    PATH_ORDERS,
    AreaJob,
    AreaSpec,
    JobValue,
    PathSpec,
    ProcessSpec,
    ToolSpec,
    check_keys,
    read_length,
    read_mapping,
    read_number,
    read_vector,
    read_angle,
)
from cadless.robot.safety import SafetyLimits, check_path, check_process, parse_limits
from cadless.safeio import short
from cadless.select.registry import parse_area
from cadless.toolpath.planners import PLANNERS, estimate_raw_waypoints

__all__ = ["AreaJob", "AreaSpec", "PathSpec", "PlanJob", "ProcessSpec", "ToolSpec", "check_waypoint_budget",
           "parse_area", "parse_path", "parse_process", "parse_tool", "plan_job_from"]

PATH_KEYS = ("pattern", "stepover_mm", "point_spacing_mm", "angle_deg", "margin_mm", "max_waypoints",
             "approach_mm", "layout", "order", "lead_mm", "min_segment_mm", "join_mm")
PROCESS_KEYS = ("speed_mm_s", "force_n", "approach_speed_mm_s", "retract_speed_mm_s", "travel_speed_mm_s")
TOOL_KEYS = ("tcp_mm", "tcp_rotvec_deg", "payload_kg", "cog_mm", "radius_mm", "length_mm", "pad_mm")

#: Smallest stepover, mm: the zigzag planner rasterises the area in 0.5 mm cells
#: (``planners.GRID_M``); closer lines would fall into the same raster column.
MIN_STEPOVER_MM = 0.5
#: Smallest waypoint spacing, mm (below the reconstruction's noise; the controller
#: blends steps shorter than this anyway).
MIN_SPACING_MM = 0.2
#: Most contact waypoints in one segment (a URScript program of a few hundred kB).
MAX_SEGMENT_WAYPOINTS = 10000
#: Shortest plausible TCP offset from the flange, mm: a force-controlled tool sticks out
#: of the flange by centimetres; 0.1 mm is metres typed as millimetres.
MIN_TCP_MM = 10.0
#: Longest plausible TCP offset and centre of gravity from the flange, mm.
MAX_TCP_MM = 500.0
#: UR5e rated payload, kg.
MAX_PAYLOAD_KG = 5.0
#: Largest lead-in / lead-out arc radius, mm: a lead arc is a few tool widths; one of
#: decimetres would run off any part a UR5e polishes (and costs a long projection).
MAX_LEAD_MM = 50.0
#: Most raw waypoints a planner may lay out for one region before resampling (the
#: estimate from the region's extent, stepover and spacing is checked before any path is
#: built); 100,000 waypoints cost about 0.5 GB while they are projected onto the surface.
MAX_RAW_WAYPOINTS = 100_000


@dataclass(frozen=True, eq=False)
class PlanJob:
    """Everything planning needs: areas in execution order, the tool and the safety limits."""

    areas: tuple[AreaJob, ...]
    tool: ToolSpec
    limits: SafetyLimits


# ------------------------------------------------------------------------------- parsing


def parse_path(d: JobValue, where: str = "path") -> PathSpec:
    """A :class:`PathSpec` from a job file's ``path`` mapping (millimetres, degrees)."""
    d = read_mapping(d, where)
    check_keys(d, PATH_KEYS, where)
    base = PathSpec()
    pattern = d.get("pattern", base.pattern)
    if not isinstance(pattern, str) or pattern not in PLANNERS:
        raise ConfigError(f"{where}.pattern: expected one of {', '.join(PLANNERS)}, got {short(pattern)}")
    stepover = read_length(d, "stepover_mm", where, base.stepover_m / MM)
    if stepover < MIN_STEPOVER_MM * MM:
        raise ConfigError(f"{where}.stepover_mm: expected at least {MIN_STEPOVER_MM:g} mm (the planner's "
                          f"raster cell), got {stepover / MM:g}")
    spacing = read_length(d, "point_spacing_mm", where, base.point_spacing_m / MM)
    if spacing < MIN_SPACING_MM * MM:
        raise ConfigError(f"{where}.point_spacing_mm: expected at least {MIN_SPACING_MM:g} mm, got {spacing / MM:g}")
    angle = d.get("angle_deg")
    margin = d.get("margin_mm")
    mw = d.get("max_waypoints", base.max_waypoints)
    if isinstance(mw, bool) or not isinstance(mw, int) or not 2 <= mw <= MAX_SEGMENT_WAYPOINTS:
        raise ConfigError(f"{where}.max_waypoints: expected an integer in 2..{MAX_SEGMENT_WAYPOINTS}, got {short(mw)}")
    return PathSpec(
        pattern=pattern, stepover_m=stepover, point_spacing_m=spacing,
        angle_rad=None if angle is None else read_angle(d, "angle_deg", where, 0.0),
        margin_m=None if margin is None else read_length(d, "margin_mm", where, 0.0, strict=False),
        max_waypoints=mw, approach_m=read_length(d, "approach_mm", where, base.approach_m / MM),
        layout=_read_choice(d, "layout", where, PATH_LAYOUTS), order=_read_choice(d, "order", where, PATH_ORDERS),
        lead_m=read_number(d, "lead_mm", where, 0.0, strict=False, hi=MAX_LEAD_MM) * MM,
        min_segment_m=read_length(d, "min_segment_mm", where, 0.0, strict=False),
        join_m=read_length(d, "join_mm", where, 0.0, strict=False))


def _read_choice(d: dict, key: str, where: str, choices: tuple[str, ...]) -> str:
    """``d[key]`` as one of ``choices`` (the first when absent)."""
    v = d.get(key, choices[0])
    if not isinstance(v, str) or v not in choices:
        raise ConfigError(f"{where}.{key}: expected one of {', '.join(choices)}, got {short(v)}")
    return v


def parse_process(d: JobValue, where: str = "process") -> ProcessSpec:
    """A :class:`ProcessSpec` from a job file's ``process`` mapping (mm/s, newtons).

    Values are only checked for type and sign here; :func:`cadless.robot.safety.check_process`
    holds them against the safety limits.
    """
    d = read_mapping(d, where)
    check_keys(d, PROCESS_KEYS, where)
    b = ProcessSpec()
    return ProcessSpec(
        speed_m_s=read_number(d, "speed_mm_s", where, b.speed_m_s / MM) * MM,
        force_n=read_number(d, "force_n", where, b.force_n),
        approach_speed_m_s=read_number(d, "approach_speed_mm_s", where, b.approach_speed_m_s / MM) * MM,
        retract_speed_m_s=read_number(d, "retract_speed_mm_s", where, b.retract_speed_m_s / MM) * MM,
        travel_speed_m_s=read_number(d, "travel_speed_mm_s", where, b.travel_speed_m_s / MM) * MM)


def parse_tool(d: JobValue, where: str = "tool") -> ToolSpec:
    """A :class:`ToolSpec` from a job file's ``tool`` mapping.

    ``tcp_mm`` (flange frame, default [0, 0, 100]; its length must be 10..500 mm),
    ``tcp_rotvec_deg`` (rotation vector in degrees, default [0, 0, 0], at most 180 deg),
    ``payload_kg`` (default 0.5, at most the UR5e's 5 kg), ``cog_mm`` (default [0, 0, 50],
    at most 500 mm from the flange), ``radius_mm`` and ``length_mm`` (the tool's cylinder
    along tool z behind the TCP for the collision check; default 20 and 100 mm, the length at
    most the TCP's distance from the flange), ``pad_mm`` (the pad's contact layer, the only
    part of the tool that may touch the part in a contact pass; default 5 mm, less than
    the length).
    """
    d = read_mapping(d, where)
    check_keys(d, TOOL_KEYS, where)
    tcp = np.array(read_vector(d, "tcp_mm", where, 3, (0.0, 0.0, 100.0)))
    rv = np.array(read_vector(d, "tcp_rotvec_deg", where, 3, (0.0, 0.0, 0.0)))
    payload = read_number(d, "payload_kg", where, 0.5, strict=False, hi=MAX_PAYLOAD_KG)
    cog = np.array(read_vector(d, "cog_mm", where, 3, (0.0, 0.0, 50.0)))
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
    radius = read_number(d, "radius_mm", where, 20.0, hi=150.0)
    tool_length = read_number(d, "length_mm", where, min(100.0, length), hi=MAX_TCP_MM)
    if tool_length > length + 1e-6:
        raise ConfigError(f"{where}.length_mm: a tool {tool_length:g} mm long reaches behind the flange (the TCP "
                          f"is {length:g} mm from it)")
    pad = read_number(d, "pad_mm", where, 5.0, hi=tool_length)
    if pad >= tool_length:
        raise ConfigError(f"{where}.pad_mm: a pad {pad:g} mm thick must be thinner than the tool ({tool_length:g} mm)")
    return ToolSpec(make_transform(rotvec_to_matrix(rv * DEG), tcp * MM), payload, cog * MM, radius * MM,
                    tool_length * MM, pad * MM)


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
    n = estimate_raw_waypoints(extent_u_m, extent_v_m, spec)
    if n > limit:
        raise (error or ResourceLimitError)(
            f"{where}: about {n} waypoints over {extent_u_m / MM:.0f} x {extent_v_m / MM:.0f} mm at stepover "
            f"{spec.stepover_m / MM:g} mm and spacing {spec.point_spacing_m / MM:g} mm, more than the {limit} "
            "allowed; raise path.stepover_mm or path.point_spacing_mm, or select a smaller area")
    return n


def plan_job_from(area: JobValue = None, path: JobValue = None, process: JobValue = None,
                  areas: JobValue = None, tool: JobValue = None, limits: JobValue = None) -> PlanJob:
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
    path = read_mapping(path, "path")
    process = read_mapping(process, "process")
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
        a = read_mapping(a, where)
        spec = parse_area(a, where)
        path_where = f"{where}.path" if "path" in a else "path"
        p = parse_path({**path, **read_mapping(a.get("path"), f"{where}.path")}, path_where)
        pr = parse_process({**process, **read_mapping(a.get("process"), f"{where}.process")},
                           f"{where}.process" if "process" in a else "process")
        check_process(pr, lim, f"{where}.process" if "process" in a else "process")
        check_path(p, lim, path_where)
        if spec.mode == "center":
            check_waypoint_budget(max(spec.size_m), min(spec.size_m), p, f"{where} ({spec.describe()})",
                                  error=ConfigError)
        jobs.append(AreaJob(spec, p, pr))
    return PlanJob(tuple(jobs), parse_tool(tool), lim)
