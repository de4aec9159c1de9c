"""Workpiece extraction as in the papers, plus keeping the largest connected cluster.

Distance filter (height above the table), RANSAC table plane, working-area crop,
statistical outlier removal, then the largest 26-connected cluster.

The table band. The papers remove everything within the RANSAC inlier distance (2 mm) of
the table plane, which also cuts the lowest 2 mm of every side face: the true surface at
the foot of a face then lies more than 2 mm from the nearest kept point (issue 15:
two thirds of what a 4 + 3 view scan missed of the l_shape and the wedge). Inside that
band a point is table only when it cannot be told from the table:

- it is within the table's own noise: ``table_noise_sigmas`` standard deviations of the
  heights of the plane's inliers (the fused table's residual spread, 0.1-0.2 mm on the
  simulated D415 scans), or
- its normal faces down by more than the fused normals' scatter (15 deg): the underside
  of an overhang, where the gap to the table is thinner than the band and the fusion's
  truncation and the fused surface averages table and part (``FOOT_MAX_DOWN_DEG``), or
- its normal is within ``foot_min_angle_deg`` of the table normal. 45 deg is the bisector
  of a side face standing square on the table: a normal closer to the face's than to the
  table's is the face's. The fused table's own normals stay within 15-18 deg of the
  plane normal (their 1st percentile), the rounded corner at the foot of a face spans
  the angles between.

and a band point is kept only under the part: the part is found above the band first
(outlier removal, the largest cluster), so that a band point never joins anything to it
(on randomized scene 7 a blob on the table 11 mm from the part was joined through the band
when the band was clustered too); then a band point must lie, seen along the table normal,
within one voxel of a part point (``FOOT_REACH_VOXELS``), within the band's height plus a
voxel of the part in space (not the table under an overhang), and with a normal within
45 deg of its nearest part point's (it continues that face). The points of
``Extraction.counts`` gain ``foot_of_faces`` (the part with its feet).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from cadless.camera import pixel_rays
from cadless.errors import EmptyRegionError, InputError, PlaneNotFoundError, WorkpieceNotFoundError
from cadless.geometry import AxisBox
from cadless.segment.filters import (cluster_labels, crop_mask, statistical_inliers,
                                     statistical_inliers_uniform)
from cadless.segment.table import Plane, PlaneConfig, fit_table_plane
from cadless.spatial import KDTree
from cadless.surface import PointSet


log = logging.getLogger(__name__)

EXTRACTION_MODES = ("auto", "table", "scene")
#: A foot point lies under the part: seen along the table normal, within this many fusion
#: voxels (the resolution of the fused surface) of a point above the band. The foot of a
#: face is under the face's own points, within the noise of the face's position; a ridge
#: of the fused table beside the foot, 2-4 mm out, is not (the 3-voxel cluster cell would
#: join it to the part).
FOOT_REACH_VOXELS = 1.0
#: A foot faces sideways or up: the fused normals of the lowest vertices of a face standing
#: on the table scatter down to 5-7 deg below horizontal (their 5th percentile, simulated
#: D415 scans), the fused table's normals within 14-18 deg of its normal (1st percentile,
#: away from parts). A band point facing down by more than that scatter is the underside of
#: an overhang: the gap under it is thinner than the band and the fusion's truncation, the
#: fused surface there averages the table and the part (5-10 mm off a lying 120 mm cylinder).
FOOT_MAX_DOWN_DEG = 15.0
#: Smallest connected-cluster cell in ``"scene"`` mode (``cluster_cell_m`` None).
SCENE_MIN_CLUSTER_CELL_M = 0.02


@dataclass(frozen=True)
class ExtractionConfig:
    """Workpiece extraction settings.

    Attributes
    ----------
    plane : PlaneConfig
        The RANSAC table plane (papers: 2 mm, 3 points, 1000 iterations).
    min_height_m : float or None
        Points lower than this above the table are table. None: the table band (see the
        module docstring): below ``plane.distance_m`` only the foot of a face is kept.
    table_noise_sigmas : float
        With ``min_height_m`` None, points within this many standard deviations of the
        table inliers' heights are table whatever their normal (4: a Gaussian residual
        exceeds it once in 30 000 points).
    foot_min_angle_deg : float
        With ``min_height_m`` None, a point below ``plane.distance_m`` (and above the
        table's noise) is the foot of a face when its normal is farther than this from the
        table normal (45: the bisector of a face standing square on the table).
    max_height_m : float
        Distance filter: points higher than this above the table are background.
    sor_neighbors : int
        Statistical outlier removal: neighbours per point.
    sor_std_ratio : float
        Statistical outlier removal: keep mean neighbour distance < mean + k sigma.
    sor_floor_ratio : float
        Statistical outlier removal never drops a point whose mean neighbour distance is
        within this factor of the median (0: the plain relative test, which always trims
        the rims of a clean surface).
    uniform_spacing_m : float or None
        Statistical outlier removal is judged on the points thinned to one per cell of
        this size, and each point takes its cell's verdict (all points are kept or
        dropped, none are moved). Marching cubes gives a planar face one or two vertices
        per voxel depending on where it cuts the grid; a global test on the raw points
        would drop the sparser faces. None: the fusion voxel size. 0 tests the raw points.
    cluster_cell_m : float or None
        Cell of the connected-cluster grid; None: 3 voxels (set by the pipeline).
    keep_largest_cluster : bool
        Keep only the largest connected cluster (the workpiece).
    min_points : int
        Fewer remaining points means no workpiece was found.
    mode : str
        ``"table"`` (the papers: a part on a table; the table plane is found and removed) or
        ``"scene"`` (no table: a shelf bin, a fixture; keep the surface inside the working
        area, remove outliers, keep the largest cluster; the working volume, unless the job
        gives one, is the bounds of what the views see, see :func:`scene_volume`), or
        ``"auto"`` (the default: the pipeline picks one per scan, see
        :mod:`cadless.segment.mode`; here, table mode falling back to scene mode when no
        table plane is found).
    """

    plane: PlaneConfig = field(default_factory=PlaneConfig)
    min_height_m: float | None = None
    table_noise_sigmas: float = 4.0
    foot_min_angle_deg: float = 45.0
    max_height_m: float = 1.0
    sor_neighbors: int = 20
    sor_std_ratio: float = 2.0
    sor_floor_ratio: float = 2.0
    uniform_spacing_m: float | None = None
    cluster_cell_m: float | None = None
    keep_largest_cluster: bool = True
    min_points: int = 200
    mode: str = "auto"

    def check(self) -> ExtractionConfig:
        if self.mode not in EXTRACTION_MODES:
            raise InputError(f"extraction.mode: expected one of {', '.join(EXTRACTION_MODES)}, got {self.mode!r}")
        self.plane.check()
        if self.max_height_m <= 0:
            raise InputError(f"extraction.max_height_m: expected > 0, got {self.max_height_m}")
        if self.table_noise_sigmas < 0:
            raise InputError(f"extraction.table_noise_sigmas: expected >= 0, got {self.table_noise_sigmas}")
        if not 0.0 <= self.foot_min_angle_deg <= 90.0:
            raise InputError(f"extraction.foot_min_angle_deg: expected 0-90 deg, got {self.foot_min_angle_deg}")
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
    table : Plane or None
        The table plane found (None in ``"scene"`` mode).
    area : AxisBox
        The working area that was cropped to.
    counts : dict of str -> int
        Points remaining after each step, in order.
    touches : tuple of str
        Sides of the working area (``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z+"``) the
        workpiece reaches: it may extend beyond the area and be cut there.
    """

    workpiece: PointSet
    table: Plane | None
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
    if cfg.mode == "scene":
        return _extract_scene(pts, area, cfg, counts, voxel_size_m)
    try:
        table = fit_table_plane(pts.points_m, cfg.plane, rng, viewpoints_m)
    except PlaneNotFoundError as exc:
        if cfg.mode == "auto":
            return _extract_scene(pts, area, cfg, counts, voxel_size_m)
        raise PlaneNotFoundError(f"{exc}; if the scene has no table (a shelf bin, a room), run with "
                                 "--extract scene (or --extract auto)") from None
    lo = cfg.plane.distance_m if cfg.min_height_m is None else cfg.min_height_m
    in_band = pts.subset(_foot_of_faces(pts, table, cfg))   # judged once the part is known
    h = table.height(pts.points_m)
    pts = pts.subset((h > lo) & (h < cfg.max_height_m))
    counts["above_table"] = len(pts)
    pts = pts.subset(crop_mask(pts.points_m, area, xy_only=True))
    counts["crop"] = len(pts)
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(
            f"extraction: only {len(pts)} points above the table plane (more than {lo * 1e3:g} mm "
            f"above it) in the working area; nothing on the table was seen (need {cfg.min_points}; "
            f"{table.inliers} table inliers)")
    pts = pts.subset(_sor(pts.points_m, cfg, voxel_size_m))
    counts["outliers_removed"] = len(pts)
    if cfg.keep_largest_cluster and len(pts):
        cell = cfg.cluster_cell_m or 3.0 * voxel_size_m
        labels = cluster_labels(pts.points_m, cell)
        pts = pts.subset(labels == 0)
        counts["largest_cluster"] = len(pts)
    if len(in_band) and len(pts):
        pts = _with_feet(pts, in_band, table, FOOT_REACH_VOXELS * voxel_size_m, lo)
        counts["foot_of_faces"] = len(pts)
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(
            f"extraction: the largest cluster above the table has {len(pts)} points "
            f"(need {cfg.min_points}); steps: {counts}")
    tol = 1.5 * (cfg.cluster_cell_m or 3.0 * voxel_size_m)
    lo_p, hi_p = pts.points_m.min(0), pts.points_m.max(0)
    touches = tuple([f"{ax}-" for ax, a, b in zip("xy", lo_p[:2], area.min_m[:2]) if a - b < tol]
                    + [f"{ax}+" for ax, a, b in zip("xyz", hi_p, area.max_m) if b - a < tol])
    return Extraction(pts, table, area, counts, touches)


def _foot_of_faces(pts: PointSet, table: Plane, cfg: ExtractionConfig) -> np.ndarray:
    """(N,) bool: points in the table band that are the foot of a face (see the module docstring).

    Parameters
    ----------
    pts : PointSet
        Base frame; normals unit and outward (zero normals are never a foot).
    table : Plane
        Its normal toward the cameras.
    cfg : ExtractionConfig
        ``min_height_m`` given: no band (the papers' cut), all False.

    Returns
    -------
    (N,) bool
    """
    h = table.height(pts.points_m)
    if cfg.min_height_m is not None or len(h) == 0:
        return np.zeros(len(h), bool)
    n = pts.normals
    up = n @ table.normal
    steep = (up < np.cos(np.radians(cfg.foot_min_angle_deg))) & (np.einsum("ij,ij->i", n, n) > 0.25)
    table_pts = (np.abs(h) < cfg.plane.distance_m) & ~steep   # the feet of faces are no table noise
    if not table_pts.any():
        return np.zeros(len(h), bool)
    noise_m = cfg.table_noise_sigmas * float(np.sqrt(np.mean(h[table_pts] ** 2)))
    # Facing down this close to the table, by more than the fused normals' scatter, is the
    # underside of an overhang, not a foot (see FOOT_MAX_DOWN_DEG).
    foot = ((h > noise_m) & (h <= cfg.plane.distance_m) & steep
            & (up > -np.sin(np.radians(FOOT_MAX_DOWN_DEG))))
    log.debug("extraction: table noise %.2f mm (%g sigma of %d inliers), %d foot candidates",
              noise_m * 1e3, cfg.table_noise_sigmas, int(table_pts.sum()), int(foot.sum()))
    return foot


def _with_feet(part: PointSet, in_band: PointSet, table: Plane, reach_m: float, band_m: float) -> PointSet:
    """``part`` and the foot candidates ``in_band`` under it (:func:`_under`), base frame.

    Only under the part found above the band: a foot point never joins anything to it.
    """
    on = _under(in_band.points_m, part.points_m, table, reach_m, band_m, in_band.normals, part.normals)
    log.debug("extraction: %d of %d foot candidates lie under the part", int(on.sum()), len(in_band))
    return PointSet(np.concatenate([part.points_m, in_band.points_m[on]]),
                    np.concatenate([part.normals, in_band.normals[on]]),
                    np.concatenate([part.colors, in_band.colors[on]]))


def _under(points_m: np.ndarray, part_m: np.ndarray, table: Plane, reach_m: float, band_m: float,
           normals: np.ndarray | None = None, part_normals: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: ``points_m`` that lie, seen along the table normal, within ``reach_m`` of a
    point of ``part_m`` (the face above them), and within ``band_m + reach_m`` of the part
    (the face starts at the top of the band; the table under an overhang is farther).

    Parameters
    ----------
    points_m : (N, 3) float64, metres
        The foot candidates.
    part_m : (M, 3) float64, metres
        The part above the band, M >= 1.
    table : Plane
    reach_m : float
        Largest distance in the table plane.
    band_m : float
        Height of the band.
    normals, part_normals : (N, 3), (M, 3) float64, optional
        When given, a point's normal must be within 45 deg of its nearest part point's (it
        continues that face; a speck of the fused surface above the band has the table's).

    Returns
    -------
    (N,) bool
    """
    def flat(p: np.ndarray) -> np.ndarray:  # projected onto the table plane
        return p - np.outer(table.height(p), table.normal)

    d2, _ = KDTree(flat(part_m)).query(flat(points_m))
    d3, i3 = KDTree(part_m).query(points_m)  # not the table in the shadow of an overhang
    near = (d2 <= reach_m) & (d3 <= band_m + reach_m)
    if normals is not None and part_normals is not None:  # it continues that face: normals within 45 deg
        near &= np.einsum("ij,ij->i", normals, part_normals[np.minimum(i3, len(part_m) - 1)]) > np.cos(np.pi / 4)
    return near


def _sor(points_m: np.ndarray, cfg: ExtractionConfig, voxel_size_m: float) -> np.ndarray:
    """Statistical outlier removal, judged on points thinned to one per voxel (see ``uniform_spacing_m``)."""
    spacing = voxel_size_m if cfg.uniform_spacing_m is None else cfg.uniform_spacing_m
    if spacing > 0:
        return statistical_inliers_uniform(points_m, spacing, cfg.sor_neighbors, cfg.sor_std_ratio,
                                           cfg.sor_floor_ratio)
    return statistical_inliers(points_m, cfg.sor_neighbors, cfg.sor_std_ratio, cfg.sor_floor_ratio)


def _extract_scene(pts: PointSet, area: AxisBox, cfg: ExtractionConfig, counts: dict[str, int],
                   voxel_size_m: float) -> Extraction:
    """``"scene"`` mode: no table removal; outliers out, largest cluster kept."""
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(f"extraction (scene mode): only {len(pts)} points in the working "
                                     f"area (need {cfg.min_points})")
    pts = pts.subset(_sor(pts.points_m, cfg, voxel_size_m))
    counts["outliers_removed"] = len(pts)
    if cfg.keep_largest_cluster and len(pts):
        # Real scenes have holes (dark, shiny, grazing surfaces): a coarser cell than the
        # part-on-a-table default keeps a wall with holes in one piece.
        cell = cfg.cluster_cell_m or max(3.0 * voxel_size_m, SCENE_MIN_CLUSTER_CELL_M)
        labels = cluster_labels(pts.points_m, cell)
        pts = pts.subset(labels == 0)
        counts["largest_cluster"] = len(pts)
    if len(pts) < cfg.min_points:
        raise WorkpieceNotFoundError(f"extraction (scene mode): the largest cluster has {len(pts)} points "
                                     f"(need {cfg.min_points}); steps: {counts}")
    return Extraction(pts, None, area, counts, ())


def scene_volume(cam2base: np.ndarray, camera, depths, stride_px: int = 8, max_range_m: float = 3.0,
                 percentile: float = 1.0, margin_m: float = 0.02) -> AxisBox:
    """Working volume of a scan without a table: robust bounds of every view's depth.

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
        Camera poses.
    camera : CameraIntrinsics
        Of the depth images; ``depth_scale`` converts them to metres.
    depths : sequence of N (H, W) uint16
    stride_px : int
        Sample every ``stride_px``-th pixel.
    max_range_m : float
        Depth beyond this is ignored.
    percentile : float
        Bounds are the ``percentile`` and ``100 - percentile`` of the samples (flying pixels
        and far background out).
    margin_m : float
        Added on every side.

    Returns
    -------
    AxisBox
        Base frame, metres.

    Raises
    ------
    EmptyRegionError
        If no view has depth within ``max_range_m``.
    """
    v, u = np.mgrid[0:camera.height:stride_px, 0:camera.width:stride_px]
    rays = pixel_rays(camera, u.ravel(), v.ravel())
    pts = []
    for c, d in zip(cam2base, depths):
        z = d[::stride_px, ::stride_px].ravel() / camera.depth_scale
        ok = (z > 0) & (z < max_range_m)
        pts.append((rays[ok] * z[ok, None]) @ c[:3, :3].T + c[:3, 3])
    p = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(p) < 20:
        raise EmptyRegionError(f"scene volume: only {len(p)} depth samples within {max_range_m} m in "
                               f"{len(depths)} views")
    return AxisBox(np.percentile(p, percentile, axis=0) - margin_m,
                   np.percentile(p, 100.0 - percentile, axis=0) + margin_m)
