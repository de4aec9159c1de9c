"""Workpiece extraction as in the papers, plus keeping the largest connected cluster.

Distance filter (height above the table), RANSAC table plane, working-area crop,
statistical outlier removal, then the largest 26-connected cluster.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cadless.errors import InputError, WorkpieceNotFoundError
from cadless.geometry import AxisBox
from cadless.segment.filters import cluster_labels, crop_mask, statistical_inliers
from cadless.segment.table import Plane, PlaneConfig, fit_table_plane
from cadless.surface import PointSet


@dataclass(frozen=True)
class ExtractionConfig:
    """Workpiece extraction settings.

    Attributes
    ----------
    plane : PlaneConfig
        The RANSAC table plane (papers: 2 mm, 3 points, 1000 iterations).
    min_height_m : float or None
        Points lower than this above the table are table. None: ``plane.distance_m``.
    max_height_m : float
        Distance filter: points higher than this above the table are background.
    sor_neighbors : int
        Statistical outlier removal: neighbours per point.
    sor_std_ratio : float
        Statistical outlier removal: keep mean neighbour distance < mean + k sigma.
    cluster_cell_m : float or None
        Cell of the connected-cluster grid; None: 3 voxels (set by the pipeline).
    keep_largest_cluster : bool
        Keep only the largest connected cluster (the workpiece).
    min_points : int
        Fewer remaining points means no workpiece was found.
    """

    plane: PlaneConfig = field(default_factory=PlaneConfig)
    min_height_m: float | None = None
    max_height_m: float = 1.0
    sor_neighbors: int = 20
    sor_std_ratio: float = 2.0
    cluster_cell_m: float | None = None
    keep_largest_cluster: bool = True
    min_points: int = 200

    def check(self) -> ExtractionConfig:
        self.plane.check()
        if self.max_height_m <= 0:
            raise InputError(f"extraction.max_height_m: expected > 0, got {self.max_height_m}")
        if self.sor_neighbors < 1 or self.sor_std_ratio <= 0:
            raise InputError("extraction.sor_neighbors must be >= 1 and sor_std_ratio > 0, got "
                             f"{self.sor_neighbors}, {self.sor_std_ratio}")
        return self


@dataclass(frozen=True, eq=False)
class Extraction:
    """Result of :func:`extract_workpiece`.

    Attributes
    ----------
    workpiece : PointSet
        Workpiece points, base frame.
    table : Plane
        The table plane found.
    area : AxisBox
        The working area that was cropped to.
    counts : dict of str -> int
        Points remaining after each step, in order.
    touches : tuple of str
        Sides of the working area (``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z+"``) the
        workpiece reaches: it may extend beyond the area and be cut there.
    """

    workpiece: PointSet
    table: Plane
    area: AxisBox
    counts: dict[str, int]
    touches: tuple[str, ...] = ()


def extract_workpiece(scene: PointSet, area: AxisBox, cfg: ExtractionConfig = ExtractionConfig(),
                      rng: np.random.Generator | int | None = None,
                      viewpoints_m: np.ndarray | None = None, voxel_size_m: float = 0.0013) -> Extraction:
    """Extract the workpiece from the fused scene.

    Parameters
    ----------
    scene : PointSet
        Surface points of the fused scene (mesh vertices), base frame.
    area : AxisBox
        Working area, base frame (from the job or inferred from the views).
    cfg : ExtractionConfig
    rng : Generator, int or None
        For RANSAC.
    viewpoints_m : (V, 3) float64, optional
        Camera centres, to orient the table normal toward the cameras.
    voxel_size_m : float
        Fusion voxel size, for the default cluster cell.

    Returns
    -------
    Extraction

    Raises
    ------
    EmptyRegionError, PlaneNotFoundError, WorkpieceNotFoundError
        With the counts of what remained at each step.
    """
    cfg = cfg.check()
    counts = {"scene": len(scene)}
    in_area = crop_mask(scene.points_m, area)
    pts = scene.subset(in_area)
    counts["working_volume"] = len(pts)
    if len(pts) == 0:
        raise WorkpieceNotFoundError(f"extraction: no surface inside the working area {area!r} "
                                     f"({len(scene)} scene points outside it)")
    table = fit_table_plane(pts.points_m, cfg.plane, rng, viewpoints_m)
    h = table.height(pts.points_m)
    lo = cfg.plane.distance_m if cfg.min_height_m is None else cfg.min_height_m
    pts = pts.subset((h > lo) & (h < cfg.max_height_m))
    counts["above_table"] = len(pts)
    pts = pts.subset(crop_mask(pts.points_m, area, xy_only=True))
    counts["crop"] = len(pts)
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(
            f"extraction: only {len(pts)} points above the table plane (more than {lo * 1e3:g} mm "
            f"above it) in the working area; nothing on the table was seen (need {cfg.min_points}; "
            f"{table.inliers} table inliers)")
    pts = pts.subset(statistical_inliers(pts.points_m, cfg.sor_neighbors, cfg.sor_std_ratio))
    counts["outliers_removed"] = len(pts)
    if cfg.keep_largest_cluster and len(pts):
        cell = cfg.cluster_cell_m or 3.0 * voxel_size_m
        labels = cluster_labels(pts.points_m, cell)
        pts = pts.subset(labels == 0)
        counts["largest_cluster"] = len(pts)
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(
            f"extraction: the largest cluster above the table has {len(pts)} points "
            f"(need {cfg.min_points}); steps: {counts}")
    tol = 1.5 * (cfg.cluster_cell_m or 3.0 * voxel_size_m)
    lo_p, hi_p = pts.points_m.min(0), pts.points_m.max(0)
    touches = tuple([f"{ax}-" for ax, a, b in zip("xy", lo_p[:2], area.min_m[:2]) if a - b < tol]
                    + [f"{ax}+" for ax, a, b in zip("xyz", hi_p, area.max_m) if b - a < tol])
    return Extraction(pts, table, area, counts, touches)
