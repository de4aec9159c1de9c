"""Gap patches: connected pieces of what the scan missed, with area, centre, normal and why.

Three kinds (the ``kind`` field of ``gaps.json``):

``unseen``
    a connected piece of the frontier (:mod:`cadless.gaps.frontier`): no view saw the
    space behind it. ``on: workpiece`` when it lies within the workpiece's bounds (a hole
    in the workpiece surface: the far side, an undercut, the shadow at its foot),
    ``on: surroundings`` elsewhere in the working volume (unseen table or space).
``single_view``, ``grazing``
    a connected piece of the reconstructed workpiece seen by one view only, or only at
    grazing angles (:mod:`cadless.gaps.observed`).

A patch's side (``face``) is named as the job file names faces (contracts section 5):
``top``, ``bottom``, or ``front`` (toward the robot base), ``back``, ``left``, ``right``
as seen from the robot base looking at the workpiece.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.gaps.components import label_points, label_voxels
from cadless.gaps.frontier import Frontier
from cadless.gaps.observed import SurfaceViews

KINDS = ("unseen", "single_view", "grazing")
#: Points kept per patch in ``gaps.json`` (for the report's view and the job-area check).
MAX_PATCH_POINTS = 400
#: A normal within this angle of +z (-z) is a top (bottom) side, degrees.
TOP_ANGLE_DEG = 45.0


@dataclass(frozen=True, eq=False)
class GapPatch:
    """One connected piece of what the scan missed.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    on : str
        ``"workpiece"`` or ``"surroundings"``.
    area_m2 : float
    centre_m : (3,) float64, metres, base frame
        The element of the patch nearest to its area-weighted mean (on the patch).
    normal : (3,) float64, unit
        Area-weighted mean normal, pointing to where a camera must be to see it.
    face : str
        ``top``, ``bottom``, ``front``, ``back``, ``left`` or ``right``.
    points_m : (K, 3) float64
        Up to :data:`MAX_PATCH_POINTS` of its elements, base frame.
    bbox_min_m, bbox_max_m : (3,) float64
        Bounds of all its elements.
    in_job_area : bool
    why : str
        One line for people (``"hole on the back face: no view saw it"``).
    element_ids : (M,) int64
        Its elements (frontier elements for ``unseen``, workpiece points otherwise).
    """

    kind: str
    on: str
    area_m2: float
    centre_m: np.ndarray
    normal: np.ndarray
    face: str
    points_m: np.ndarray
    bbox_min_m: np.ndarray
    bbox_max_m: np.ndarray
    in_job_area: bool
    why: str
    element_ids: np.ndarray

    def to_json(self, patch_id: int) -> dict[str, Any]:
        r = lambda a: [round(float(x), 5) for x in a]  # noqa: E731 - 10 micrometres is plenty
        return {"id": patch_id, "kind": self.kind, "on": self.on, "area_m2": round(self.area_m2, 8),
                "centre_m": r(self.centre_m), "normal": r(self.normal), "face": self.face,
                "in_job_area": self.in_job_area, "why": self.why, "bbox_min_m": r(self.bbox_min_m),
                "bbox_max_m": r(self.bbox_max_m), "points_m": np.round(self.points_m, 5).tolist()}


def face_name(normal: np.ndarray, centre_m: np.ndarray) -> str:
    """Side a normal points to, as the job file names faces (see the module docstring)."""
    n = np.asarray(normal, dtype=np.float64)
    cos_top = math.cos(math.radians(TOP_ANGLE_DEG))
    if n[2] >= cos_top:
        return "top"
    if n[2] <= -cos_top:
        return "bottom"
    c = np.asarray(centre_m, dtype=np.float64)[:2]
    look = c / max(float(np.linalg.norm(c)), 1e-9)          # from the base toward the part
    right = np.array([look[1], -look[0]])
    h = n[:2] / max(float(np.linalg.norm(n[:2])), 1e-12)
    scores = {"front": -h @ look, "back": h @ look, "right": h @ right, "left": -h @ right}
    return max(scores, key=scores.get)


def _summary(points: np.ndarray, normals: np.ndarray, area: np.ndarray, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre (element nearest the weighted mean), mean normal, points kept for display."""
    w = area / max(float(area.sum()), 1e-18)
    mean = w @ points
    centre = points[int(np.argmin(np.linalg.norm(points - mean, axis=1)))]
    n = w @ normals
    norm = float(np.linalg.norm(n))
    n = n / norm if norm > 1e-6 else np.array([0.0, 0.0, 1.0])
    keep = points if len(points) <= MAX_PATCH_POINTS else \
        points[np.sort(rng.choice(len(points), MAX_PATCH_POINTS, replace=False))]
    return centre, n, keep


def _why(kind: str, on: str, face: str, in_job: bool) -> str:
    where = f"the {face} face" if face not in ("top", "bottom") else f"the {face}"
    job = " (in the job's work area)" if in_job else ""
    if kind == "unseen":
        return (f"hole on {where} of the workpiece: no view saw it{job}" if on == "workpiece"
                else f"unseen space on {where} of the surroundings{job}")
    if kind == "single_view":
        return f"{where} of the workpiece seen by one view only{job}"
    return f"{where} of the workpiece seen only at grazing angles{job}"


def components(ids: np.ndarray, labels: np.ndarray, area_m2: np.ndarray, min_area_m2: float) -> list[np.ndarray]:
    """The elements ``ids`` of each component (``labels`` 0..L-1, one per element) whose area
    reaches ``min_area_m2``, in label order (one sort: a scene has thousands of components)."""
    count = int(labels.max()) + 1
    big = np.flatnonzero(np.bincount(labels, weights=area_m2, minlength=count) >= min_area_m2)
    order = np.argsort(labels, kind="stable")
    ends = np.cumsum(np.bincount(labels, minlength=count))
    return [ids[order[(ends[lab - 1] if lab else 0):ends[lab]]] for lab in big]


def frontier_patches(frontier: Frontier, vicinity: Any, in_job: Any, min_area_m2: float,
                     rng: np.random.Generator) -> list[GapPatch]:
    """Unseen patches: connected pieces of the frontier of at least ``min_area_m2``.

    Parameters
    ----------
    frontier : Frontier
    vicinity : callable (N, 3) -> (N,) bool
        Where the workpiece is (elements there make ``on: workpiece`` patches).
    in_job : callable ((N, 3) points, (N, 3) normals) -> (N,) bool
        The job's work area (:meth:`cadless.gaps.job_area.JobArea.contains`); a patch is
        split where it ends.
    min_area_m2 : float
    rng : numpy.random.Generator
    """
    if len(frontier) == 0:
        return []
    near = vicinity(frontier.points_m)
    out = []
    for on, mask in (("workpiece", near), ("surroundings", ~near)):
        ids = np.flatnonzero(mask)
        if len(ids) == 0:
            continue
        job = in_job(frontier.points_m[ids], frontier.normals[ids])
        for in_area in (True, False):  # a patch is split where the job's work area ends
            sub = ids[job == in_area]
            if len(sub) == 0:
                continue
            for el in components(sub, label_voxels(frontier.index[sub]), frontier.area_m2[sub], min_area_m2):
                out.append(_patch("unseen", on, el, frontier.points_m[el], frontier.normals[el],
                                  frontier.area_m2[el], in_area, rng))
    return out


def surface_patches(points_m: np.ndarray, normals: np.ndarray, views: SurfaceViews, grazing_deg: float,
                    cell_m: float, in_job: Any, min_area_m2: float, rng: np.random.Generator) -> list[GapPatch]:
    """Single-view and grazing patches of the reconstructed workpiece (a point is counted once:
    single-view first)."""
    single = views.single_view()
    kinds = (("single_view", single), ("grazing", views.grazing(grazing_deg) & ~single))
    out = []
    for kind, mask in kinds:
        ids = np.flatnonzero(mask)
        if len(ids) == 0:
            continue
        job = in_job(points_m[ids], normals[ids])
        for in_area in (True, False):  # a patch is split where the job's work area ends
            sub = ids[job == in_area]
            if len(sub) == 0:
                continue
            for el in components(sub, label_points(points_m[sub], cell_m), views.area_m2[sub], min_area_m2):
                out.append(_patch(kind, "workpiece", el, points_m[el], normals[el], views.area_m2[el], in_area, rng))
    return out


def _patch(kind: str, on: str, ids: np.ndarray, points: np.ndarray, normals: np.ndarray, area: np.ndarray,
           job: bool, rng: np.random.Generator) -> GapPatch:
    centre, n, keep = _summary(points, normals, area, rng)
    face = face_name(n, centre)
    return GapPatch(kind, on, float(area.sum()), centre, n, face, keep, points.min(axis=0), points.max(axis=0),
                    job, _why(kind, on, face, job), ids)
