"""Modifiers: tool path -> tool path (style guide, convention 9).

Each modifier is a small frozen dataclass with its parameters, called on a
:class:`~cadless.toolpath.types.ToolPath`; :data:`MODIFIERS` is the registry. Running a
modifier twice gives the same result as running it once (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cadless.geometry import rotations_from_tool_z
from cadless.spatial import KDTree
from cadless.surface import PointSet
from cadless.toolpath.job import ProcessSpec
from cadless.toolpath.types import APPROACH, CONTACT, RETRACT, ToolPath, reference_x

#: Turning angle above which a waypoint is a corner that resampling keeps.
CORNER_RAD = math.radians(30.0)


class Modifier(Protocol):
    def __call__(self, path: ToolPath) -> ToolPath: ...


class SurfaceIndex:
    """Nearest-neighbour access to the reconstructed surface (points with normals)."""

    def __init__(self, surface: PointSet):
        self.surface = surface
        self.tree = KDTree(surface.points_m)

    def neighbours(self, q: np.ndarray, radius_m: float, k: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """(Q, k) indices and a (Q, k) validity mask of the points within ``radius_m``."""
        d, idx = self.tree.query(q, k=min(k, len(self.surface)), distance_upper_bound=radius_m)
        d, idx = np.atleast_2d(d), np.atleast_2d(idx)
        ok = np.isfinite(d)
        return np.where(ok, idx, 0), ok


@dataclass(frozen=True, eq=False)
class ProjectToSurface:
    """Snap contact waypoints onto the reconstructed surface, with smoothed normals.

    For each waypoint: the smoothed normal is the mean normal of the surface points within
    ``normal_radius_m`` whose normals agree with the waypoint's (within ``agree_rad``, so
    a neighbouring face does not bend it); the waypoint moves along that normal to the
    centroid of the agreeing points within ``position_radius_m`` (a local plane fit that
    averages the depth noise). Waypoints with no surface nearby are dropped.
    """

    surface: SurfaceIndex
    position_radius_m: float = 0.003
    normal_radius_m: float = 0.004
    agree_rad: float = math.radians(30.0)
    iterations: int = 2

    def __call__(self, path: ToolPath) -> ToolPath:
        c = path.contact
        if not c.any():
            return path
        p, n = path.positions_m[c].copy(), path.normals[c].copy()
        keep = np.ones(len(p), bool)
        pts, nrm = self.surface.surface.points_m, self.surface.surface.normals
        cos_agree = math.cos(self.agree_rad)
        for _ in range(self.iterations):
            idx, ok = self.surface.neighbours(p, max(self.normal_radius_m, self.position_radius_m))
            nb_n = nrm[idx]
            agree = ok & (np.einsum("qkj,qj->qk", nb_n, n) >= cos_agree)
            dist = np.linalg.norm(pts[idx] - p[:, None, :], axis=2)
            wn = agree & (dist <= self.normal_radius_m)
            new_n = (nb_n * wn[..., None]).sum(1)
            good = wn.sum(1) >= 3
            new_n[good] /= np.linalg.norm(new_n[good], axis=1, keepdims=True)
            n = np.where(good[:, None], new_n, n)
            wp = agree & (dist <= self.position_radius_m)
            cnt = wp.sum(1)
            ctr = (pts[idx] * wp[..., None]).sum(1) / np.maximum(cnt, 1)[:, None]
            offs = np.einsum("qj,qj->q", ctr - p, n)
            p = np.where((cnt >= 3)[:, None], p + offs[:, None] * n, p)
            keep &= good & (cnt >= 3)
        pos, nn = path.positions_m.copy(), path.normals.copy()
        pos[c], nn[c] = p, n
        drop = np.zeros(len(path), bool)
        drop[np.flatnonzero(c)[~keep]] = True
        return path.with_(positions_m=pos, normals=nn).subset(~drop)


@dataclass(frozen=True, eq=False)
class SmoothNormals:
    """Average the normals of contact waypoints over ``window_m`` of path length (Gaussian).

    Removes the waypoint-to-waypoint jitter of reconstructed normals that a wrist near a
    singularity would turn into fast joint motion. Idempotent only approximately (a
    smoothing filter); the plan applies it once.
    """

    window_m: float = 0.006

    def __call__(self, path: ToolPath) -> ToolPath:
        c = np.flatnonzero(path.contact)
        if len(c) < 3 or self.window_m <= 0:
            return path
        p, n = path.positions_m[c], path.normals[c]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        sigma = self.window_m / 2
        w = np.exp(-0.5 * ((s[:, None] - s[None, :]) / sigma) ** 2)
        w[np.abs(s[:, None] - s[None, :]) > self.window_m] = 0.0
        sm = w @ n
        sm /= np.linalg.norm(sm, axis=1, keepdims=True)
        nn = path.normals.copy()
        nn[c] = sm
        return path.with_(normals=nn)


@dataclass(frozen=True, eq=False)
class Resample:
    """Uniform spacing along the contact path, keeping corners; bounds the waypoint count.

    Waypoints closer than a quarter of the spacing are merged first (no near-duplicates);
    each stretch between corners (turns above 30 degrees) is divided into equal steps of
    at most ``spacing_m``. If that gives more than ``max_waypoints``, the spacing grows
    until it fits. Normals are interpolated with the positions.
    """

    spacing_m: float
    max_waypoints: int = 1000

    def __call__(self, path: ToolPath) -> ToolPath:
        c = path.contact
        p, n = path.positions_m[c], path.normals[c]
        if len(p) < 2:
            return path
        keep = [0]
        for i in range(1, len(p)):
            if np.linalg.norm(p[i] - p[keep[-1]]) >= self.spacing_m / 4:
                keep.append(i)
        if len(keep) > 1 and np.linalg.norm(p[-1] - p[keep[-1]]) > 0 and keep[-1] != len(p) - 1:
            keep[-1] = len(p) - 1
        p, n = p[keep], n[keep]
        if len(p) < 2:
            return path.subset(np.flatnonzero(c)[:1])
        corners = [0] + [i for i in range(1, len(p) - 1) if _turn(p, i) > CORNER_RAD] + [len(p) - 1]
        spacing = self.spacing_m
        for _ in range(20):
            out_p, out_n = self._resample(p, n, corners, spacing)
            if len(out_p) <= self.max_waypoints:
                break
            spacing *= 1.1 * len(out_p) / self.max_waypoints
        out_n /= np.linalg.norm(out_n, axis=1, keepdims=True)
        return ToolPath.contact_only(out_p, out_n, path.label).with_(
            speed_m_s=np.full(len(out_p), path.speed_m_s[c][0]), force_n=np.full(len(out_p), path.force_n[c][0]))

    @staticmethod
    def _resample(p: np.ndarray, n: np.ndarray, corners: list[int], spacing: float) -> tuple[np.ndarray, np.ndarray]:
        out_p, out_n = [p[:1]], [n[:1]]
        for a, b in zip(corners[:-1], corners[1:]):
            seg = p[a:b + 1]
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
            k = max(1, int(math.ceil(s[-1] / spacing - 1e-9)))
            t = np.linspace(0.0, s[-1], k + 1)[1:]
            out_p.append(np.column_stack([np.interp(t, s, seg[:, d]) for d in range(3)]))
            out_n.append(np.column_stack([np.interp(t, s, n[a:b + 1, d]) for d in range(3)]))
        return np.vstack(out_p), np.vstack(out_n)


def _turn(p: np.ndarray, i: int) -> float:
    a, b = p[i] - p[i - 1], p[i + 1] - p[i]
    cos = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-15)
    return math.acos(max(-1.0, min(1.0, cos)))


@dataclass(frozen=True, eq=False)
class AttachProcess:
    """Speed and force on every contact waypoint; the first one (touch-stop) at approach speed."""

    process: ProcessSpec

    def __call__(self, path: ToolPath) -> ToolPath:
        c = path.contact
        speed = np.where(c, self.process.speed_m_s, path.speed_m_s)
        first = np.flatnonzero(c)[:1]
        speed[first] = self.process.approach_speed_m_s
        force = np.where(c, self.process.force_n, 0.0)
        return path.with_(speed_m_s=speed, force_n=force)


@dataclass(frozen=True, eq=False)
class Orient:
    """TCP orientation: tool z against the smoothed outward normal, tool x near one reference.

    The reference (base +x, or base -z for a face looking along +-x) is chosen once per
    pass, so the wrist does not spin at the zigzag turns.
    """

    def __call__(self, path: ToolPath) -> ToolPath:
        z = -path.normals
        ref = reference_x(z.mean(axis=0))
        return path.with_(rotations=rotations_from_tool_z(z, ref))


@dataclass(frozen=True, eq=False)
class ApproachRetract:
    """Add a pose ``distance_m`` above the first and the last contact waypoint (force 0).

    The approach pose is reached in free motion at ``travel_speed_m_s``; the retract pose
    at ``retract_speed_m_s``. A path that has them already is returned unchanged.
    """

    distance_m: float
    travel_speed_m_s: float
    retract_speed_m_s: float

    def __call__(self, path: ToolPath) -> ToolPath:
        if len(path) == 0 or path.kind[0] == APPROACH or path.rotations is None:
            return path
        c = np.flatnonzero(path.contact)
        a, b = c[0], c[-1]
        pa = path.positions_m[a] + self.distance_m * path.normals[a]
        pb = path.positions_m[b] + self.distance_m * path.normals[b]
        return ToolPath(
            np.vstack([pa, path.positions_m, pb]),
            np.vstack([path.normals[a], path.normals, path.normals[b]]),
            np.concatenate([[self.travel_speed_m_s], path.speed_m_s, [self.retract_speed_m_s]]),
            np.concatenate([[0.0], path.force_n, [0.0]]),
            np.concatenate([[APPROACH], path.kind, [RETRACT]]).astype(np.int8),
            np.concatenate([path.rotations[a:a + 1], path.rotations, path.rotations[b:b + 1]]),
            path.label, path.tags)


@dataclass(frozen=True, eq=False)
class LeadArcs:
    """Lead-in and lead-out arcs: a quarter circle of ``radius_m`` on the surface at each end.

    The lead-in ends at the pass's first contact waypoint, tangent to its first step; the
    lead-out starts at the last one, tangent to its last step. Both lie in the tangent plane
    there, curving towards the side of the pass's body (into the area, where the next lines
    run), are ``spacing_m`` apart and are projected onto the surface by ``project``; an arc
    that leaves the surface (projection drops a waypoint) is not added. So the touch-down
    (the first waypoint of the arc, ``radius_m`` before the pass and ``radius_m`` to its side)
    and the lift-off happen off the pass, with the tool already moving along it (noether's
    lead-in / lead-out modifiers, on the surface because the pass is under force control).
    A pass that has its arcs (tagged :data:`LEAD_TAG`) is returned unchanged.
    """

    radius_m: float
    spacing_m: float
    project: Modifier | None = None

    def __call__(self, path: ToolPath) -> ToolPath:
        if self.radius_m <= 0 or LEAD_TAG in path.tags or path.contact.sum() < 2 or not path.contact.all():
            return path
        p, n = path.positions_m, path.normals
        k = self.points_per_arc()
        theta = np.linspace(-0.5 * math.pi, 0.0, k + 1)[:-1]            # lead-in angles, the pass start excluded
        lead_in = self._arc(p[0], n[0], p[1] - p[0], p.mean(axis=0) - p[0], theta)
        lead_out = self._arc(p[-1], n[-1], p[-1] - p[-2], p.mean(axis=0) - p[-1], -theta[::-1])
        parts = [x for x in (lead_in, path, lead_out) if x is not None]
        return ToolPath.contact_only(np.vstack([x.positions_m for x in parts]), np.vstack([x.normals for x in parts]),
                                     path.label).with_(tags=path.tags + (LEAD_TAG,))

    def points_per_arc(self) -> int:
        """Waypoints each arc adds (0 without arcs)."""
        if self.radius_m <= 0:
            return 0
        return max(2, int(math.ceil(0.5 * math.pi * self.radius_m / self.spacing_m)))

    def _arc(self, p0: np.ndarray, n0: np.ndarray, step: np.ndarray, inward: np.ndarray, theta: np.ndarray
             ) -> ToolPath | None:
        t = step - (step @ n0) * n0
        if np.linalg.norm(t) < 1e-9:
            return None
        t /= np.linalg.norm(t)
        b = np.cross(n0, t)
        side = 1.0 if float(inward @ b) >= 0 else -1.0
        centre = p0 + side * self.radius_m * b
        q = centre + self.radius_m * (-side * np.cos(theta)[:, None] * b + np.sin(theta)[:, None] * t)
        arc = ToolPath.contact_only(q, np.tile(n0, (len(q), 1)))
        if self.project is not None:
            arc = self.project(arc)
        return arc if len(arc) == len(theta) else None


#: Tag of a pass that has its lead arcs (:attr:`ToolPath.tags`; the modifier is idempotent).
LEAD_TAG = "leads"


#: Modifiers by name; a new one is one new entry.
MODIFIERS: dict[str, type] = {
    "project": ProjectToSurface,
    "resample": Resample,
    "smooth_normals": SmoothNormals,
    "process": AttachProcess,
    "orient": Orient,
    "approach_retract": ApproachRetract,
    "lead": LeadArcs,
}

__all__ = ["CONTACT", "MODIFIERS", "AttachProcess", "ApproachRetract", "LeadArcs", "Modifier", "Orient",
           "ProjectToSurface", "Resample", "SmoothNormals", "SurfaceIndex"]
