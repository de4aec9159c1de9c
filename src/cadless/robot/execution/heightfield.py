"""The true workpiece as a height map: vertical rays cast on the CAD mesh (for MuJoCo).

MuJoCo collides a mesh as its convex hull, which is wrong for a scanned top surface with
hollows; a heightfield (a grid of heights above the table) collides as the surface
itself. :func:`heightfield_from_mesh` casts one vertical ray per grid cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_points, check_positive


@dataclass(frozen=True, eq=False)
class HeightField:
    """Heights on a regular grid, base frame.

    Attributes
    ----------
    heights_m : (rows, cols) float64, metres, base frame z
        ``heights_m[r, c]`` is the surface height at ``x = xs_m[c]``, ``y = ys_m[r]``;
        the table height where the ray misses the workpiece.
    xs_m : (cols,) float64, metres
    ys_m : (rows,) float64, metres
    table_z_m : float, metres
    """

    heights_m: np.ndarray
    xs_m: np.ndarray
    ys_m: np.ndarray
    table_z_m: float

    @property
    def cell_m(self) -> float:
        """Grid spacing, metres."""
        return float(self.xs_m[1] - self.xs_m[0])

    def height_at(self, xy_m: np.ndarray) -> np.ndarray:
        """Bilinear height at (N, 2) base-frame points (clamped to the grid), (N,) metres."""
        xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
        fx = np.clip((xy[:, 0] - self.xs_m[0]) / self.cell_m, 0, len(self.xs_m) - 1.000001)
        fy = np.clip((xy[:, 1] - self.ys_m[0]) / self.cell_m, 0, len(self.ys_m) - 1.000001)
        c0, r0 = fx.astype(int), fy.astype(int)
        tx, ty = fx - c0, fy - r0
        h = self.heights_m
        return ((1 - tx) * (1 - ty) * h[r0, c0] + tx * (1 - ty) * h[r0, c0 + 1]
                + (1 - tx) * ty * h[r0 + 1, c0] + tx * ty * h[r0 + 1, c0 + 1])


def heightfield_from_mesh(vertices_base: np.ndarray, triangles: np.ndarray, cell_m: float = 0.0005,
                          margin_m: float = 0.02, table_z_m: float | None = None) -> HeightField:
    """Ray-cast a triangle mesh straight down on a grid covering it plus a margin.

    Parameters
    ----------
    vertices_base : (V, 3) float64, metres, base frame
    triangles : (M, 3) int
    cell_m : float, metres
        Grid spacing.
    margin_m : float, metres
        Table margin around the mesh's xy bounding box.
    table_z_m : float, metres, optional
        Height where rays miss (default: the mesh's lowest z).

    Returns
    -------
    HeightField

    Raises
    ------
    InputError
        If the mesh is empty or ``cell_m`` is not positive.
    """
    import open3d as o3d

    v = check_points(vertices_base, "vertices_base")
    t = np.asarray(triangles)
    if len(v) == 0 or t.ndim != 2 or len(t) == 0:
        raise InputError("heightfield_from_mesh: the mesh has no triangles")
    cell_m = check_positive(cell_m, "cell_m")
    lo, hi = v.min(0), v.max(0)
    table = float(lo[2]) if table_z_m is None else float(table_z_m)
    xs = np.arange(lo[0] - margin_m, hi[0] + margin_m + cell_m / 2, cell_m)
    ys = np.arange(lo[1] - margin_m, hi[1] + margin_m + cell_m / 2, cell_m)
    centre = 0.5 * (lo + hi)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((v - centre).astype(np.float32)),
                        o3d.core.Tensor(t.astype(np.uint32)))
    gx, gy = np.meshgrid(xs, ys)
    top = hi[2] + 0.01
    rays = np.zeros((gx.size, 6), dtype=np.float32)
    rays[:, 0] = gx.ravel() - centre[0]
    rays[:, 1] = gy.ravel() - centre[1]
    rays[:, 2] = top - centre[2]
    rays[:, 5] = -1.0
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    z = np.where(np.isfinite(hit), top - hit, table)
    return HeightField(np.maximum(z, table).reshape(gx.shape), xs, ys, table)
