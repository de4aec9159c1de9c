"""Pass modifiers: the passes of an area -> passes (noether's tool-path modifiers on a list).

Where :mod:`cadless.toolpath.modifiers` maps one pass to one pass, these take the contact
passes of an area as a list: :class:`OrderPasses` (nearest neighbour, then 2-opt, each pass
run either way unless the raster order forbids it), :class:`JoinClose` (consecutive passes
whose end and start are close become one), :class:`MinSegmentLength` (short passes
dropped). Each is a small frozen dataclass called on a ``list[ToolPath]`` of contact-only
passes (before speeds, orientation and approach are attached); :data:`PASS_MODIFIERS` is
the registry. Running one twice gives the result of running it once (tested).

The 2-opt is hand-written (a dozen lines on at most a few hundred passes): the TSP
libraries (OR-Tools, python-tsp) solve closed tours of fixed nodes, not open paths of
reversible segments, and would be a large dependency for this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Callable
from typing import Protocol

import numpy as np

from cadless.toolpath.types import ToolPath


class PassModifier(Protocol):
    def __call__(self, paths: list[ToolPath]) -> list[ToolPath]: ...


def _ends(paths: list[ToolPath]) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) first and (K, 3) last waypoints of the passes."""
    return np.array([p.positions_m[0] for p in paths]), np.array([p.positions_m[-1] for p in paths])


def travel_m(paths: list[ToolPath]) -> float:
    """Straight-line distance from each pass's last waypoint to the next one's first, metres."""
    if len(paths) < 2:
        return 0.0
    a, b = _ends(paths)
    return float(np.linalg.norm(b[:-1] - a[1:], axis=1).sum())


def reversed_pass(p: ToolPath) -> ToolPath:
    """The pass run backwards; approach/retract and the touch-stop speed keep their roles.

    Works on contact-only passes and on finished ones (first and last waypoint approach and
    retract).
    """
    q = p.subset(np.arange(len(p))[::-1])
    kind = q.kind.copy()
    kind[0], kind[-1] = p.kind[0], p.kind[-1]
    speed = p.speed_m_s[::-1].copy()
    if len(p) >= 2:
        speed[0], speed[-1] = p.speed_m_s[0], p.speed_m_s[-1]
        speed[1], speed[-2] = p.speed_m_s[1], p.speed_m_s[-2]
    return q.with_(kind=kind, speed_m_s=speed)


@dataclass(frozen=True)
class OrderPasses:
    """Order the passes to shorten the free travel between them.

    Nearest neighbour from the first pass, then 2-opt moves (reverse a run of passes, each
    run backwards) while one shortens the travel. With ``reverse`` False (the raster
    order: every line in the same direction) no pass is run backwards and only the nearest
    neighbour order is used.
    """

    reverse: bool = True
    max_rounds: int = 200

    def __call__(self, paths: list[ToolPath]) -> list[ToolPath]:
        if len(paths) <= 1:
            return list(paths)
        first, last = _ends(paths)
        order, flip = self._nearest(first, last)
        if self.reverse:
            order, flip = self._two_opt(first, last, order, flip)
        return [reversed_pass(paths[k]) if f else paths[k] for k, f in zip(order, flip)]

    def _nearest(self, first: np.ndarray, last: np.ndarray) -> tuple[list[int], list[bool]]:
        """Nearest neighbour from pass 0: (order, run backwards) of every pass."""
        left = np.ones(len(first), bool)
        left[0] = False
        order, flip = [0], [False]
        while left.any():
            end = first[order[-1]] if flip[-1] else last[order[-1]]
            d_start = np.where(left, np.linalg.norm(first - end, axis=1), np.inf)
            d_end = np.where(left, np.linalg.norm(last - end, axis=1), np.inf) if self.reverse else np.full(len(left),
                                                                                                             np.inf)
            k = int(np.argmin(np.minimum(d_start, d_end)))
            order.append(k)
            flip.append(bool(d_end[k] < d_start[k]))
            left[k] = False
        return order, flip

    def _two_opt(self, first: np.ndarray, last: np.ndarray, order: list[int], flip: list[bool]
                 ) -> tuple[list[int], list[bool]]:
        """Open-path 2-opt: reverse the passes ``i .. j`` (each run backwards) while that pays.

        The change of travel of every move at once: the links into ``i`` and out of ``j`` are
        replaced by ``end(i - 1) -> end(j)`` and ``start(i) -> start(j + 1)`` (no link before
        the first pass or after the last one).
        """
        n = len(order)
        order, flip = np.array(order), np.array(flip)
        for _ in range(self.max_rounds):
            a = np.where(flip[:, None], last[order], first[order])
            b = np.where(flip[:, None], first[order], last[order])
            link = np.linalg.norm(b[:-1] - a[1:], axis=1)                     # end(k) -> start(k + 1)
            into = np.r_[0.0, link]                                            # the link into pass i
            out = np.r_[link, 0.0]                                             # the link out of pass j
            bb = np.zeros((n, n))
            bb[1:] = np.linalg.norm(b[:-1, None, :] - b[None, :, :], axis=2)   # end(i - 1) -> end(j)
            aa = np.zeros((n, n))
            aa[:, :-1] = np.linalg.norm(a[:, None, :] - a[None, 1:, :], axis=2)  # start(i) -> start(j + 1)
            delta = bb + aa - into[:, None] - out[None, :]
            delta[np.tril_indices(n, -1)] = np.inf                             # j >= i
            delta[0, n - 1] = np.inf                                           # all backwards: the same travel
            i, j = np.unravel_index(int(np.argmin(delta)), delta.shape)
            if delta[i, j] >= -1e-9:
                break
            order[i:j + 1], flip[i:j + 1] = order[i:j + 1][::-1].copy(), ~flip[i:j + 1][::-1]
        return order.tolist(), flip.tolist()


@dataclass(frozen=True)
class JoinClose:
    """Join consecutive passes whose end and start are within ``distance_m`` (noether's join).

    The gap is bridged in contact by waypoints ``spacing_m`` apart on the straight line,
    projected onto the surface by ``project`` (a callable on a pass; the join is skipped where
    projection drops any of them: no surface there) and only where the surface normal turns
    by at most ``max_turn_rad`` across the gap and the joined pass keeps at most
    ``max_waypoints`` waypoints.
    """

    distance_m: float
    spacing_m: float
    project: Callable[[ToolPath], ToolPath] | None = None
    max_turn_rad: float = math.radians(10.0)
    max_waypoints: int = 1000

    def __call__(self, paths: list[ToolPath]) -> list[ToolPath]:
        if self.distance_m <= 0 or len(paths) < 2:
            return list(paths)
        out = [paths[0]]
        for p in paths[1:]:
            joined = self._join(out[-1], p)
            if joined is None:
                out.append(p)
            else:
                out[-1] = joined
        return out

    def _join(self, a: ToolPath, b: ToolPath) -> ToolPath | None:
        pa, pb = a.positions_m[-1], b.positions_m[0]
        gap = float(np.linalg.norm(pb - pa))
        if gap > self.distance_m or float(a.normals[-1] @ b.normals[0]) < math.cos(self.max_turn_rad):
            return None
        k = int(math.ceil(gap / self.spacing_m - 1e-9))
        t = np.linspace(0.0, 1.0, k + 1)[1:-1, None]
        bridge = ToolPath.contact_only(pa + t * (pb - pa), a.normals[-1] + t * (b.normals[0] - a.normals[-1]), a.label)
        if len(bridge) and self.project is not None:
            projected = self.project(bridge)
            if len(projected) < len(bridge):
                return None
            bridge = projected
        if len(a) + len(bridge) + len(b) > self.max_waypoints:
            return None
        parts = [a, bridge, b]
        return ToolPath(np.vstack([x.positions_m for x in parts]), np.vstack([x.normals for x in parts]),
                        np.concatenate([x.speed_m_s for x in parts]), np.concatenate([x.force_n for x in parts]),
                        np.concatenate([x.kind for x in parts]).astype(np.int8), None, a.label)


@dataclass(frozen=True)
class MinSegmentLength:
    """Drop passes shorter than ``length_m`` in contact (the longest is kept if none is left)."""

    length_m: float

    def __call__(self, paths: list[ToolPath]) -> list[ToolPath]:
        if self.length_m <= 0 or not paths:
            return list(paths)
        kept = [p for p in paths if p.length_m() >= self.length_m]
        return kept or [max(paths, key=lambda p: p.length_m())]


#: Pass modifiers by name; a new one is one new entry.
PASS_MODIFIERS: dict[str, type] = {
    "order": OrderPasses,
    "join": JoinClose,
    "min_segment_length": MinSegmentLength,
}

__all__ = ["PASS_MODIFIERS", "JoinClose", "MinSegmentLength", "OrderPasses", "PassModifier", "reversed_pass",
           "travel_m"]
