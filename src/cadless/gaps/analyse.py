"""What the scan missed: the space grid, the frontier, the weak surface, as patches and totals.

:func:`analyse_gaps` is the stage (``cadless run`` calls it after the workpiece is
extracted; ``cadless rescan`` reads its result back from the run folder). Totals:

- ``workpiece_area_m2``: the reconstructed workpiece surface (mesh vertex areas);
- ``unseen_workpiece_m2``: the frontier in the workpiece's bounds (holes), in patches of
  at least ``min_patch_area_m2``;
- ``coverage_estimate``: ``seen / (seen + unseen)`` on the workpiece, the share of its
  surface the scan saw as far as the scan itself can tell (no CAD needed);
- ``single_view_m2``, ``grazing_m2``: the weak surface.

With frame groups (a run that merged a second scan), ``coverage_by_group`` gives the
same estimate for the frames of the first group alone and for all frames, on the final
surface: the report's "before and after".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.gaps.config import GapConfig
from cadless.gaps.frontier import Frontier, find_frontier
from cadless.gaps.job_area import JobArea, no_job_area
from cadless.gaps.observed import SurfaceViews, observe_surface, vertex_areas_m2
from cadless.gaps.patches import GapPatch, frontier_patches, surface_patches
from cadless.gaps.space import SpaceGrid, carve_space
from cadless.geometry import AxisBox
from cadless.surface import Mesh, PointSet
from cadless.spatial import KDTree

GAPS_FORMAT = "cadless-gaps"
GAPS_VERSION = 1


@dataclass(frozen=True, eq=False)
class GapAnalysis:
    """Result of :func:`analyse_gaps`.

    Attributes
    ----------
    grid : SpaceGrid
    frontier : Frontier
        Every frontier element (patches index into it).
    workpiece : PointSet
    views : SurfaceViews
        Per workpiece point.
    patches : tuple of GapPatch
        Largest first within each kind; ``unseen`` first.
    vicinity : AxisBox
        The workpiece's bounds, widened.
    job : JobArea
    totals : dict
        JSON-ready (see the module docstring).
    table : cadless.segment.table.Plane or None
    """

    grid: SpaceGrid
    frontier: Frontier
    workpiece: PointSet
    views: SurfaceViews
    patches: tuple[GapPatch, ...]
    vicinity: AxisBox
    job: JobArea
    totals: dict[str, Any]
    table: Any = None

    def job_holes(self) -> list[GapPatch]:
        """Unseen patches in the job's work area."""
        return [p for p in self.patches if p.kind == "unseen" and p.in_job_area]

    def to_json(self) -> dict[str, Any]:
        return {"format": GAPS_FORMAT, "version": GAPS_VERSION, "frame": "base",
                "voxel_size_m": self.grid.voxel_m, "vicinity": self.vicinity.to_json(),
                "job_area": self.job.to_json(), "totals": self.totals,
                "patches": [p.to_json(k) for k, p in enumerate(self.patches)]}


def solid_below_table(grid: SpaceGrid, table: Any) -> np.ndarray | None:
    """(X, Y, Z) bool: voxels more than half a voxel under the table plane (None: no table)."""
    if table is None:
        return None
    idx = np.indices(grid.shape).reshape(3, -1).T
    h = grid.centres_m(idx) @ np.asarray(table.normal, dtype=np.float64) + float(table.offset_m)
    return (h < -0.5 * grid.voxel_m).reshape(grid.shape)


def workpiece_vicinity(workpiece: PointSet, margin_m: float, table: Any) -> AxisBox:
    """The workpiece's bounds widened by ``margin_m`` (down to the table when there is one)."""
    p = workpiece.points_m
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    if table is not None and abs(table.normal[2]) > 0.9:
        lo[2] = min(lo[2], -float(table.offset_m) / float(table.normal[2]) - margin_m)
    return AxisBox(lo, hi)


def point_areas_m2(workpiece: PointSet, model: Mesh | None) -> np.ndarray:
    """(N,) float64: surface each workpiece point stands for (its vertex area in the model mesh).

    Without a mesh (or where a point is no mesh vertex) the median squared spacing of the
    points is used.
    """
    p = workpiece.points_m
    d2, _ = KDTree(p).query(p[:: max(1, len(p) // 2000)], k=2)
    fallback = float(np.median(d2[:, 1]) ** 2)
    if model is None or len(model.triangles) == 0:
        return np.full(len(p), fallback)
    areas = vertex_areas_m2(model.vertices_m, model.triangles)
    d, idx = KDTree(model.vertices_m).query(p)
    return np.where(d < 1e-6, areas[np.minimum(idx, len(areas) - 1)], fallback)


def analyse_gaps(workpiece: PointSet, model: Mesh | None, depths: Sequence[np.ndarray], cam2base: np.ndarray,
                 camera: Any, table: Any, volume: AxisBox, cfg: GapConfig = GapConfig(),
                 job: JobArea | None = None, groups: Sequence[int] | None = None, rng: Any = None) -> GapAnalysis:
    """What the scan missed (see the module docstring).

    Parameters
    ----------
    workpiece : PointSet
        The extracted workpiece, base frame.
    model : Mesh or None
        The fused scene mesh (for the points' areas).
    depths : sequence of (H, W) uint16
        The fused frames' depth images (scan units).
    cam2base : (F, 4, 4) float64
        Their camera poses.
    camera : CameraIntrinsics
    table : cadless.segment.table.Plane or None
    volume : AxisBox
        The working volume.
    cfg : GapConfig
    job : JobArea, optional
    groups : sequence of int, optional
        Frames per scan, in order (a merged run); ``coverage_by_group`` is added.
    rng : numpy.random.Generator or int or None
        Chooses the points kept per patch.
    """
    cfg = cfg.check()
    grid = carve_space(depths, cam2base, camera, camera.depth_scale, volume, cfg.space)
    gen, job = np.random.default_rng(rng), job or no_job_area()
    # The frontier needs the grid, not the views: found on another thread while the views are
    # (their large numpy steps release the GIL). It draws from ``gen`` before the surface patches, as
    # in :func:`assemble_gaps`, so the result is the same.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="cadless-frontier") as pool:
        unseen = pool.submit(unseen_patches, grid, workpiece, table, cfg, job, gen)
        area = point_areas_m2(workpiece, model)
        views = observe_surface(workpiece.points_m, workpiece.normals, area, depths, cam2base, camera,
                                camera.depth_scale, surface_tolerance_m(grid, cfg), cfg.max_incidence_deg)
        frontier, vicinity, holes = unseen.result()
    return _with_surface(grid, frontier, vicinity, holes, workpiece, views, table, cfg, job, groups, gen)


def surface_tolerance_m(grid: SpaceGrid, cfg: GapConfig, depth_m: float = 0.6) -> float:
    """How far a workpiece point may lie from a view's depth and still be what it saw: the
    grid's free-space margin at ``depth_m`` (half a voxel diagonal, pose error, 3 sigma)."""
    sp = cfg.space
    return 0.5 * math.sqrt(3.0) * grid.voxel_m + sp.pose_error_m + 3.0 * sp.noise_m_per_m2 * depth_m ** 2


def assemble_gaps(grid: SpaceGrid, workpiece: PointSet, views: SurfaceViews, table: Any, cfg: GapConfig,
                  job: JobArea | None = None, groups: Sequence[int] | None = None, rng: Any = None) -> GapAnalysis:
    """Frontier, patches and totals from a carved grid and the workpiece's views (fast: no images)."""
    gen, job = np.random.default_rng(rng), job or no_job_area()
    frontier, vicinity, unseen = unseen_patches(grid, workpiece, table, cfg, job, gen)
    return _with_surface(grid, frontier, vicinity, unseen, workpiece, views, table, cfg, job, groups, gen)


def unseen_patches(grid: SpaceGrid, workpiece: PointSet, table: Any, cfg: GapConfig, job: JobArea,
                   gen: np.random.Generator) -> tuple[Frontier, AxisBox, list[GapPatch]]:
    """The frontier of the grid, the workpiece's vicinity and the ``unseen`` patches (draws from ``gen``)."""
    frontier = find_frontier(grid, solid_below=solid_below_table(grid, table))
    vicinity = workpiece_vicinity(workpiece, cfg.vicinity_margin_m, table)
    return frontier, vicinity, frontier_patches(frontier, vicinity.contains, job.contains, cfg.min_patch_area_m2, gen)


def _with_surface(grid: SpaceGrid, frontier: Frontier, vicinity: AxisBox, unseen: list[GapPatch],
                  workpiece: PointSet, views: SurfaceViews, table: Any, cfg: GapConfig, job: JobArea,
                  groups: Sequence[int] | None, gen: np.random.Generator) -> GapAnalysis:
    """The analysis, with the weak-surface patches (drawn from ``gen`` after the unseen ones) and the totals."""
    weak = surface_patches(workpiece.points_m, workpiece.normals, views, cfg.grazing_deg, cfg.surface_cell_m,
                           job.contains, cfg.min_patch_area_m2, gen)
    patches = tuple(sorted(unseen, key=lambda p: (p.on != "workpiece", -p.area_m2))
                    + sorted(weak, key=lambda p: (p.kind, -p.area_m2)))
    totals = gap_totals(patches, views, job, groups)
    return GapAnalysis(grid, frontier, workpiece, views, patches, vicinity, job, totals, table)


def gap_totals(patches: Sequence[GapPatch], views: SurfaceViews, job: JobArea,
               groups: Sequence[int] | None) -> dict[str, Any]:
    """The totals of ``gaps.json`` (see the module docstring)."""
    def area(kind: str, on: str = "workpiece", job_only: bool = False) -> float:
        return float(sum(p.area_m2 for p in patches if p.kind == kind and p.on == on
                         and (p.in_job_area or not job_only)))

    seen = float(views.area_m2[views.views >= 1].sum())
    unseen = area("unseen")
    out: dict[str, Any] = {
        "workpiece_area_m2": round(float(views.area_m2.sum()), 8), "seen_workpiece_m2": round(seen, 8),
        "unseen_workpiece_m2": round(unseen, 8), "unseen_surroundings_m2": round(area("unseen", "surroundings"), 8),
        "single_view_m2": round(area("single_view"), 8), "grazing_m2": round(area("grazing"), 8),
        "coverage_estimate": round(seen / max(seen + unseen, 1e-12), 5),
        "patches": {k: sum(1 for p in patches if p.kind == k) for k in ("unseen", "single_view", "grazing")},
        "job_area": None if job.empty else {
            "holes": sum(1 for p in patches if p.kind == "unseen" and p.in_job_area),
            "unseen_m2": round(area("unseen", job_only=True), 8),
            "weak_m2": round(area("single_view", job_only=True) + area("grazing", job_only=True), 8)},
    }
    if groups is not None and len(groups) > 1:
        out["groups"] = [int(g) for g in groups]
        bounds = np.cumsum([0, *groups])
        total = seen + unseen
        out["coverage_by_group"] = [
            {"frames": int(bounds[k + 1]), "scans": k + 1,
             "coverage_estimate": round(float(views.area_m2[views.seen_in(slice(0, int(bounds[k + 1])))].sum())
                                        / max(total, 1e-12), 5)}
            for k in range(len(groups))]
    return out
