"""Ground truth for what a scan missed: reachable-visible coverage and gap detection.

``reachable_views``
    a dense set of camera poses around the part that the UR5e reaches (inverse
    kinematics, joint limits, singularities, table clearance): elevations 5-89 deg,
    every 15 deg of azimuth, three distances beyond the sensor's minimum range, four
    camera rolls, all looking at the part's centre. The true surface that *any* of them
    (or a view of the scan itself) sees is the *reachable-visible* surface: what a rescan
    could possibly add.
``reachable_coverage``
    the share of the reachable-visible true surface within ``threshold_m`` (2 mm) of the
    reconstruction (as ``cadless evaluate``'s ``coverage_within_2mm``, on that larger set).
``gap_detection``
    the truly unobserved workpiece surface (true surface no true view saw, the face on
    the table excluded) against the reported ``unseen`` workpiece patches:

    - *recall*: the share of the unobserved true area that is reported: within two grid
      voxels of a reported frontier element, or hidden behind one (the straight line
      from it to its nearest reported element crosses only unseen voxels: the patch is
      the opening of the unseen pocket it lies in, an undercut's or a shadow's);
    - *false share*: the share of the reported area (by element) whose nearest true
      surface, within two voxels, was in fact observed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import UnreachableError
from cadless.evaluate.distance import CameraView, load_cad, read_truth, visible_mask
from cadless.geometry import look_at, make_transform, rotvec_to_matrix
from cadless.gaps.space import UNKNOWN
from cadless.robot.clearance import UR5E_BASE_RADIUS_M, distance_to_base_m
from cadless.scan.scanpath import plan_robot_poses
from cadless.spatial import KDTree


@dataclass(frozen=True)
class ReachableViewConfig:
    """The dense view set of :func:`reachable_views` (degrees and metres)."""

    elevations_deg: tuple[float, ...] = (5, 12, 19, 26, 33, 40, 47, 54, 61, 68, 75, 82, 89)
    azimuth_step_deg: float = 15.0
    standoff_margins_m: tuple[float, ...] = (0.07, 0.17, 0.3)
    rolls_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    table_clearance_m: float = 0.05


def _through_base(eye: np.ndarray, target: np.ndarray) -> bool:
    """Whether the line of sight from ``eye`` to ``target`` passes through the robot's base."""
    pts = eye + np.linspace(0.0, 1.0, 50)[:, None] * (np.asarray(target) - eye)
    return bool((distance_to_base_m(pts) < UR5E_BASE_RADIUS_M).any())


def reachable_views(centre_m: np.ndarray, half_extent_m: float, camera: Any, cam2flange: np.ndarray,
                    range_m: tuple[float, float], max_incidence_deg: float = 75.0,
                    cfg: ReachableViewConfig = ReachableViewConfig(), checker: Any = None) -> list[CameraView]:
    """Camera views around ``centre_m`` that the UR5e reaches (see the module docstring).

    ``checker`` (a :class:`~cadless.robot.clearance.CollisionChecker`) refuses views that
    collide, as view planning does; a view whose line of sight to the centre crosses the
    robot's own base is left out.
    """
    out = []
    for el in cfg.elevations_deg:
        for az in np.arange(0.0, 360.0, cfg.azimuth_step_deg):
            e, a = math.radians(el), math.radians(az)
            d = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
            for m in cfg.standoff_margins_m:
                eye = np.asarray(centre_m) + (range_m[0] + m + half_extent_m) * d
                up = np.array([0.0, 0.0, 1.0]) if el < 85 else np.array([math.cos(a), math.sin(a), 0.0])
                base = look_at(eye, centre_m, up)
                for r in cfg.rolls_deg:
                    cam = base @ make_transform(rotvec_to_matrix([0.0, 0.0, math.radians(r)]))
                    if _through_base(eye, centre_m):
                        continue
                    try:
                        q = plan_robot_poses(cam[None], cam2flange, table_clearance_m=cfg.table_clearance_m)
                    except UnreachableError:
                        continue
                    if checker is not None and checker.pose_reason(q.joints_rad[0]) is not None:
                        continue
                    out.append(CameraView.from_intrinsics(cam, camera, range_m[0], range_m[1], max_incidence_deg))
                    break  # one reachable roll per position is enough for visibility (the image is near square)
    return out


@dataclass(frozen=True, eq=False)
class TruthSurface:
    """True surface samples with what the scan's own views and the reachable views see."""

    points_m: np.ndarray
    normals: np.ndarray
    candidate: np.ndarray      # not the face resting on the table
    observed: np.ndarray       # seen by a true view of the scan
    reachable: np.ndarray      # seen by a reachable view or a true view
    spacing_m: float


def truth_surface(truth_dir: str | Path, reachable: list[CameraView] | None, spacing_m: float = 0.001,
                  rng: Any = 0) -> TruthSurface:
    """Sample the true workpiece and test it against the scan's true views and ``reachable``."""
    truth = read_truth(truth_dir)
    cad = load_cad(truth.stl_path)
    s, n = cad.sample_surface(spacing_m, np.random.default_rng(rng))
    observed = visible_mask(cad, s, n, truth.views, (truth.table,))
    reach = observed.copy()
    if reachable:
        reach |= visible_mask(cad, s, n, reachable, (truth.table,))
    h = truth.table.height_of(s)
    flat = np.abs(n @ np.asarray(truth.table.normal)) >= math.cos(math.radians(10.0))
    candidate = (h >= -5e-4) & ~((h < 5e-4) & flat)
    return TruthSurface(s, n, candidate, observed & candidate, reach & candidate, spacing_m)


def reachable_coverage(points_m: np.ndarray, surface: TruthSurface, threshold_m: float = 0.002) -> dict[str, float]:
    """Share of the reachable-visible (and of the observed) true surface within ``threshold_m``."""
    d, _ = KDTree(np.asarray(points_m, dtype=np.float64)).query(surface.points_m)
    near = d <= threshold_m
    return {"reachable_visible": float(near[surface.reachable].mean()) if surface.reachable.any() else float("nan"),
            "scan_visible": float(near[surface.observed].mean()) if surface.observed.any() else float("nan"),
            "reachable_area_m2": float(surface.reachable.sum() * surface.spacing_m ** 2),
            "threshold_m": threshold_m}


def gap_detection(analysis: Any, surface: TruthSurface) -> dict[str, float]:
    """Recall and false share of the ``unseen`` workpiece patches (see the module docstring)."""
    ids = [p.element_ids for p in analysis.patches if p.kind == "unseen" and p.on == "workpiece"]
    unseen = surface.candidate & ~surface.observed
    out = {"unobserved_true_m2": float(unseen.sum() * surface.spacing_m ** 2), "reported_m2": 0.0}
    if not ids:
        out.update(recall=0.0 if unseen.any() else 1.0, false_share=0.0)
        return out
    el = np.concatenate(ids)
    fr, grid = analysis.frontier, analysis.grid
    e_p, e_a = fr.points_m[el], fr.area_m2[el]
    out["reported_m2"] = float(e_a.sum())
    near_r = 2.0 * grid.voxel_m
    cand = np.flatnonzero(surface.candidate)
    d_e, i_e = KDTree(surface.points_m[cand]).query(e_p)
    false = (d_e <= near_r) & surface.observed[cand[np.minimum(i_e, len(cand) - 1)]]
    out["false_share"] = float(e_a[false].sum() / max(e_a.sum(), 1e-18))
    u = np.flatnonzero(unseen)
    if len(u) == 0:
        out["recall"] = 1.0
        return out
    d_u, i_u = KDTree(e_p).query(surface.points_m[u])
    reported = d_u <= near_r
    states = grid.states
    clear = np.ones(len(u), dtype=bool)
    for t in np.linspace(0.0, 1.0, 24)[1:-1]:
        q = surface.points_m[u] + t * (e_p[i_u] - surface.points_m[u])
        gi, inside = grid.index_of(q)
        st = np.full(len(q), UNKNOWN)
        st[inside] = states[tuple(gi[inside].T)]
        clear &= st == UNKNOWN
    out["recall"] = float((reported | clear).mean())
    return out
