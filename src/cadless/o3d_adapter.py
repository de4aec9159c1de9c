"""The one place that converts between cadless's numpy types and Open3D objects.

Conventions translated here and nowhere else:

* Open3D's integration takes an *extrinsic* that maps world to camera; cadless passes
  ``cam2base`` and this module inverts it (:func:`extrinsic_tensor`).
* Depth images stay in scan units (uint16) with the scan's ``depth_scale``.
* Colours are float RGB in [0, 1] on the cadless side.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from cadless.errors import InputError
from cadless.geometry import invert_transform
from cadless.camera import CameraIntrinsics
from cadless.surface import Mesh, PointSet


def device(name: str = "auto") -> o3c.Device:
    """Open3D device: ``"auto"`` picks CUDA:0 when Open3D sees a GPU, else CPU:0."""
    if name == "auto":
        return o3c.Device("CUDA:0") if o3c.cuda.is_available() else o3c.Device("CPU:0")
    return o3c.Device(name)


def integration_intrinsic_tensor(camera: CameraIntrinsics, x0: int = 0, y0: int = 0) -> o3c.Tensor:
    """Intrinsics for Open3D's TSDF integration of an image cropped at column x0, row y0.

    cadless (like OpenCV and the scan folder) puts pixel centres at integer coordinates.
    Open3D's voxel-block integration projects a voxel to (u, v) and reads the pixel
    ``int(u), int(v)``, i.e. it treats pixel i as covering [i, i + 1). Shifting the
    principal point by half a pixel makes that truncation pick the nearest pixel;
    without it every view's surface moves by half a pixel (0.27 mm across the view at
    0.5 m on a D415 at 1280x720), differently per view.
    """
    k = camera.matrix()
    k[0, 2] += 0.5 - x0
    k[1, 2] += 0.5 - y0
    return o3c.Tensor(k, o3c.float64)


def extrinsic_tensor(cam2base: np.ndarray) -> o3c.Tensor:
    """Open3D extrinsic (world -> camera, i.e. ``base2cam``) from ``cam2base``."""
    return o3c.Tensor(invert_transform(cam2base), o3c.float64)


def image(array: np.ndarray, dev: o3c.Device | None = None) -> o3d.t.geometry.Image:
    """Open3D tensor image sharing or copying ``array`` (H, W) or (H, W, C)."""
    img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(array)))
    return img if dev is None or dev.get_type() == o3c.Device.CPU else img.to(dev)


def mesh_from_o3d(mesh: o3d.t.geometry.TriangleMesh) -> Mesh:
    """cadless :class:`Mesh` from an Open3D tensor mesh (normals/colours zero if absent)."""
    v = mesh.vertex.positions.cpu().numpy().astype(np.float64)
    tri = mesh.triangle.indices.cpu().numpy().astype(np.int32) if "indices" in mesh.triangle \
        else np.zeros((0, 3), np.int32)
    n = mesh.vertex.normals.cpu().numpy().astype(np.float64) if "normals" in mesh.vertex \
        else np.zeros_like(v)
    c = mesh.vertex.colors.cpu().numpy().astype(np.float64) if "colors" in mesh.vertex \
        else np.zeros_like(v)
    return Mesh(v, tri, n, np.clip(c, 0.0, 1.0))


def mesh_to_o3d(mesh: Mesh) -> o3d.t.geometry.TriangleMesh:
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3c.Tensor(mesh.vertices_m.astype(np.float32))
    m.vertex.normals = o3c.Tensor(mesh.normals.astype(np.float32))
    m.vertex.colors = o3c.Tensor(mesh.colors.astype(np.float32))
    m.triangle.indices = o3c.Tensor(mesh.triangles.astype(np.int32))
    return m


def points_to_o3d(points: PointSet) -> o3d.t.geometry.PointCloud:
    pc = o3d.t.geometry.PointCloud(o3c.Tensor(points.points_m.astype(np.float32)))
    pc.point.normals = o3c.Tensor(points.normals.astype(np.float32))
    pc.point.colors = o3c.Tensor(points.colors.astype(np.float32))
    return pc


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> None:
    """Write a binary PLY mesh with vertex normals and 8-bit colours."""
    legacy = mesh_to_o3d(mesh).to_legacy()
    if not o3d.io.write_triangle_mesh(str(path), legacy, write_ascii=False, compressed=False):
        raise OSError(f"{path}: could not write mesh")


def write_points(path: str | os.PathLike, points: PointSet) -> None:
    """Write a binary PLY point cloud with normals and colours."""
    if not o3d.t.io.write_point_cloud(str(path), points_to_o3d(points), write_ascii=False):
        raise OSError(f"{path}: could not write point cloud")


def read_points(path: str | os.PathLike) -> PointSet:
    """Read a PLY point cloud (positions, and normals/colours when present).

    Raises
    ------
    InputError
        If the file is missing, unreadable or has no points.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    pc = o3d.t.io.read_point_cloud(str(p))
    if "positions" not in pc.point or len(pc.point.positions) == 0:
        raise InputError(f"{p}: no points (empty or unreadable point cloud)")
    pts = pc.point.positions.numpy().astype(np.float64)
    nrm = pc.point.normals.numpy().astype(np.float64) if "normals" in pc.point else np.zeros_like(pts)
    col = pc.point.colors.numpy().astype(np.float64) if "colors" in pc.point else np.zeros_like(pts)
    if col.size and col.max() > 1.0:
        col = col / 255.0
    return PointSet(pts, nrm, col)


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read a triangle mesh (PLY/STL/OBJ). Raises :class:`InputError` if missing or empty."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    m = o3d.t.io.read_triangle_mesh(str(p))
    if "positions" not in m.vertex or len(m.vertex.positions) == 0:
        raise InputError(f"{p}: no vertices (empty or unreadable mesh)")
    return mesh_from_o3d(m)


class RayCaster:
    """First hits of rays on a triangle mesh (Open3D's BVH ``RaycastingScene``).

    Parameters
    ----------
    mesh : Mesh
        Base frame, metres.
    """

    def __init__(self, mesh: Mesh):
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3c.Tensor(np.asarray(mesh.vertices_m, np.float32)),
                                  o3c.Tensor(np.asarray(mesh.triangles, np.uint32)))

    def cast(self, origins_m: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hit points and triangle ids of rays.

        Parameters
        ----------
        origins_m : (N, 3) float, metres
        directions : (N, 3) float, unit

        Returns
        -------
        hits_m : (N, 3) float64, metres, NaN where a ray misses
        triangle : (N,) int64, -1 where a ray misses
        """
        o = np.asarray(origins_m, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        res = self._scene.cast_rays(o3c.Tensor(np.hstack([o, d]).astype(np.float32)))
        t = res["t_hit"].numpy().astype(np.float64)
        tri = res["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        tri[miss] = -1
        hits = o + d * np.where(miss, np.nan, t)[:, None]
        return hits, tri


def odometry_frame(color: np.ndarray, depth: np.ndarray, stride: int = 2) -> o3d.t.geometry.RGBDImage:
    """An Open3D tensor RGB-D image for odometry, subsampled by ``stride``.

    Depth keeps every ``stride``-th pixel (no averaging across depth edges); colour is
    box-filtered over the ``stride`` x ``stride`` cell that starts at that pixel (its centre
    sits half an original pixel off the depth sample; on the simulated sweep this tracked
    better than a centred Gaussian, 0.64 vs 0.74 mm mean pose error, with fewer retries).
    Intrinsics: :func:`odometry_intrinsic_tensor`.

    Parameters
    ----------
    color : (H, W, 3) uint8, RGB
    depth : (H, W) uint16, scan units
    stride : int
        1 (full resolution) or 2 (half resolution, the default).
    """
    import cv2  # start-up: OpenCV on first use

    if stride > 1:
        c = cv2.blur(color, (stride, stride), anchor=(0, 0))
        c = np.ascontiguousarray(c[::stride, ::stride])
        d = np.ascontiguousarray(depth[::stride, ::stride])
    else:
        c, d = np.ascontiguousarray(color), np.ascontiguousarray(depth)
    return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(o3c.Tensor(c)), o3d.t.geometry.Image(o3c.Tensor(d)))


def odometry_intrinsic_tensor(camera: CameraIntrinsics, stride: int = 2) -> o3c.Tensor:
    """3x3 intrinsics of :func:`odometry_frame`'s images: pixel ``u'`` is original ``stride * u'``."""
    k = camera.matrix()
    k[:2] /= stride
    return o3c.Tensor(k, o3c.float64)


def rgbd_odometry_source2target(source: o3d.t.geometry.RGBDImage, target: o3d.t.geometry.RGBDImage,
                                intrinsic: o3c.Tensor, init_source2target: np.ndarray, depth_scale: float,
                                depth_max_m: float, iterations: tuple[int, ...] = (10, 5, 3),
                                method: str = "hybrid") -> tuple[np.ndarray, float, float]:
    """Open3D tensor multi-scale RGB-D odometry (Eq. 2 of the papers for ``"hybrid"``).

    Returns
    -------
    source2target : (4, 4) float64
        Maps points in the source camera frame to the target camera frame.
    fitness : float
        Inlier correspondences / valid target pixels (Open3D's definition), 0..1.
    inlier_rmse : float
        Open3D's RMS of the inlier residuals (mixed units for hybrid; small is good).
        When Open3D finds the system singular (too few valid pixels), the pair comes back
        as failed: a NaN transform, fitness 0 and an infinite residual.
    """
    m = {"hybrid": o3d.t.pipelines.odometry.Method.Hybrid,
         "intensity": o3d.t.pipelines.odometry.Method.Intensity,
         "point_to_plane": o3d.t.pipelines.odometry.Method.PointToPlane}[method]
    crit = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(int(k)) for k in iterations]
    try:
        res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
            source, target, intrinsic, o3c.Tensor(np.asarray(init_source2target, np.float64)),
            float(depth_scale), float(depth_max_m), crit, m)
    except RuntimeError as e:
        if "Singular" not in str(e):
            raise
        # Too few valid correspondences for a 6-DoF solve: a failed pair, not a crash.
        return np.full((4, 4), np.nan), 0.0, math.inf
    return _rigid(res.transformation.numpy()), float(res.fitness), float(res.inlier_rmse)


def _rigid(m: np.ndarray) -> np.ndarray:
    """Nearest rigid transform (SVD): Open3D's odometry composes its updates without
    re-orthonormalising, so its rotation drifts from SO(3) by up to ~1e-3 on large
    corrections, which chaining then amplifies."""
    m = np.array(m, dtype=np.float64)
    u, _, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = m[:3, 3]
    return out


def odometry_information(source: o3d.t.geometry.RGBDImage, target: o3d.t.geometry.RGBDImage,
                         intrinsic: o3c.Tensor, source2target: np.ndarray, dist_threshold_m: float,
                         depth_scale: float, depth_max_m: float) -> np.ndarray:
    """(6, 6) float64 information matrix of an odometry edge (Open3D's, rotation first)."""
    info = o3d.t.pipelines.odometry.compute_odometry_information_matrix(
        source.depth, target.depth, intrinsic, o3c.Tensor(np.asarray(source2target, np.float64)),
        float(dist_threshold_m), float(depth_scale), float(depth_max_m))
    return info.numpy().astype(np.float64)


def optimize_pose_graph(cam2world: np.ndarray, edges: list[tuple[int, int, np.ndarray, np.ndarray, bool]],
                        max_correspondence_m: float, edge_prune_threshold: float = 0.25,
                        preference_loop_closure: float = 1.0) -> np.ndarray:
    """Open3D pose-graph optimisation (Levenberg-Marquardt, line process for loop closures).

    Parameters
    ----------
    cam2world : (N, 4, 4) float64
        Initial camera poses (Open3D's node ``pose`` is camera -> world, as here).
    edges : list of (source, target, source2target, information, uncertain)
        ``source2target`` maps points in camera ``source`` to camera ``target`` (Open3D's
        edge convention); ``uncertain`` marks loop closures that may be pruned.
    max_correspondence_m : float
        Open3D's ``max_correspondence_distance`` (used to scale the line process).

    Returns
    -------
    (N, 4, 4) float64 optimised cam2world, node 0 held fixed.
    """
    reg = o3d.pipelines.registration
    graph = reg.PoseGraph()
    for c in cam2world:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(c, np.float64)))
    for s, t, s2t, info, uncertain in edges:
        # Open3D's edge(s, t) takes the odometry of source s to target t, with node poses
        # camera -> world (checked: consistent poses are a fixed point of the optimiser).
        graph.edges.append(reg.PoseGraphEdge(int(s), int(t), np.asarray(s2t, np.float64),
                                             np.asarray(info, np.float64), uncertain=bool(uncertain)))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=float(max_correspondence_m),
                                          edge_prune_threshold=float(edge_prune_threshold),
                                          preference_loop_closure=float(preference_loop_closure),
                                          reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    return np.stack([np.asarray(n.pose) for n in graph.nodes])
