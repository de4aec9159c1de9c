"""The one place that converts between cadless's numpy types and Open3D objects.

Conventions translated here and nowhere else:

* Open3D's integration takes an *extrinsic* that maps world to camera; cadless passes
  ``cam2base`` and this module inverts it (:func:`extrinsic_tensor`).
* Depth images stay in scan units (uint16) with the scan's ``depth_scale``.
* Colours are float RGB in [0, 1] on the cadless side.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from cadless.errors import InputError
from cadless.geometry import invert_transform
from cadless.scan.folder import CameraIntrinsics
from cadless.surface import Mesh, PointSet


def device(name: str = "auto") -> o3c.Device:
    """Open3D device: ``"auto"`` picks CUDA:0 when Open3D sees a GPU, else CPU:0."""
    if name == "auto":
        return o3c.Device("CUDA:0") if o3c.cuda.is_available() else o3c.Device("CPU:0")
    return o3c.Device(name)


def intrinsic_tensor(camera: CameraIntrinsics) -> o3c.Tensor:
    """3x3 float64 intrinsic matrix as an Open3D tensor (Open3D wants it on the CPU)."""
    return o3c.Tensor(camera.matrix(), o3c.float64)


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


def statistical_inlier_mask(points_m: np.ndarray, nb_neighbors: int, std_ratio: float) -> np.ndarray:
    """(N,) bool: points whose mean distance to their neighbours is within ``std_ratio`` sigma."""
    if len(points_m) <= nb_neighbors:
        return np.ones(len(points_m), bool)
    pc = o3d.t.geometry.PointCloud(o3c.Tensor(points_m.astype(np.float32)))
    _, mask = pc.remove_statistical_outliers(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return mask.numpy().astype(bool)
