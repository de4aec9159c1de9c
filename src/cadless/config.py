"""The run configuration: typed, frozen dataclasses, loaded from and saved to YAML.

Everything inside is SI (metres, seconds, newtons). The job file (contracts section 5) is
in millimetres at the user boundary and is converted here, in one place.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cadless.errors import ConfigError, InputError
from cadless.fuse.config import FusionConfig
from cadless.fuse.volume import VolumeConfig
from cadless.gaps.config import GapConfig
from cadless.geometry import AxisBox
from cadless.plausibility import PlausibilityConfig
from cadless.safeio import load_yaml, short
from cadless.poses.hybrid import HybridConfig
from cadless.poses.odometry import OdometryConfig
from cadless.poses.source import POSE_SOURCES, PoseOptions
from cadless.segment.workpiece import ExtractionConfig

MM = 1e-3


@dataclass(frozen=True)
class Job:
    """The job file (contracts section 5), with lengths converted to metres.

    ``area``, ``path`` and ``process`` are kept as written (millimetres) for the planner;
    ``working_area`` is the ``cell.working_area`` box in the base frame, metres;
    ``keep_out`` the ``cell.keep_out`` boxes (fixtures, a wall, a second machine: the robot,
    the tool and the camera keep the motion clearance from them), base frame, metres.
    """

    area: dict[str, Any] = field(default_factory=lambda: {"mode": "center", "size_mm": [60, 40]})
    path: dict[str, Any] = field(default_factory=lambda: {"pattern": "zigzag", "stepover_mm": 5,
                                                          "point_spacing_mm": 2})
    process: dict[str, Any] = field(default_factory=lambda: {"speed_mm_s": 20, "force_n": 10})
    working_area: AxisBox | None = None
    keep_out: tuple[AxisBox, ...] = ()
    #: Planning extras (issue 3), raw as written: several areas, the tool, safety limits.
    areas: list[Any] | None = None
    tool: dict[str, Any] | None = None
    limits: dict[str, Any] | None = None

    def plan_job(self) -> Any:
        """The typed planning job (:class:`cadless.toolpath.job.PlanJob`); raises ConfigError."""
        from cadless.toolpath.job import plan_job_from  # start-up: selectors and scipy (0.5-1 s)

        return plan_job_from(self.area, self.path, self.process, self.areas, self.tool, self.limits)

    def to_yaml_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"area": self.area, "path": self.path, "process": self.process}
        cell: dict[str, Any] = {}
        if self.working_area is not None:
            cell["working_area"] = _box_yaml(self.working_area)
        if self.keep_out:
            cell["keep_out"] = [_box_yaml(b) for b in self.keep_out]
        if cell:
            d["cell"] = cell
        for key in ("areas", "tool", "limits"):
            if getattr(self, key) is not None:
                d[key] = getattr(self, key)
        return d


def load_job(path: str | os.PathLike) -> Job:
    """Read and validate a job file.

    Raises
    ------
    ConfigError
        Naming the file and the field: unreadable YAML, unknown top-level keys, a bad
        ``cell.working_area``.
    """
    p = Path(path)
    return job_from_dict(_load_yaml(p, "job file") or {}, str(p))


def job_from_dict(doc: Any, where: str = "job") -> Job:
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping at top level, got {type(doc).__name__}")
    unknown = set(doc) - {"area", "path", "process", "cell", "areas", "tool", "limits"}
    if unknown:
        raise ConfigError(f"{where}: unknown keys {_keys(unknown)}; expected area, path, process, cell, "
                          "areas, tool, limits")
    base = Job()
    kw: dict[str, Any] = {}
    for key in ("area", "path", "process"):
        if key in doc:
            if not isinstance(doc[key], dict):
                raise ConfigError(f"{where} {key}: expected a mapping, got {short(doc[key])}")
            kw[key] = {**getattr(base, key), **doc[key]} if key != "area" else dict(doc[key])
    cell = doc.get("cell") or {}
    if not isinstance(cell, dict):
        raise ConfigError(f"{where} cell: expected a mapping, got {short(cell)}")
    if set(cell) - {"working_area", "keep_out"}:
        raise ConfigError(f"{where} cell: unknown keys {_keys(set(cell) - {'working_area', 'keep_out'})}; "
                          "expected working_area, keep_out")
    wa = cell.get("working_area")
    if wa is not None:
        kw["working_area"] = _box_mm(wa, f"{where} cell.working_area")
    ko = cell.get("keep_out")
    if ko is not None:
        if not isinstance(ko, list) or len(ko) > MAX_KEEP_OUT:
            raise ConfigError(f"{where} cell.keep_out: expected a list of at most {MAX_KEEP_OUT} boxes "
                              f"{{min_mm: [x, y, z], max_mm: [x, y, z]}}, got {short(ko)}")
        kw["keep_out"] = tuple(_box_mm(b, f"{where} cell.keep_out[{i}]") for i, b in enumerate(ko))
    for key in ("areas", "tool", "limits"):
        if doc.get(key) is not None:
            kw[key] = doc[key]
    job = Job(**kw)
    try:
        job.plan_job()  # validate the planning sections now, before any work
    except ConfigError as exc:
        raise ConfigError(f"{where} {exc}") from None
    return job


#: Most keep-out boxes one job may list.
MAX_KEEP_OUT = 50


def _box_yaml(box: AxisBox) -> dict[str, list[float]]:
    # float(): numpy scalars are not plain YAML (yaml.safe_dump refuses np.float64)
    return {"min_mm": [round(float(v) / MM, 3) for v in box.min_m], "max_mm": [round(float(v) / MM, 3) for v in box.max_m]}


def _box_mm(wa: Any, where: str) -> AxisBox:
    if not isinstance(wa, dict) or "min_mm" not in wa or "max_mm" not in wa:
        raise ConfigError(f"{where}: expected {{min_mm: [x, y, z], max_mm: [x, y, z]}}, got {short(wa)}")
    try:
        lo = [float(v) * MM for v in wa["min_mm"]]
        hi = [float(v) * MM for v in wa["max_mm"]]
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: min_mm and max_mm must be 3 numbers each") from None
    if len(lo) != 3 or len(hi) != 3:
        raise ConfigError(f"{where}: min_mm and max_mm must be 3 numbers each")
    try:
        return AxisBox(lo, hi)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a ``cadless run``; saved as ``OUT/config.yaml``."""

    poses: str = "auto"
    fusion: FusionConfig = field(default_factory=FusionConfig)
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    gaps: GapConfig = field(default_factory=GapConfig)
    job: Job = field(default_factory=Job)
    seed: int = 0
    load_threads: int = 2

    @property
    def early_working_volume(self) -> bool:
        """Whether the working volume is inferred from robot poses alongside the imports (the
        hybrid correction is sub-millimetre against the volume's 30 mm margin)."""
        source = POSE_SOURCES.get(self.poses)
        return (source is not None and source.robot_poses and self.job.working_area is None
                and self.extraction.mode != "scene")

    def pose_options(self) -> PoseOptions:
        """What the pose source reads of this configuration."""
        return PoseOptions(self.odometry, self.hybrid, self.seed)

    def check(self) -> RunConfig:
        if self.poses not in POSE_SOURCES:
            raise ConfigError(f"poses: expected one of {', '.join(POSE_SOURCES)}, got {self.poses!r}")
        self.fusion.check()
        self.extraction.check()
        self.odometry.check()
        self.hybrid.check()
        self.plausibility.check()
        self.gaps.check()
        return self

    def to_yaml(self, notes: list[str] | tuple[str, ...] = ()) -> str:
        """The configuration as YAML; ``notes`` become comment lines at the top (why values were chosen)."""
        d = {k: _plain(getattr(self, k)) for k in ("poses", "seed", "load_threads")}
        for k in ("fusion", "volume", "extraction", "odometry", "hybrid", "plausibility", "gaps"):
            d[k] = _plain(getattr(self, k))
        d["job"] = self.job.to_yaml_dict()
        head = "# cadless run configuration (SI units; job section in millimetres as in job files)\n"
        if notes:
            head += "# Chosen from the scan (the values below are the resolved ones; re-running this file\n" \
                    "# reproduces the run):\n" + "".join(f"#   {' '.join(str(n).split())}\n" for n in notes)
        return head + yaml.safe_dump(_plain(d), sort_keys=False)


def run_config_from_dict(doc: Any, where: str = "config") -> RunConfig:
    """Build a :class:`RunConfig` from a mapping such as a saved ``config.yaml``."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping")
    doc = dict(doc)
    job = job_from_dict(doc.pop("job", {}) or {}, f"{where} job")
    cfg = _from_dict(RunConfig, doc, where)
    return dataclasses.replace(cfg, job=job)


def load_run_config(path: str | os.PathLike) -> RunConfig:
    p = Path(path)
    return run_config_from_dict(_load_yaml(p, "config file"), str(p))


def _load_yaml(p: Path, what: str) -> object:
    """The parsed YAML of ``p``; a file that cannot be read is a :class:`ConfigError` too."""
    try:
        return load_yaml(p, what)
    except ConfigError:
        raise
    except InputError as exc:
        raise ConfigError(str(exc)) from None


def _from_dict(cls: type, doc: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(doc) - names
    if unknown:
        raise ConfigError(f"{where}: unknown keys {_keys(unknown)} (known: {sorted(names)})")
    kw = {}
    for key, value in doc.items():
        kw[key] = _coerce(hints[key], value, f"{where}.{key}")
    return cls(**kw)


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {short(value)}")
        return _from_dict(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: {short(value)} does not fit {tp}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {short(value)}")
        args = typing.get_args(tp)
        return tuple(_coerce(args[0] if args else float, v, where) for v in value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {short(value)}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {short(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {short(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {short(value)}")
        return value
    return value


def _plain(obj: Any) -> Any:
    """Plain YAML types: dataclasses to mappings, tuples to lists, numpy scalars to Python."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # a numpy scalar or 0-d array
        return obj.item()
    return obj


def _keys(keys: Any) -> list[str]:
    """Mapping keys as sorted strings for a message (YAML keys may be numbers, None, ...)."""
    return sorted(short(k, 40) if not isinstance(k, str) else short(k, 40)[1:-1] for k in keys)
