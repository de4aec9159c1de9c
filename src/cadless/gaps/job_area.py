"""Where the job's work area is, in space, so that gaps inside it are found first.

A gap is in the work area when one of its elements lies within ``radius_m`` of the area's
selected points, or inside its box:

- ``box`` areas: the job's box itself;
- ``face`` areas: the points the selector finds, and the slab of the workpiece's bounds
  on that side (``margin_m`` deep), so that a face the scan mostly missed still has a
  place;
- ``center``, ``edges``, ``color``: the points the selector finds (nothing when it finds
  none: the area cannot be placed on this reconstruction, and the run says so).

Where the gap's normals are given, an element near a selected point (or in a face's slab)
must also face the same way, within ``max_normal_angle_deg`` (60 deg) of that point's
normal (of the face's direction): a hole on the back face next to a corner of the right
face is not in a right-face work area, though it lies within the radius.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cadless.errors import EmptyRegionError
from cadless.geometry import AxisBox
from cadless.surface import PointSet
from cadless.select.regions import face_directions, top_mask
from cadless.select.registry import select_regions
from cadless.spatial import KDTree
import math

log = logging.getLogger(__name__)

#: How far from the selected points a gap still belongs to the work area, metres: a tool
#: path's stepover (5 mm) plus the gap grid's voxel pair.
DEFAULT_RADIUS_M = 0.01
#: Depth of a face's slab inside the workpiece bounds, metres.
DEFAULT_SLAB_M = 0.01
#: Largest angle between a gap element's normal and the work area's there, degrees: the
#: faces of a prismatic part meet at 90 deg, a curved area turns less within the radius.
MAX_NORMAL_ANGLE_DEG = 60.0


@dataclass(frozen=True, eq=False)
class JobArea:
    """The work area in space (base frame).

    Attributes
    ----------
    labels : tuple of str
        The job's areas (``"face back"``, ``"box"``).
    boxes : tuple of AxisBox
    points_m : (K, 3) float64
        Selected workpiece points.
    radius_m : float
    point_normals : (K, 3) float64 or None
        Normals of ``points_m`` (None: not compared).
    box_dirs : tuple of (3,) float64 or None
        Per box, the outward direction of its face (None: any direction, a ``box`` area).
    max_normal_angle_deg : float
    """

    labels: tuple[str, ...]
    boxes: tuple[AxisBox, ...]
    points_m: np.ndarray
    radius_m: float = DEFAULT_RADIUS_M
    point_normals: np.ndarray | None = None
    box_dirs: tuple[np.ndarray | None, ...] = ()
    max_normal_angle_deg: float = MAX_NORMAL_ANGLE_DEG

    @property
    def empty(self) -> bool:
        return not self.boxes and len(self.points_m) == 0

    def contains(self, points_m: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: which points lie in the work area (and face its way, when ``normals`` (N, 3) are given)."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        n = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        cos_max = math.cos(math.radians(self.max_normal_angle_deg))
        inside = np.zeros(len(p), dtype=bool)
        for k, b in enumerate(self.boxes):
            d = self.box_dirs[k] if k < len(self.box_dirs) else None
            inside |= b.contains(p) & (True if n is None or d is None else n @ d >= cos_max)
        if len(self.points_m) and len(p):
            # Only points within the area points' bounds + the radius can be near one (the
            # frontier spans the whole working volume): the rest skip the nearest-point search.
            pad = self.radius_m * (1.0 + 1e-9) + 1e-12
            lo, hi = self.points_m.min(axis=0) - pad, self.points_m.max(axis=0) + pad
            cand = np.flatnonzero(np.all((p >= lo) & (p <= hi), axis=1))
            if len(cand):
                dist, idx = KDTree(self.points_m).query(p[cand])
                near = dist <= self.radius_m
                if n is not None and self.point_normals is not None:
                    pn = self.point_normals[np.minimum(idx, len(self.point_normals) - 1)]
                    near &= np.einsum("ij,ij->i", n[cand], pn) >= cos_max
                inside[cand[near]] = True
        return inside

    def to_json(self) -> dict:
        return {"labels": list(self.labels), "boxes": [b.to_json() for b in self.boxes],
                "points": int(len(self.points_m)), "radius_m": self.radius_m}


def no_job_area() -> JobArea:
    return JobArea((), (), np.zeros((0, 3)))


def job_area(workpiece: PointSet, plan_job: object, slab_m: float = DEFAULT_SLAB_M) -> JobArea:
    """The work area of every area of a :class:`~cadless.toolpath.job.PlanJob` on a workpiece."""
    labels, boxes, dirs, points, normals = [], [], [], [], []
    for aj in plan_job.areas:  # type: ignore[attr-defined]
        spec = aj.area
        labels.append(spec.label or spec.mode)
        if spec.mode == "box":
            boxes.append(AxisBox(spec.min_m, spec.max_m))
            dirs.append(None)
            continue
        try:
            regions = select_regions(workpiece, spec)
            points += [r.points.points_m for r in regions]
            normals += [r.points.normals for r in regions]
        except EmptyRegionError as exc:
            log.info("job area %s: not on the reconstruction (%s)", labels[-1], exc)
        if spec.mode == "face" and len(workpiece):
            side = ~top_mask(workpiece.normals, spec.top_tolerance_rad) & (workpiece.normals[:, 2] > -0.5)
            face_dirs = face_directions(workpiece, side)
            boxes.append(_face_slab(workpiece, spec.face, face_dirs, slab_m))
            dirs.append(np.array([0.0, 0.0, 1.0]) if spec.face == "top" else
                        np.append(np.asarray(face_dirs[spec.face], float)[:2], 0.0))  # horizontal, unit
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    nrm = np.concatenate(normals) if normals and all(x is not None for x in normals) else None
    return JobArea(tuple(labels), tuple(boxes), pts, point_normals=nrm, box_dirs=tuple(dirs))


def _face_slab(workpiece: PointSet, face: str, dirs: dict[str, np.ndarray], slab_m: float) -> AxisBox:
    """The slab of the workpiece's axis-aligned bounds on one side, ``slab_m`` deep, widened by it."""
    p = workpiece.points_m
    lo, hi = p.min(axis=0) - slab_m, p.max(axis=0) + slab_m
    if face == "top":
        return AxisBox([lo[0], lo[1], hi[2] - 2 * slab_m], hi)
    d = dirs[face]
    axis = int(np.argmax(np.abs(d)))
    lo2, hi2 = lo.copy(), hi.copy()
    if d[axis] > 0:
        lo2[axis] = hi[axis] - 2 * slab_m
    else:
        hi2[axis] = lo[axis] + 2 * slab_m
    return AxisBox(lo2, hi2)
