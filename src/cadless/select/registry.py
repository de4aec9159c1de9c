"""The area-mode registry: ``area: {mode: NAME, ...}`` in a job picks a selector.

:data:`SELECTORS` maps a mode to its :class:`~cadless.select.types.SelectorEntry` (the
selector, its job-file keys and their reader, its description, the planner it forces).
The built-in modes are those of :mod:`cadless.select.modes`; a new mode is one new file
(a selector and, if it has keys, their reader) plus one :func:`register_selector` line.
:func:`parse_area` reads a job's area mapping through the registry, :func:`select_regions`
runs the mode.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

from cadless.errors import ConfigError, EmptyRegionError
from cadless.jobspec import AreaSpec, JobValue, check_keys, read_mapping
from cadless.safeio import short
from cadless.select.modes import BUILTIN
from cadless.select.types import AreaParser, Region, Selector, SelectorEntry
from cadless.surface import PointSet

#: Area modes by name (contracts section 5, plus registered ones).
SELECTORS: dict[str, SelectorEntry] = dict(BUILTIN)
_FIELDS = frozenset(f.name for f in fields(AreaSpec)) - {"mode", "label", "options", "description"}


def register_selector(name: str, select: Selector, keys: tuple[str, ...] = (), parse: AreaParser | None = None,
                      describe: Callable[[AreaSpec], str] | None = None, planner: str | None = None,
                      sharp: bool = False) -> None:
    """Register area mode ``name`` (see :class:`~cadless.select.types.SelectorEntry`)."""
    SELECTORS[name] = SelectorEntry(select, tuple(keys), parse, describe, planner, sharp)


def parse_area(d: JobValue, where: str = "area") -> AreaSpec:
    """An :class:`AreaSpec` from a job file's ``area`` mapping (millimetres, degrees).

    Raises
    ------
    ConfigError
        Naming the field: an unknown mode or key, or a bad value.
    """
    d = read_mapping(d, where)
    mode = d.get("mode", "center")
    if not isinstance(mode, str) or mode not in SELECTORS:
        raise ConfigError(f"{where}.mode: expected one of {', '.join(SELECTORS)}, got {short(mode)}")
    entry = SELECTORS[mode]
    check_keys(d, ("mode", "label", "path", "process") + entry.keys, where)
    label = d.get("label", mode)
    if not isinstance(label, str) or len(label) > 80:
        raise ConfigError(f"{where}.label: expected a string of at most 80 characters, got {short(label)}")
    values = entry.parse(d, where) if entry.parse is not None else {}
    options = tuple(sorted((k, v) for k, v in values.items() if k not in _FIELDS))
    spec = AreaSpec(mode=mode, label=label, options=options, **{k: v for k, v in values.items() if k in _FIELDS})
    return replace(spec, description=entry.describe(spec)) if entry.describe is not None else spec


def planner_of(spec: AreaSpec, pattern: str) -> str:
    """The planner an area is covered with: the one its mode forces, else the job's ``pattern``."""
    entry = SELECTORS.get(spec.mode)
    return entry.planner if entry is not None and entry.planner else pattern


def follows_sharp_edge(spec: AreaSpec) -> bool:
    """Whether the area's regions follow a sharp edge (:attr:`SelectorEntry.sharp`)."""
    entry = SELECTORS.get(spec.mode)
    return entry is not None and entry.sharp


def select_regions(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """Run the selector of ``spec.mode``.

    Raises
    ------
    EmptyRegionError
        When nothing matches; the message names the mode, its parameters and what was found.
    """
    if len(workpiece) == 0:
        raise EmptyRegionError(f"area {spec.describe()}: the workpiece has no points")
    return SELECTORS[spec.mode].select(workpiece, spec)
