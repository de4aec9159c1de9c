"""The types of area selection: a selected :class:`Region`, the :class:`Selector` protocol and
the :class:`SelectorEntry` a selector is registered with (:mod:`cadless.select.registry`).

Planners take a :class:`Region` (:mod:`cadless.toolpath.planners`); this module imports no
selector, so they need no more than it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cadless.jobspec import AreaSpec, JobValue, OptionValue
from cadless.surface import PointSet


@dataclass(frozen=True, eq=False)
class Region:
    """A selected piece of the workpiece surface.

    Attributes
    ----------
    points : PointSet
        Selected surface points (base frame, metres) with outward normals and colours.
    label : str
        ``"center"``, ``"face front"``, ``"color[1]"``, ``"edges[3]"``, for messages.
    polyline_m : (K, 3) float64 or None
        For edges: the ordered points along the edge (base frame, metres).
    """

    points: PointSet
    label: str
    polyline_m: np.ndarray | None = None

    @property
    def mean_normal(self) -> np.ndarray:
        n = self.points.normals.mean(axis=0)
        return n / max(np.linalg.norm(n), 1e-12)


class Selector(Protocol):
    """The workpiece and an area spec -> the selected regions (raises EmptyRegionError if none)."""

    def __call__(self, workpiece: PointSet, spec: AreaSpec) -> list[Region]: ...


#: A mode's job-file reader: ``(area mapping, where) -> AreaSpec fields`` in SI units
#: (names that are no :class:`AreaSpec` field become its ``options``).
AreaParser = Callable[[dict[str, JobValue], str], dict[str, OptionValue]]


@dataclass(frozen=True)
class SelectorEntry:
    """A registered area mode.

    Attributes
    ----------
    select : Selector
    keys : tuple of str
        The job-file keys of the mode (besides ``mode``, ``label``, ``path``, ``process``).
    parse : AreaParser or None
        Reads those keys (millimetres, degrees) into SI values; None: the mode has none.
    describe : callable or None
        ``AreaSpec -> str``: the mode and its values in job-file units, for messages.
    planner : str or None
        The planner the mode always uses (``edges``, ``polyline``: ``edge``); None: the
        job's ``path.pattern``.
    sharp : bool
        Its regions follow a sharp edge (``edges``): the waypoints are projected onto the
        surface and smoothed over narrower neighbourhoods, not to round the corner off.
    """

    select: Selector
    keys: tuple[str, ...] = ()
    parse: AreaParser | None = None
    describe: Callable[[AreaSpec], str] | None = None
    planner: str | None = None
    sharp: bool = False
