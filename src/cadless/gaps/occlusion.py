"""Lines of sight through the space grid: what blocks a camera's view of a gap.

Everything that is not seen-through space can block a view: the measured surface, and
the unseen space too (it may hold anything). The boundary of the free space, as voxel
faces, is a closed triangle mesh (two triangles per face between a free and a non-free
voxel); Open3D's ``RaycastingScene`` tests millions of segments against it per second.
Outside the grid counts as free (the cameras are there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadless.gaps.frontier import FACE_OFFSETS, shifted
from cadless.gaps.space import FREE, SpaceGrid

#: The four corners of a unit voxel face, per face direction, as offsets from the voxel centre.
_FACE_CORNERS = {}
for _ax in range(3):
    _u, _v = [a for a in range(3) if a != _ax]
    for _sign in (1, -1):
        corners = np.zeros((4, 3))
        corners[:, _ax] = 0.5 * _sign
        for _k, (_a, _b) in enumerate(((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))):
            corners[_k, _u], corners[_k, _v] = _a, _b
        _FACE_CORNERS[(_ax, _sign)] = corners


@dataclass(frozen=True, eq=False)
class BoundaryMesh:
    """The free-space boundary as triangles (base frame, metres)."""

    vertices_m: np.ndarray
    triangles: np.ndarray


def free_boundary_mesh(grid: SpaceGrid, states: np.ndarray | None = None) -> BoundaryMesh:
    """Triangles of every face between a non-free voxel and a free one (or the grid's outside)."""
    s = grid.states if states is None else states
    solid = s != FREE
    verts, tris = [], []
    base = 0
    for off in FACE_OFFSETS:
        exposed = solid & ~shifted(solid, off, False)  # the neighbour is free, or outside the grid
        idx = np.argwhere(exposed)
        if len(idx) == 0:
            continue
        ax = int(np.flatnonzero(off)[0])
        corners = _FACE_CORNERS[(ax, int(off[ax]))]
        centre = grid.centres_m(idx)
        v = (centre[:, None, :] + corners[None] * grid.voxel_m).reshape(-1, 3)
        q = base + 4 * np.arange(len(idx))[:, None]
        tris.append(np.concatenate([q + [0, 1, 2], q + [0, 2, 3]]))
        verts.append(v)
        base += len(v)
    if not verts:
        return BoundaryMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    return BoundaryMesh(np.concatenate(verts), np.concatenate(tris).astype(np.int32))


class Occlusion:
    """Segment tests against boundary meshes (Open3D ``RaycastingScene``).

    Parameters
    ----------
    *meshes : BoundaryMesh or (vertices, triangles)
        Everything that blocks a line of sight (the free-space boundary; the robot's base).
    """

    def __init__(self, *meshes: BoundaryMesh | tuple[np.ndarray, np.ndarray]):
        import open3d as o3d  # deferred: Open3D's import is slow (start-up time)

        self._o3d = o3d
        self._scene = None
        for mesh in meshes:
            v, t = (mesh.vertices_m, mesh.triangles) if isinstance(mesh, BoundaryMesh) else mesh
            if len(t) == 0:
                continue
            if self._scene is None:
                self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)),
                                      o3d.core.Tensor(np.asarray(t, np.uint32)))

    def blocked(self, origins_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
        """(N,) bool: the segment from each origin to its target crosses the boundary."""
        o = np.asarray(origins_m, dtype=np.float32).reshape(-1, 3)
        t = np.asarray(targets_m, dtype=np.float32).reshape(-1, 3)
        if self._scene is None or len(o) == 0:
            return np.zeros(len(o), dtype=bool)
        rays = self._o3d.core.Tensor(np.hstack([o, t - o]))
        return self._scene.test_occlusions(rays, tnear=0.0, tfar=1.0).numpy().astype(bool)
