"""Distance between a reconstruction and a CAD model, both in the robot base frame.

This is what ``cadless evaluate`` measures (contracts section 4) and what fills the
``accuracy`` field of ``metrics.json`` (contracts section 3). Two directions are measured:

``to_cad``
    every reconstructed point -> the CAD surface. For a mesh this is the exact
    point-to-triangle distance (Open3D ``RaycastingScene``); for a point-cloud CAD
    (e.g. the APC bin models, which have no faces) it is the distance to the nearest CAD
    point. This is the accuracy figure the papers report as "Hausdorff min/mean/max".
``from_cad``
    every CAD surface sample -> the nearest reconstructed *point*. This is the
    completeness (coverage) figure. The reconstruction is used as points, not as a
    surface, so this direction is biased upwards by up to about half the reconstruction's
    point spacing (s / sqrt(2) at the centre of a square grid cell of spacing s).

Coverage is measured on the part of the CAD that the cameras could see at all: see
:func:`visible_surface_samples` (the face resting on the table and faces hidden from every
camera are excluded), so that a perfect reconstruction reaches a coverage of 1.

Alignment. By default nothing is aligned (``align="none"``): the reconstruction is
already in the base frame, and its offset from the CAD (hand-eye and robot pose errors)
is part of what is measured. ``"bbox"`` reproduces the papers' bounding-box alignment
(they avoid ICP because it "may fail"), ``"icp"`` refines with point-to-plane ICP. Both
measure shape only, and hide any placement error; see :func:`align`.

Everything is in metres; millimetres appear only in key names that say so.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from cadless.camera import CameraIntrinsics, project
from cadless.errors import EmptyRegionError, InputError, StageError
from cadless.evaluate import registration
from cadless.evaluate.units import cad_unit_scale
from cadless.jsonio import read_json, read_matrix_file
from cadless.liberrors import library_errors
from cadless.metrics import read_metrics, write_metrics
from cadless.spatial import KDTree
from cadless.geometry import (
    check_points,
    check_positive,
    check_transform,
    invert_transform,
    rotvec_to_matrix,
    transform_points,
)

log = logging.getLogger(__name__)

TRUTH_FORMAT = "cadless-truth"
TRUTH_VERSION = 1
ALIGN_METHODS = ("none", "bbox", "icp", "global")
#: Surface samples above this many mean a CAD in the wrong unit (a part in mm read as metres).
MAX_CAD_SAMPLES = 20_000_000

RngLike = np.random.Generator | int | None


# --------------------------------------------------------------------------------------
# CAD model
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CadModel:
    """A CAD model in the robot base frame: a triangle mesh, or a bare point cloud.

    Parameters
    ----------
    vertices : (N, 3) float64, metres, base frame
        Mesh vertices, or the points of a point-cloud model.
    triangles : (M, 3) int64 or None
        Vertex indices of each triangle; None for a point-cloud model (no faces).
    source : str
        Where the model came from (a file path), for messages.

    Notes
    -----
    Distances to a mesh are exact point-to-triangle distances. Open3D's ray-casting scene
    works in float32, so the scene is built around the model's centre (``_centre``) to
    keep micrometre precision for models far from the base origin.
    """

    vertices: np.ndarray
    triangles: np.ndarray | None = None
    source: str = "<array>"

    def __post_init__(self) -> None:
        v = check_points(self.vertices, f"{self.source}: vertices")
        if len(v) == 0:
            raise InputError(f"{self.source}: CAD model has no vertices")
        object.__setattr__(self, "vertices", v)
        if self.triangles is not None:
            t = np.asarray(self.triangles)
            if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
                raise InputError(f"{self.source}: triangles must be an (M, 3) integer array, got {t.shape}")
            if len(t) == 0:
                t = None
            elif t.min() < 0 or t.max() >= len(v):
                raise InputError(f"{self.source}: triangle index out of range 0..{len(v) - 1}")
            object.__setattr__(self, "triangles", None if t is None else t.astype(np.int64))

    # -- basic properties ----------------------------------------------------------------

    @property
    def is_mesh(self) -> bool:
        """True for a triangle mesh, False for a point-cloud model."""
        return self.triangles is not None

    @property
    def kind(self) -> str:
        """``"mesh"`` or ``"points"``."""
        return "mesh" if self.is_mesh else "points"

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounding box, (2, 3) float64: ``[min_xyz, max_xyz]``, metres, base frame."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @cached_property
    def _centre(self) -> np.ndarray:
        b = self.bounds()
        return 0.5 * (b[0] + b[1])

    @cached_property
    def _corners(self) -> np.ndarray:
        """(M, 3, 3) float64: the triangles' corner coordinates."""
        return self.vertices[self.triangles]

    @cached_property
    def triangle_areas_m2(self) -> np.ndarray:
        """(M,) float64, square metres. Raises :class:`InputError` for a point-cloud model."""
        self._require_mesh("triangle areas")
        c = self._corners
        return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)

    @cached_property
    def triangle_normals(self) -> np.ndarray:
        """(M, 3) float64 unit normals from the winding (right-hand rule); zero for degenerate faces."""
        self._require_mesh("triangle normals")
        c = self._corners
        n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    @property
    def area_m2(self) -> float:
        """Total surface area, square metres (mesh only)."""
        return float(self.triangle_areas_m2.sum())

    @cached_property
    def is_watertight(self) -> bool:
        """True when every edge is shared by exactly two triangles (needed for signed distance)."""
        if not self.is_mesh:
            return False
        t = self.triangles
        edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        return bool(np.all(counts == 2))

    def _require_mesh(self, what: str) -> None:
        if not self.is_mesh:
            raise InputError(f"{self.source}: {what} needs a triangle mesh, but this CAD model is a point cloud")

    # -- spatial queries ---------------------------------------------------------------

    @cached_property
    def _scene(self) -> Any:
        import open3d as o3d  # start-up: Open3D on first use

        scene = o3d.t.geometry.RaycastingScene()
        v = (self.vertices - self._centre).astype(np.float32)
        scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        return scene

    @cached_property
    def _nns(self) -> KDTree:
        return KDTree(self.vertices, self._centre)

    def _query_tensor(self, points_base: np.ndarray) -> Any:
        import open3d as o3d  # start-up: Open3D on first use

        return o3d.core.Tensor((points_base - self._centre).astype(np.float32))

    def distance(self, points_base: np.ndarray) -> np.ndarray:
        """Unsigned distance from each point to the CAD.

        Parameters
        ----------
        points_base : (N, 3) float64, metres, base frame

        Returns
        -------
        (N,) float64, metres
            Exact distance to the nearest triangle (mesh) or to the nearest CAD point
            (point-cloud model).
        """
        p = check_points(points_base, "points_base")
        if len(p) == 0:
            return np.zeros(0)
        if self.is_mesh:
            return self._scene.compute_distance(self._query_tensor(p)).numpy().astype(np.float64)
        return self._nns.query(p)[0]

    def signed_distance(self, points_base: np.ndarray) -> np.ndarray:
        """Signed distance to a closed mesh: positive outside, negative inside.

        Parameters
        ----------
        points_base : (N, 3) float64, metres, base frame

        Returns
        -------
        (N,) float64, metres

        Raises
        ------
        InputError
            If the model is a point cloud or the mesh is not watertight (inside/outside
            is then undefined).
        """
        self._require_mesh("a signed distance")
        if not self.is_watertight:
            raise InputError(f"{self.source}: signed distance needs a watertight mesh")
        p = check_points(points_base, "points_base")
        if len(p) == 0:
            return np.zeros(0)
        return self._scene.compute_signed_distance(self._query_tensor(p)).numpy().astype(np.float64)

    def sample_surface(self, spacing_m: float, rng: RngLike = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Sample the surface uniformly by area, about one sample per ``spacing_m`` squared.

        Each triangle gets ``floor(area / spacing_m**2)`` samples plus one more with the
        probability of the remainder (stratified by triangle, so per-face counts are
        proportional to area with no multinomial noise); inside a triangle the samples are
        uniform. A point-cloud model returns its own points.

        Parameters
        ----------
        spacing_m : float, metres
            Mean distance between samples (density ``1 / spacing_m**2`` per square metre).
        rng : numpy.random.Generator, int or None
            Random source (seed) of the sample positions.

        Returns
        -------
        points_base : (P, 3) float64, metres, base frame
        normals_base : (P, 3) float64 unit vectors, or None for a point-cloud model
            The normal of the triangle each sample lies on (from the winding).
        """
        spacing_m = check_positive(spacing_m, "spacing_m")
        if not self.is_mesh:
            return self.vertices.copy(), None
        gen = np.random.default_rng(rng)
        expected = self.triangle_areas_m2 / spacing_m**2
        if expected.sum() > MAX_CAD_SAMPLES:
            ext = self.bounds()[1] - self.bounds()[0]
            raise InputError(f"{self.source}: the CAD is {' x '.join(f'{v:.3g}' for v in ext)} m ({self.area_m2:.3g} m^2); "
                             f"sampling it every {spacing_m * 1e3:g} mm needs {expected.sum():.3g} samples (limit "
                             f"{MAX_CAD_SAMPLES:.0e}): is the file in millimetres? (--cad-unit mm)")
        counts = np.floor(expected).astype(np.int64)
        counts += gen.random(len(counts)) < (expected - counts)
        total = int(counts.sum())
        tri = np.repeat(np.arange(len(counts)), counts)
        r1 = np.sqrt(gen.random(total))
        r2 = gen.random(total)
        c = self._corners[tri]
        pts = (1.0 - r1)[:, None] * c[:, 0] + (r1 * (1.0 - r2))[:, None] * c[:, 1] + (r1 * r2)[:, None] * c[:, 2]
        return pts, self.triangle_normals[tri]


def load_cad(path: str | os.PathLike, cad2base: Any = None, unit_scale: float = 1.0) -> CadModel:
    """Read a CAD model: a triangle mesh (STL, PLY, OBJ, OFF, glTF) or a face-less point-cloud PLY.

    Parameters
    ----------
    path : path
        The file. A PLY with zero faces (e.g. the APC 2016 bin models) is read as a
        point-cloud model.
    cad2base : (4, 4) array_like, path or None
        Rigid transform placing the CAD (file coordinates, metres) in the robot base
        frame; a path is read with :func:`read_matrix_file`. None: the file is already in
        the base frame.
    unit_scale : float
        Metres per file unit (0.001 for a file in millimetres), applied before ``cad2base``.

    Returns
    -------
    CadModel
        Vertices in the base frame. Duplicated vertices (STL stores three per triangle)
        are merged so that watertightness can be checked.

    Raises
    ------
    InputError
        If the file is missing, unreadable, or holds neither triangles nor points, or
        ``cad2base`` is not rigid. The message names the file.
    """
    import open3d as o3d  # start-up: Open3D on first use

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: CAD file not found")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: CAD file is empty")
    vertices = np.zeros((0, 3))
    triangles = None
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        try:
            mesh = o3d.io.read_triangle_mesh(str(p))
        except Exception as exc:  # Open3D raises RuntimeError on some malformed files
            raise InputError(f"{p}: cannot read CAD file ({exc})") from None
        if len(mesh.triangles) > 0:
            mesh.remove_duplicated_vertices()
            vertices = np.asarray(mesh.vertices, dtype=np.float64)
            triangles = np.asarray(mesh.triangles, dtype=np.int64)
        else:
            vertices = np.asarray(mesh.vertices, dtype=np.float64)
            if len(vertices) == 0 and p.suffix.lower() in (".ply", ".pcd", ".xyz", ".xyzn", ".pts"):
                try:
                    cloud = o3d.io.read_point_cloud(str(p))
                except Exception as exc:
                    raise InputError(f"{p}: cannot read CAD file ({exc})") from None
                vertices = np.asarray(cloud.points, dtype=np.float64)
    if len(vertices) == 0:
        raise InputError(f"{p}: CAD file is unreadable or holds no triangles and no points")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{p}: CAD file has non-finite vertex coordinates")
    vertices = vertices * float(check_positive(unit_scale, "unit_scale"))
    if cad2base is not None:
        if isinstance(cad2base, (str, os.PathLike)):
            m = read_matrix_file(cad2base)
        else:
            m = check_transform(cad2base, "cad2base")
        vertices = transform_points(m, vertices)
    return CadModel(vertices, triangles, source=str(p))


# --------------------------------------------------------------------------------------
# Visibility
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraView:
    """One camera view for visibility: pose, the pinhole camera and working range.

    Parameters
    ----------
    cam2base : (4, 4) float64
        Camera optical frame (x right, y down, z forward) -> base frame.
    camera : CameraIntrinsics
        The pinhole camera (:mod:`cadless.camera`); pixel ``(u, v)`` covers
        ``[u - 0.5, u + 0.5)``.
    min_range_m, max_range_m : float, metres
        Working range of the depth sensor, measured as depth (optical-axis z), the way a
        depth image is truncated.
    max_incidence_deg : float, degrees
        Surfaces seen at a larger angle between their normal and the line of sight give
        no depth (the simulator's default is 75).
    """

    cam2base: np.ndarray
    camera: CameraIntrinsics
    min_range_m: float = 0.0
    max_range_m: float = math.inf
    max_incidence_deg: float = 75.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cam2base", check_transform(self.cam2base, "CameraView.cam2base"))
        for name in ("width", "height", "fx", "fy"):
            check_positive(getattr(self.camera, name), f"CameraView.camera.{name}")
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise InputError(
                f"CameraView: need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}"
            )
        if not 0.0 < self.max_incidence_deg <= 90.0:
            raise InputError(f"CameraView.max_incidence_deg: expected (0, 90], got {self.max_incidence_deg}")

    @classmethod
    def from_intrinsics(cls, cam2base: Any, intrinsics: Any, min_range_m: float = 0.0,
                        max_range_m: float = math.inf, max_incidence_deg: float = 75.0) -> CameraView:
        """Build from any intrinsics object with ``width height fx fy cx cy`` attributes
        (a :class:`~cadless.camera.CameraIntrinsics`, a simulator's sensor mode)."""
        cam = intrinsics if isinstance(intrinsics, CameraIntrinsics) else CameraIntrinsics(
            int(intrinsics.width), int(intrinsics.height), float(intrinsics.fx), float(intrinsics.fy),
            float(intrinsics.cx), float(intrinsics.cy))
        return cls(np.asarray(cam2base, dtype=np.float64), cam, float(min_range_m), float(max_range_m),
                   float(max_incidence_deg))


@dataclass(frozen=True)
class TablePlane:
    """An opaque table: the solid half-space ``normal . x < height_m`` (base frame, metres).

    With the default normal ``+z`` this is the table top ``z = height_m``.
    """

    height_m: float = 0.0
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise InputError(f"TablePlane.normal: expected a non-zero 3-vector, got {self.normal!r}")
        if not math.isfinite(self.height_m):
            raise InputError(f"TablePlane.height_m: expected a finite number, got {self.height_m!r}")
        object.__setattr__(self, "normal", tuple(float(x) for x in n / np.linalg.norm(n)))

    def height_of(self, points_base: np.ndarray) -> np.ndarray:
        """Signed height of points above the table, (N,) metres."""
        return np.asarray(points_base) @ np.asarray(self.normal) - self.height_m


def visible_mask(cad: CadModel, samples_base: np.ndarray, normals_base: np.ndarray,
                 views: Sequence[CameraView], occluders: Sequence[TablePlane] = (),
                 contact_tol_m: float = 5e-4, contact_angle_deg: float = 10.0,
                 ray_offset_m: float = 2e-5) -> np.ndarray:
    """Which surface samples at least one view sees (see :func:`visible_surface_samples`).

    Parameters
    ----------
    cad : CadModel
        A mesh; it occludes itself.
    samples_base : (P, 3) float64, metres, base frame
        Points on the CAD surface.
    normals_base : (P, 3) float64
        Unit normals at the samples (their sign does not matter).
    views, occluders, contact_tol_m, contact_angle_deg
        As in :func:`visible_surface_samples`.
    ray_offset_m : float, metres
        The occlusion ray starts this far off the surface (along the normal, on the
        camera's side), so that the sample's own triangle does not count as an occluder.

    Returns
    -------
    (P,) bool
    """
    import open3d as o3d  # start-up: Open3D on first use

    cad._require_mesh("visibility")
    pts = check_points(samples_base, "samples_base")
    nrm = check_points(normals_base, "normals_base")
    visible = np.zeros(len(pts), dtype=bool)
    candidate = np.ones(len(pts), dtype=bool)
    cos_contact = math.cos(math.radians(contact_angle_deg))
    for plane in occluders:
        h = plane.height_of(pts)
        flat = np.abs(nrm @ np.asarray(plane.normal)) >= cos_contact
        # Below the table, or a face lying on it (the face the part rests on).
        candidate &= (h >= -contact_tol_m) & ~((h < contact_tol_m) & flat)
    for view in views:
        idx = np.flatnonzero(candidate & ~visible)
        if len(idx) == 0:
            break
        cam_base = view.cam2base[:3, 3]
        if any(plane.height_of(cam_base[None])[0] <= 0.0 for plane in occluders):
            continue  # the camera is inside the table
        p_cam = transform_points(invert_transform(view.cam2base), pts[idx])
        z = p_cam[:, 2]
        ok = (z > max(view.min_range_m, 1e-9)) & (z <= view.max_range_m)
        u, v = project(view.camera, np.column_stack([p_cam[:, :2], np.where(ok, z, 1.0)]))
        ok &= (u >= -0.5) & (u < view.camera.width - 0.5) & (v >= -0.5) & (v < view.camera.height - 0.5)
        to_cam = cam_base - pts[idx]
        dist = np.linalg.norm(to_cam, axis=1)
        cos_inc = np.abs(np.einsum("ij,ij->i", nrm[idx], to_cam)) / np.maximum(dist, 1e-12)
        ok &= cos_inc >= math.cos(math.radians(view.max_incidence_deg))
        idx, to_cam = idx[ok], to_cam[ok]
        if len(idx) == 0:
            continue
        # Start just off the surface, on the camera's side of it (offsetting along the ray
        # instead would step out through the neighbouring face at an edge).
        side = np.sign(np.einsum("ij,ij->i", nrm[idx], to_cam))
        origin = pts[idx] + (ray_offset_m * side)[:, None] * nrm[idx]
        rays = np.hstack([origin - cad._centre, cam_base - origin]).astype(np.float32)
        # Direction spans origin -> camera, so t in [0, 1] covers exactly the line of sight.
        blocked = cad._scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy().astype(bool)
        visible[idx[~blocked]] = True
    return visible


def visible_surface_samples(cad: CadModel, views: Sequence[CameraView], spacing_m: float,
                            occluders: Sequence[TablePlane] = (), rng: RngLike = None,
                            contact_tol_m: float = 5e-4, contact_angle_deg: float = 10.0) -> np.ndarray:
    """CAD surface samples that at least one camera sees: where coverage is measured.

    A sample is seen by a view when it lies in the image and the depth range, its surface
    is seen at no more than ``max_incidence_deg`` from its normal, and the line of sight
    to the camera crosses neither the CAD mesh (self-occlusion, by ray casting) nor an
    occluder. The incidence test uses ``|cos|``, so a mesh with inconsistent winding
    works; back faces of a closed mesh are then removed by the occlusion test.

    Parameters
    ----------
    cad : CadModel
        A triangle mesh in the base frame.
    views : sequence of CameraView
        The true camera views of the scan.
    spacing_m : float, metres
        Sample spacing (see :meth:`CadModel.sample_surface`).
    occluders : sequence of TablePlane
        Opaque tables. Samples below a table are hidden, and so is a face lying on it
        (within ``contact_tol_m`` of the plane and with a normal within
        ``contact_angle_deg`` of the plane normal, either sign): the face the part rests on.
        A camera inside a table sees nothing.
    rng : numpy.random.Generator, int or None
        Random source of the sample positions.
    contact_tol_m : float, metres
    contact_angle_deg : float, degrees

    Returns
    -------
    (P, 3) float64, metres, base frame
        The visible samples.

    Raises
    ------
    InputError
        If ``cad`` is a point cloud (visibility needs faces to cast rays against).
    """
    cad._require_mesh("visibility")
    samples, normals = cad.sample_surface(spacing_m, rng)
    mask = visible_mask(cad, samples, normals, views, occluders, contact_tol_m, contact_angle_deg)
    return samples[mask]


# --------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IcpConfig:
    """Point-to-plane ICP of the reconstruction to the CAD (used by ``align="icp"``).

    Attributes
    ----------
    max_correspondence_m : tuple of float, metres
        Coarse-to-fine correspondence distances; the first one bounds the initial offset
        that can be recovered (15 mm handles the ~5 mm offsets of a hand-eye error).
    max_iterations : int
        Iterations per stage.
    max_points : int
        Reconstruction points used (a random subset above this; the transform is then
        applied to all points).
    normal_neighbours : int
        Neighbours for estimating normals of a point-cloud CAD.
    """

    max_correspondence_m: tuple[float, ...] = (0.015, 0.006, 0.002)
    max_iterations: int = 30
    max_points: int = 50_000
    normal_neighbours: int = 20


@dataclass(frozen=True, eq=False)
class Alignment:
    """Result of :func:`align_with_info`.

    Attributes
    ----------
    method : str
        ``"none"``, ``"bbox"``, ``"icp"`` or ``"global"``.
    points_aligned : (N, 3) float64, metres
        ``recon2cad`` applied to the reconstruction.
    recon2cad : (4, 4) float64
        Correction moving the reconstruction onto the CAD (both nominally base frame).
    info : dict
        JSON-ready details: bbox ``translation_m``; ICP ``fitness``, ``inlier_rmse_m``,
        ``max_correspondence_m``, ``points_used``.
    """

    method: str
    points_aligned: np.ndarray
    recon2cad: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def align(points_base: np.ndarray, cad: CadModel, method: str = "none", rng: RngLike = None,
          cfg: IcpConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Align the reconstruction to the CAD before measuring distances.

    ``"none"``
        Identity: the reconstruction is judged where the pipeline put it in the base
        frame, so pose and hand-eye errors count. The honest default.
    ``"bbox"``
        The papers' bounding-box alignment: a **translation only**, making the centres of
        the two axis-aligned bounding boxes coincide (reconstruction points vs. the whole
        CAD). It cannot correct a rotation, and it is biased whenever the scan misses part
        of the object: if the bottom few millimetres of the sides are not reconstructed
        (hidden by the table or cut with it), or the far side is unseen, the
        reconstruction's box is smaller on that side and its centre moves by half the
        missing extent, so the alignment shifts the scan by that much towards the missing
        part. Outliers outside the object shift it too.
    ``"global"``
        For a CAD in its own frame: coarse placements from FPFH features + RANSAC and
        from the principal axes (:mod:`cadless.evaluate.registration`), each refined by
        the ICP below, the best fitness kept.
    ``"icp"``
        Point-to-plane ICP of the points to the CAD surface, starting from identity,
        coarse to fine (:class:`IcpConfig`). For a mesh the correspondences are the exact
        closest surface points and their face normals (Open3D ray-casting scene), so a
        uniform offset of the points does not bias it; for a point-cloud CAD it is
        Open3D's point-to-plane ICP with estimated normals. Recovers rotation and translation;
        ill-posed when the points see only one plane (the in-plane shift is then
        unconstrained and left as it is).

    Parameters
    ----------
    points_base : (N, 3) float64, metres, base frame
        The reconstruction.
    cad : CadModel
    method : {"none", "bbox", "icp", "global"}
    rng : numpy.random.Generator, int or None
        Random source for the ICP subset and CAD samples.
    cfg : IcpConfig or None
        ICP settings (defaults if None).

    Returns
    -------
    points_aligned : (N, 3) float64, metres
    recon2cad : (4, 4) float64
        ``points_aligned = recon2cad @ points_base``.

    Raises
    ------
    InputError
        For an unknown method or no points.
    """
    a = align_with_info(points_base, cad, method, rng, cfg)
    return a.points_aligned, a.recon2cad


def align_with_info(points_base: np.ndarray, cad: CadModel, method: str = "none", rng: RngLike = None,
                    cfg: IcpConfig | None = None) -> Alignment:
    """:func:`align`, also returning the details (ICP fitness and RMSE) as an :class:`Alignment`."""
    pts = check_points(points_base, "points_base")
    if method not in ALIGN_METHODS:
        raise InputError(f"align: unknown method {method!r}; expected one of {', '.join(ALIGN_METHODS)}")
    if len(pts) == 0:
        raise InputError("align: no reconstruction points")
    if method == "none":
        return Alignment("none", pts.copy(), np.eye(4), {})
    if method == "bbox":
        cad_b = cad.bounds()
        t = 0.5 * (cad_b[0] + cad_b[1]) - 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        recon2cad = np.eye(4)
        recon2cad[:3, 3] = t
        return Alignment("bbox", pts + t, recon2cad, {"translation_m": t.tolist()})
    if method == "global":
        return _global(pts, cad, np.random.default_rng(rng), cfg or IcpConfig())
    return _icp(pts, cad, np.random.default_rng(rng), cfg or IcpConfig())


def check_alignment(alignment: Alignment, min_fitness: float, where: str = "evaluate") -> Alignment:
    """Raise when an ICP or global alignment is not credible (see :data:`registration.MIN_FITNESS`).

    Raises
    ------
    StageError
        Naming the fitness found and what to give instead (``--cad2base``, ``--cad-unit``).
    """
    fit = alignment.info.get("fitness")
    if alignment.method in ("icp", "global") and fit is not None and fit < min_fitness:
        raise StageError(
            f"{where}: the {alignment.method} alignment to the CAD is not credible: only {100 * fit:.0f} % of the "
            f"points lie within {alignment.info['max_correspondence_m'] * 1e3:.1f} mm of it after registration "
            f"(need {100 * min_fitness:.0f} %); give the CAD's placement with --cad2base, check --cad-unit, or "
            "measure without alignment (--align none)")
    return alignment


def _global(pts: np.ndarray, cad: CadModel, gen: np.random.Generator, cfg: IcpConfig) -> Alignment:
    """``"global"``: FPFH/RANSAC and principal-axes candidates, each refined by ICP; the best kept."""
    centre = cad._centre
    diag = float(np.linalg.norm(cad.bounds()[1] - cad.bounds()[0]))
    if cad.is_mesh:
        target, _ = cad.sample_surface(max(diag / 300.0, 1e-4), gen)
    else:
        target = cad.vertices
    target = target[gen.choice(len(target), min(len(target), 60_000), replace=False)] - centre
    src = pts[gen.choice(len(pts), min(len(pts), 30_000), replace=False)] - centre
    voxel = diag * registration.FEATURE_VOXEL_FRACTION
    feats = registration.feature_candidates(src, target, voxel)
    cands = [("features", c) for c in feats] + [("principal axes", c)
                                                for c in registration.principal_axes_candidates(src, target)]
    reach = max(cfg.max_correspondence_m[0], 3.0 * voxel)
    coarse = IcpConfig((reach, max(cfg.max_correspondence_m[-1], voxel), cfg.max_correspondence_m[-1]),
                       max_iterations=15, max_points=5000)
    quick = src[gen.choice(len(src), min(len(src), coarse.max_points), replace=False)]
    best = None
    for kind, init in cands:
        t_c, fitness, rmse = (_icp_to_mesh if cad.is_mesh else _icp_to_points)(quick, cad, coarse, init)
        if best is None or (fitness, -rmse) > (best[2], -best[3]):
            best = (kind, t_c, fitness, rmse)
    full = IcpConfig((coarse.max_correspondence_m[1],) + tuple(cfg.max_correspondence_m[1:]), cfg.max_iterations,
                     cfg.max_points, cfg.normal_neighbours)
    a = _icp(pts, cad, gen, full, init=best[1])
    info = {**a.info, "candidates": len(cands), "feature_candidates": len(feats), "winner": best[0],
            "coarse_fitness": best[2]}
    return Alignment("global", a.points_aligned, a.recon2cad, info)


def _icp(pts: np.ndarray, cad: CadModel, gen: np.random.Generator, cfg: IcpConfig,
         init: np.ndarray | None = None) -> Alignment:
    """ICP from ``init`` (CAD-centred frame, identity by default)."""
    centre = cad._centre
    src = pts if len(pts) <= cfg.max_points else pts[gen.choice(len(pts), cfg.max_points, replace=False)]
    src_c = src - centre
    if cad.is_mesh:
        t_c, fitness, rmse = _icp_to_mesh(src_c, cad, cfg, init)
    else:
        t_c, fitness, rmse = _icp_to_points(src_c, cad, cfg, init)
    to_c, from_c = np.eye(4), np.eye(4)
    to_c[:3, 3], from_c[:3, 3] = -centre, centre
    recon2cad = check_transform(from_c @ t_c @ to_c, "ICP recon2cad")
    info = {"fitness": fitness, "inlier_rmse_m": rmse, "max_correspondence_m": float(cfg.max_correspondence_m[-1]),
            "points_used": int(len(src)), "target": "exact mesh surface" if cad.is_mesh else "CAD points"}
    log.debug("ICP to CAD: fitness %.3f, rmse %.3f mm", fitness, 1000 * rmse)
    return Alignment("icp", transform_points(recon2cad, pts), recon2cad, info)


def _icp_to_mesh(src_c: np.ndarray, cad: CadModel, cfg: IcpConfig,
                 init: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
    """Point-to-plane ICP against the exact mesh (closest points and their face normals).

    Works in the CAD-centred frame. Each Gauss-Newton step solves the linearised problem
    ``min sum (n . (q + w x q + t - p))^2`` over the inliers by least squares (minimum-norm
    solution, so a direction the data does not constrain is left unchanged).
    """
    import open3d as o3d  # start-up: Open3D on first use

    t_c = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    for thr in cfg.max_correspondence_m:
        for _ in range(cfg.max_iterations):
            q = transform_points(t_c, src_c)
            ans = cad._scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))
            p = ans["points"].numpy().astype(np.float64)
            n = cad.triangle_normals[ans["primitive_ids"].numpy().astype(np.int64)]
            inl = np.linalg.norm(q - p, axis=1) <= thr
            if inl.sum() < 6:
                break
            q_i, n_i = q[inl], n[inl]
            r = np.einsum("ij,ij->i", q_i - p[inl], n_i)
            jac = np.hstack([np.cross(q_i, n_i), n_i])
            x = np.linalg.lstsq(jac.T @ jac, -jac.T @ r, rcond=1e-10)[0]
            step = np.eye(4)
            step[:3, :3] = rotvec_to_matrix(x[:3])
            step[:3, 3] = x[3:]
            t_c = step @ t_c
            if np.linalg.norm(x[:3]) < 1e-8 and np.linalg.norm(x[3:]) < 1e-8:
                break
    q = transform_points(t_c, src_c)
    d = cad._scene.compute_distance(o3d.core.Tensor(q.astype(np.float32))).numpy().astype(np.float64)
    inl = d <= cfg.max_correspondence_m[-1]
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else math.inf
    return t_c, float(inl.mean()), rmse


def _icp_to_points(src_c: np.ndarray, cad: CadModel, cfg: IcpConfig,
                   init: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
    """Open3D point-to-plane ICP against the CAD points, with estimated normals."""
    import open3d as o3d  # start-up: Open3D on first use

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_c))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cad.vertices - cad._centre))
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(cfg.normal_neighbours))
    t_c = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    result = None
    for thr in cfg.max_correspondence_m:
        result = reg.registration_icp(
            src, tgt, thr, t_c, reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=cfg.max_iterations),
        )
        t_c = np.asarray(result.transformation)
    return t_c, float(result.fitness), float(result.inlier_rmse)


# --------------------------------------------------------------------------------------
# Distances and the report
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HistogramSpec:
    """Bins of the distance histogram: ``0 .. max_m`` in steps of ``bin_m``, last bin open."""

    max_m: float = 0.010
    bin_m: float = 0.00025


@dataclass(frozen=True, eq=False)
class DistanceResult:
    """Full result of :func:`measure_distances`: the report plus per-point data.

    Attributes
    ----------
    report : dict
        What :func:`distance_report` returns (JSON-ready).
    points_aligned : (N, 3) float64, metres
        The reconstruction after alignment (base frame for ``align="none"``).
    to_cad_m : (N,) float64, metres
        Distance of each reconstructed point to the CAD (for a colour map).
    samples_base : (P, 3) float64, metres, base frame
        The CAD samples coverage was measured on.
    from_cad_m : (P,) float64, metres
        Distance of each CAD sample to the nearest reconstructed point.
    """

    report: dict[str, Any]
    points_aligned: np.ndarray
    to_cad_m: np.ndarray
    samples_base: np.ndarray
    from_cad_m: np.ndarray


def distance_stats(d: np.ndarray) -> dict[str, float]:
    """``min mean median rms max p50 p90 p95 p99`` of distances (metres) as floats."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) == 0:
        raise InputError("distance_stats: no distances")
    p50, p90, p95, p99 = np.percentile(d, [50, 90, 95, 99])
    return {"min": float(d.min()), "mean": float(d.mean()), "median": float(p50),
            "rms": float(np.sqrt(np.mean(d * d))), "max": float(d.max()), "p50": float(p50),
            "p90": float(p90), "p95": float(p95), "p99": float(p99)}


def distance_histogram(d: np.ndarray, spec: HistogramSpec = HistogramSpec()) -> dict[str, Any]:
    """Histogram of distances: ``edges_m`` (B+1 floats) and ``counts`` (B ints).

    The last bin is open: it also counts every distance at or beyond its upper edge.
    """
    n_bins = int(round(spec.max_m / spec.bin_m))
    idx = np.clip(np.floor(np.asarray(d) / spec.bin_m), 0, n_bins - 1).astype(np.int64)
    counts = np.bincount(idx, minlength=n_bins)
    return {"edges_m": np.round(np.arange(n_bins + 1) * spec.bin_m, 12).tolist(), "counts": counts.tolist(),
            "last_bin_open": True, "of": "to_cad"}


def _coverage_key(threshold_m: float) -> str:
    mm = threshold_m * 1000.0
    text = f"{mm:g}".replace(".", "p")
    return f"coverage_within_{text}mm"


def measure_distances(points_base: np.ndarray, cad: CadModel, visible_samples: np.ndarray | None = None,
                      align: str = "none", coverage_threshold_m: float = 0.002, rng: RngLike = None,
                      sample_spacing_m: float = 0.0005, icp: IcpConfig | None = None,
                      histogram: HistogramSpec = HistogramSpec()) -> DistanceResult:
    """Align, then measure both directions; see :func:`distance_report` for the parameters.

    Returns
    -------
    DistanceResult
        The report and the per-point distances (for colour maps).
    """
    t0 = time.perf_counter()
    pts = check_points(points_base, "points_base")
    if len(pts) == 0:
        raise InputError("distance_report: the reconstruction has no points")
    coverage_threshold_m = check_positive(coverage_threshold_m, "coverage_threshold_m")
    gen = np.random.default_rng(rng)
    alignment = align_with_info(pts, cad, align, gen, icp)
    aligned = alignment.points_aligned

    to_cad = cad.distance(aligned)
    if visible_samples is None:
        samples, _ = cad.sample_surface(sample_spacing_m, gen)
        coverage_over = "whole CAD surface" if cad.is_mesh else "CAD points"
    else:
        samples = check_points(visible_samples, "visible_samples")
        coverage_over = "visible CAD surface"
    if len(samples) == 0:
        raise EmptyRegionError("distance_report: no CAD surface samples to measure coverage on "
                               "(no part of the CAD is visible from the given views)")
    from_cad, _ = KDTree(aligned, cad._centre).query(samples)

    coverage = float(np.mean(from_cad <= coverage_threshold_m))
    from_stats: dict[str, Any] = distance_stats(from_cad)
    from_stats.update({_coverage_key(coverage_threshold_m): coverage, "coverage": coverage,
                       "coverage_threshold_m": coverage_threshold_m, "samples": int(len(samples)),
                       "coverage_over": coverage_over,
                       "note": "CAD samples to the nearest reconstructed point; adds up to about half "
                               "the reconstruction's point spacing"})
    to_stats = distance_stats(to_cad)
    report: dict[str, Any] = {
        "units": "m",
        "alignment": alignment.method,
        "recon2cad": alignment.recon2cad.tolist(),
        "alignment_info": alignment.info,
        "cad_kind": cad.kind,
        "points": int(len(pts)),
        "to_cad": to_stats,
        "from_cad": from_stats,
        "hausdorff_m": max(to_stats["max"], from_stats["max"]),
        "histogram": distance_histogram(to_cad, histogram),
    }
    if cad.is_mesh and cad.is_watertight:
        sd = cad.signed_distance(aligned)
        report["to_cad_signed"] = {"mean": float(sd.mean()), "median": float(np.median(sd)),
                                   "outside_fraction": float(np.mean(sd > 0)),
                                   "note": "positive outside the CAD solid"}
    report["time_s"] = time.perf_counter() - t0
    return DistanceResult(report, aligned, to_cad, samples, from_cad)


def distance_report(points_base: np.ndarray, cad: CadModel, visible_samples: np.ndarray | None = None,
                    align: str = "none", coverage_threshold_m: float = 0.002, rng: RngLike = None,
                    sample_spacing_m: float = 0.0005, icp: IcpConfig | None = None,
                    histogram: HistogramSpec = HistogramSpec()) -> dict[str, Any]:
    """Accuracy and coverage of a reconstruction against a CAD model, as a JSON-ready dict.

    Parameters
    ----------
    points_base : (N, 3) float64, metres, base frame
        The reconstructed workpiece.
    cad : CadModel
        The true surface, base frame.
    visible_samples : (P, 3) float64, metres, base frame, or None
        CAD samples to measure coverage on, usually :func:`visible_surface_samples`. None:
        the whole CAD surface sampled at ``sample_spacing_m`` (for a point-cloud CAD: its
        points).
    align : {"none", "bbox", "icp"}
        See :func:`align`. The samples stay where they are; the points move.
    coverage_threshold_m : float, metres
        A CAD sample counts as covered when a reconstructed point is this close.
    rng : numpy.random.Generator, int or None
        Random source (CAD sampling, ICP subset).
    sample_spacing_m : float, metres
        Spacing of the CAD samples when ``visible_samples`` is None.
    icp : IcpConfig or None
    histogram : HistogramSpec

    Returns
    -------
    dict
        All lengths in metres::

            alignment       "none" | "bbox" | "icp"
            recon2cad       4x4 nested list, the alignment applied to the points
            alignment_info  bbox translation_m, or ICP fitness / inlier_rmse_m
            cad_kind        "mesh" | "points"
            points          N
            to_cad          {min, mean, median, rms, max, p50, p90, p95, p99}: point -> CAD
            from_cad        same stats for CAD sample -> nearest point, plus
                            coverage_within_2mm (key named after the threshold), coverage,
                            coverage_threshold_m, samples (P), coverage_over
            hausdorff_m     max of both directions' max
            histogram       {edges_m (41), counts (40), last_bin_open}: of to_cad, 0-10 mm
            to_cad_signed   {mean, median, outside_fraction}, only for a watertight mesh
            time_s          seconds spent

        ``from_cad`` treats the reconstruction as points (nearest neighbour), so it is
        larger than the distance to the reconstructed surface by up to about half the
        point spacing. Per-point distances are in :func:`measure_distances`' result.

    Raises
    ------
    InputError
        If there are no points or an argument is invalid.
    EmptyRegionError
        If ``visible_samples`` is empty.
    """
    return measure_distances(points_base, cad, visible_samples, align, coverage_threshold_m, rng,
                             sample_spacing_m, icp, histogram).report


# --------------------------------------------------------------------------------------
# Ground truth and the `cadless evaluate` backend
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Truth:
    """The parts of ``truth/truth.json`` that evaluation needs.

    Attributes
    ----------
    stl_path : Path
        The true workpiece surface (base frame, metres).
    table : TablePlane
    views : tuple of CameraView
        The TRUE camera poses of every frame, with the camera's intrinsics and range.
    """

    stl_path: Path
    table: TablePlane
    views: tuple[CameraView, ...]


def read_truth(truth_dir: str | os.PathLike) -> Truth:
    """Read ``truth_dir/truth.json`` (written by the simulator).

    Schema (extra fields are ignored)::

        {"format": "cadless-truth", "version": 1,
         "workpiece": {"stl": "workpiece.stl"},
         "table": {"height_m": 0.0, "normal": [0, 0, 1]},
         "camera": {"width", "height", "fx", "fy", "cx", "cy", "min_range_m", "max_range_m"},
         "errors": {"max_incidence_deg": 75},
         "frames": [{"cam2base": 4x4}, ...]}

    ``min_range_m``/``max_range_m`` default to 0 and infinity, ``max_incidence_deg`` to 75,
    ``table`` to the plane z = 0, ``workpiece.stl`` to ``"workpiece.stl"``.

    Raises
    ------
    InputError
        If the file or the STL it names is missing, or a field is invalid; the message
        names the file and the field.
    """
    root = Path(truth_dir)
    f = root / "truth.json"
    data = read_json(f, "truth file not found")
    if not isinstance(data, dict):
        raise InputError(f"{f}: expected a JSON object")
    if data.get("format", TRUTH_FORMAT) != TRUTH_FORMAT:
        raise InputError(f"{f} format: expected {TRUTH_FORMAT!r}, got {data.get('format')!r}")
    if data.get("version", TRUTH_VERSION) != TRUTH_VERSION:
        raise InputError(f"{f} version: unsupported version {data.get('version')!r} (expected {TRUTH_VERSION})")

    wp = data.get("workpiece", {})
    stl = wp.get("stl", "workpiece.stl") if isinstance(wp, dict) else None
    if not isinstance(stl, str) or not stl or Path(stl).is_absolute() or ".." in Path(stl).parts:
        raise InputError(f"{f} workpiece.stl: expected a file name inside {root}, got {stl!r}")
    stl_path = root / stl
    if not stl_path.is_file():
        raise InputError(f"{stl_path}: true workpiece surface not found (named by {f})")

    table_d = data.get("table", {}) or {}
    try:
        table = TablePlane(float(table_d.get("height_m", 0.0)), tuple(table_d.get("normal", (0.0, 0.0, 1.0))))
    except (TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{f} table: {exc}") from None

    cam = data.get("camera")
    if not isinstance(cam, dict):
        raise InputError(f"{f} camera: expected an object")
    errors = data.get("errors", {}) or {}
    try:
        intr = {k: float(cam[k]) for k in ("width", "height", "fx", "fy", "cx", "cy")}
        if not (intr["width"].is_integer() and intr["height"].is_integer()):
            raise InputError(f"{f} camera: width and height must be whole pixels")
        min_r = float(cam.get("min_range_m", 0.0))
        max_r = float(cam.get("max_range_m", math.inf))
        max_inc = float(errors.get("max_incidence_deg", 75.0)) if isinstance(errors, dict) else 75.0
    except KeyError as exc:
        raise InputError(f"{f} camera: missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{f} camera: expected numbers ({exc})") from None

    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{f} frames: expected a non-empty list")
    views = []
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "cam2base" not in fr:
            raise InputError(f"{f} frames[{i}]: missing cam2base")
        cam2base = check_transform(fr["cam2base"], f"{f} frames[{i}].cam2base")
        try:
            views.append(CameraView(cam2base, CameraIntrinsics(int(intr["width"]), int(intr["height"]), intr["fx"],
                                                               intr["fy"], intr["cx"], intr["cy"]), min_r, max_r, max_inc))
        except InputError as exc:
            raise InputError(f"{f} camera: {exc}") from None
    return Truth(stl_path, table, tuple(views))


def _read_points(path: Path) -> np.ndarray:
    import open3d as o3d  # start-up: Open3D on first use

    if not path.is_file():
        raise InputError(f"{path}: reconstruction not found")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        try:
            cloud = o3d.io.read_point_cloud(str(path))
        except Exception as exc:
            raise InputError(f"{path}: cannot read point cloud ({exc})") from None
    pts = np.asarray(cloud.points, dtype=np.float64)
    if len(pts) == 0:
        raise InputError(f"{path}: reconstruction is unreadable or has no points")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{path}: reconstruction has non-finite coordinates")
    return pts


def evaluate_output(out_dir: str | os.PathLike, truth_dir: str | os.PathLike | None = None,
                    cad_path: str | os.PathLike | None = None, cad2base: Any = None, align: str = "auto",
                    sample_spacing_m: float = 0.0005, coverage_threshold_m: float = 0.002,
                    rng: RngLike = 0, cad_unit: str = "auto") -> dict[str, Any]:
    """Backend of ``cadless evaluate``: measure ``OUT/workpiece.ply`` and fill ``accuracy``.

    With ``truth_dir`` the CAD is ``truth_dir/workpiece.stl`` and coverage is measured on
    the part of it that the true camera views of ``truth.json`` could see, with the table
    as occluder. With ``cad_path`` (+ ``cad2base``) no views are known, so coverage is over
    the whole CAD surface (a mesh) or over all its points (a point-cloud CAD); the result
    says which in ``from_cad.coverage_over``, and unseen faces (the bottom) count as not
    covered.

    Parameters
    ----------
    out_dir : path
        A run output folder with ``workpiece.ply`` (base frame) and ``metrics.json``.
    truth_dir : path or None
        A simulator ``truth/`` folder.
    cad_path : path or None
        A CAD file (see :func:`load_cad`); exclusive with ``truth_dir``.
    cad2base : (4, 4) array_like, path or None
        Placement of ``cad_path`` in the base frame (a path: :func:`read_matrix_file`).
    align : {"auto", "none", "bbox", "icp", "global"}
        See :func:`align`. ``auto``: none for the truth or a CAD placed by ``cad2base``,
        or when the CAD already overlaps the reconstruction (it is in the base frame);
        else ``global`` (a CAD in its own frame). An ICP or global alignment must be
        credible (:func:`check_alignment`).
    sample_spacing_m : float, metres
        Spacing of the CAD samples for coverage.
    coverage_threshold_m : float, metres
    rng : numpy.random.Generator, int or None
        Seeded by default so that the same inputs give the same numbers.
    cad_unit : {"auto", "m", "mm"}
        Length unit of ``cad_path`` (see :mod:`cadless.evaluate.units`).

    Returns
    -------
    dict
        The report of :func:`distance_report` plus ``cad`` (source, path, kind, unit,
        cad2base, views), ``alignment_choice`` and ``meaningful`` (which direction measures
        the CAD: in a scene the reconstruction holds more than the CAD, and only CAD ->
        reconstruction does), as written to ``metrics.json["accuracy"]``. Other keys of
        ``metrics.json`` are kept; the file is replaced atomically.

    Raises
    ------
    InputError
        If ``workpiece.ply``, ``metrics.json``, ``truth.json``, the STL or the CAD file is
        missing or invalid, or not exactly one of ``truth_dir`` and ``cad_path`` is given.
    StageError
        If an ICP or global alignment is not credible.
    """
    t0 = time.perf_counter()
    out = _check_evaluate_args(out_dir, truth_dir, cad_path, cad2base, align)
    metrics_path = out / "metrics.json"
    metrics = read_metrics(metrics_path)
    points, gen = _read_points(out / "workpiece.ply"), np.random.default_rng(rng)
    icp = _icp_for_voxel(float((metrics.get("model") or {}).get("voxel_size_m") or 0.0))
    tol = icp.max_correspondence_m[-1]  # also how near the CAD must be to count as placed
    if truth_dir is not None:
        cad, samples, cad_info = _truth_cad(truth_dir, sample_spacing_m, gen)
        choice = ("none", "the truth is in the base frame") if align == "auto" else (align, "--align")
    else:
        cad, cad_info = _user_cad(cad_path, cad2base, cad_unit, points)
        samples, choice = None, _choose_alignment(align, cad, points, cad2base is not None, tol)
    with _library("measuring the distances to the CAD"):
        result = measure_distances(points, cad, samples, choice[0], coverage_threshold_m, gen, sample_spacing_m, icp)
    report = result.report
    check_alignment(Alignment(report["alignment"], result.points_aligned, np.asarray(report["recon2cad"]),
                              report["alignment_info"]), registration.MIN_FITNESS)
    report.update(cad=cad_info, alignment_choice={"method": choice[0], "reason": choice[1]},
                  meaningful=_meaningful(metrics, cad_info), sample_spacing_m=float(sample_spacing_m),
                  time_s=time.perf_counter() - t0)
    metrics["accuracy"] = report
    write_metrics(metrics_path, metrics)
    fc = report["from_cad"]
    log.info("evaluate: %d points, mean %.3f mm to CAD, coverage %.1f%% (%s)", report["points"],
             1000 * report["to_cad"]["mean"], 100 * fc["coverage"], fc["coverage_over"])
    return report


def _check_evaluate_args(out_dir: str | os.PathLike, truth_dir: object, cad_path: object, cad2base: object,
                         align: str) -> Path:
    """The run folder; refuses what ``cadless evaluate`` cannot combine, naming the options."""
    if (truth_dir is None) == (cad_path is None):
        raise InputError("evaluate: give exactly one of --truth DIR and --cad FILE")
    if truth_dir is not None and cad2base is not None:
        raise InputError("evaluate: --cad2base goes with --cad, not with --truth (truth is in the base frame)")
    if align not in ("auto", *ALIGN_METHODS):
        raise InputError(f"--align: expected auto or one of {', '.join(ALIGN_METHODS)}, got {align!r}")
    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"{out}: output folder not found")
    return out


def _icp_for_voxel(voxel_m: float) -> IcpConfig:
    """ICP correspondence distances for a model fused at ``voxel_m`` (0: unknown); the last
    one is also the overlap tolerance of the alignment choice."""
    tol = max(IcpConfig().max_correspondence_m[-1], 2.0 * voxel_m)
    return IcpConfig(max_correspondence_m=(max(0.015, 6 * voxel_m), max(0.006, 3 * voxel_m), tol))


def _library(what: str) -> Any:
    return library_errors("evaluate", what)


def _truth_cad(truth_dir: Any, spacing_m: float, gen: np.random.Generator) -> tuple[CadModel, np.ndarray, dict]:
    truth = read_truth(truth_dir)
    cad = load_cad(truth.stl_path)
    if not cad.is_mesh:
        raise InputError(f"{truth.stl_path}: the true workpiece must be a triangle mesh")
    with _library("ray casting the true surface's visibility"):
        samples = visible_surface_samples(cad, truth.views, spacing_m, (truth.table,), gen)
    if len(samples) == 0:
        raise EmptyRegionError(f"{Path(truth_dir) / 'truth.json'}: no part of the workpiece is visible "
                               f"from the {len(truth.views)} true camera views")
    info = {"source": "truth", "path": str(truth.stl_path), "kind": cad.kind, "unit": "m", "cad2base": None,
            "views": len(truth.views), "table_height_m": truth.table.height_m}
    return cad, samples, info


def _user_cad(cad_path: Any, cad2base: Any, cad_unit: str, points: np.ndarray) -> tuple[CadModel, dict]:
    """The user's CAD in metres (unit chosen or detected), placed by ``cad2base`` when given."""
    m = None
    if cad2base is not None:
        m = read_matrix_file(cad2base) if isinstance(cad2base, (str, os.PathLike)) else \
            check_transform(cad2base, "cad2base")
    raw = load_cad(cad_path)
    # Sizes compare without the placement; a placement is rigid.
    scale, unit, why = cad_unit_scale(cad_unit, raw.vertices, points, str(cad_path))
    cad = load_cad(cad_path, m, scale) if (scale != 1.0 or m is not None) else raw
    log.info("CAD unit %s (%s)", unit, why)
    info = {"source": "cad", "path": str(Path(cad_path)), "kind": cad.kind, "unit": unit, "unit_reason": why,
            "cad2base": None if m is None else m.tolist(), "views": None}
    return cad, info


def _choose_alignment(align: str, cad: CadModel, points: np.ndarray, placed: bool, tol: float) -> tuple[str, str]:
    """``auto``: none for a placed CAD or one that already overlaps the reconstruction, else global."""
    if align != "auto":
        return align, "--align"
    if placed:
        return "none", "--cad2base places the CAD in the base frame"
    sub = points[np.linspace(0, len(points) - 1, min(len(points), 20_000)).astype(np.int64)]
    with _library("measuring the CAD's overlap"):
        near = float(np.mean(cad.distance(sub) <= tol))
    if near >= registration.MIN_FITNESS:
        return "none", f"{100 * near:.0f} % of the reconstruction lies within {tol * 1e3:.1f} mm of the CAD as " \
                       "given: it is in the base frame"
    return "global", f"only {100 * near:.0f} % of the reconstruction lies within {tol * 1e3:.1f} mm of the CAD as " \
                     "given: the CAD is in its own frame (no --cad2base): registered globally, then ICP"


def _meaningful(metrics: dict[str, Any], cad_info: dict[str, Any]) -> dict[str, Any]:
    """Which direction measures the CAD here (the report shows only that one)."""
    mode = (metrics.get("extraction") or {}).get("mode")
    if mode == "scene" and cad_info.get("source") == "cad":
        return {"to_cad": False, "from_cad": True,
                "why": "the reconstruction holds the scene around the CAD model (scene mode), which the model "
                       "does not: workpiece -> CAD is not meaningful, CAD -> reconstruction is"}
    return {"to_cad": True, "from_cad": True, "why": ""}
