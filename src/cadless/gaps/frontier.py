"""The frontier: where seen space ends without a surface.

A voxel no view told anything about (``UNKNOWN``) next to one a view saw through
(``FREE``), and next to at least one other unknown voxel, is where the scan stopped seeing: the missing surface, if any, lies behind
it, and a camera that looks at it from the free side sees what is there. Each such voxel
is one *frontier element* with a position (the centre of its faces shared with free
voxels), a normal pointing into free space (toward where a camera must be), and the area
of surface it stands for.

Area. A plane of unit normal ``n`` cut into voxels of edge ``v`` exposes
``A (|nx| + |ny| + |nz|) / v**2`` voxel faces, so an element with ``k`` exposed faces and
smoothed normal ``n`` stands for ``k v**2 / |n|_1`` of surface (a staircase count alone
over-states a slanted frontier by up to sqrt(3)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cadless.gaps.space import FREE, UNKNOWN, SpaceGrid

#: The six face neighbours.
FACE_OFFSETS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64)
#: Half-width (voxels) of the box over which element normals are averaged (5x5x5).
NORMAL_SMOOTH_VOXELS = 2


@dataclass(frozen=True, eq=False)
class Frontier:
    """Frontier elements (one per unknown voxel that touches free space).

    Attributes
    ----------
    index : (N, 3) int64
        Voxel index in the grid.
    points_m : (N, 3) float64, metres, base frame
        Centre of the element's faces shared with free voxels (on the seen/unseen boundary).
    normals : (N, 3) float64, unit
        Pointing into free space.
    area_m2 : (N,) float64
        Surface each element stands for.
    """

    index: np.ndarray
    points_m: np.ndarray
    normals: np.ndarray
    area_m2: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    def subset(self, mask: np.ndarray) -> Frontier:
        return Frontier(self.index[mask], self.points_m[mask], self.normals[mask], self.area_m2[mask])


def shifted(a: np.ndarray, offset: np.ndarray, fill: int) -> np.ndarray:
    """``out[i] = a[i + offset]`` over a 3D array, ``fill`` outside it."""
    out = np.full_like(a, fill)
    src = tuple(slice(max(0, o), a.shape[k] + min(0, o)) for k, o in enumerate(offset))
    dst = tuple(slice(max(0, -o), a.shape[k] + min(0, -o)) for k, o in enumerate(offset))
    out[dst] = a[src]
    return out


def box_sums_at(a: np.ndarray, index: np.ndarray, half: int) -> np.ndarray:
    """Sum of the integer array ``a`` (X, Y, Z) over the (2 half + 1)^3 box around each voxel of
    ``index`` ((N, 3) int), zero outside the array: (N,) int64, from a summed-volume table
    (three cumulative sums, then eight corners per voxel)."""
    table = np.zeros(tuple(n + 1 for n in a.shape), np.int64)
    table[1:, 1:, 1:] = a
    for axis in range(3):
        np.cumsum(table, axis=axis, out=table)
    lo = np.maximum(index - half, 0)
    hi = np.minimum(index + half + 1, np.array(a.shape))
    out = np.zeros(len(index), np.int64)
    for corner in range(8):
        pick = [(hi if (corner >> k) & 1 else lo)[:, k] for k in range(3)]
        sign = -1 if (3 - bin(corner).count("1")) % 2 else 1
        out += sign * table[pick[0], pick[1], pick[2]]
    return out


def find_frontier(grid: SpaceGrid, states: np.ndarray | None = None, solid_below: np.ndarray | None = None
                  ) -> Frontier:
    """Frontier elements of a space grid.

    Parameters
    ----------
    grid : SpaceGrid
    states : (X, Y, Z) uint8, optional
        ``grid.states``, when already computed.
    solid_below : (X, Y, Z) bool, optional
        Voxels known to be solid though unseen (under the table top); never frontier.

    Returns
    -------
    Frontier
    """
    s = grid.states if states is None else states
    unknown = s == UNKNOWN
    if solid_below is not None:
        unknown &= ~solid_below
    free = s == FREE
    # An unknown voxel whose six neighbours are all known is a sampling miss between seen
    # voxels (its centre's pixel happened to disagree), not the edge of unseen space.
    unknown_nb = np.zeros(s.shape, dtype=bool)
    for off in FACE_OFFSETS:
        unknown_nb |= shifted(unknown, off, True)
    unknown &= unknown_nb
    # Exposed faces per voxel, and their summed direction (toward the free neighbours), per axis.
    faces = np.zeros(s.shape, dtype=np.int8)
    raw = np.zeros((3,) + s.shape, dtype=np.int8)
    for off in FACE_OFFSETS:
        nb_free = shifted(free, off, False) & unknown
        faces += nb_free
        axis = int(np.flatnonzero(off)[0])
        raw[axis] += np.int8(off[axis]) * nb_free.view(np.int8)
    sel = faces > 0
    index = np.argwhere(sel)
    if len(index) == 0:
        return Frontier(np.zeros((0, 3), np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    h = NORMAL_SMOOTH_VOXELS
    smooth = np.stack([box_sums_at(raw[k], index, h) for k in range(3)], axis=1).astype(np.float64)
    own = raw[:, sel].T.astype(np.float64)
    n = np.where(np.linalg.norm(smooth, axis=1, keepdims=True) > 1e-9, smooth, own)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    k = faces[sel].astype(np.float64)
    # Centre of the exposed faces: half a voxel from the centre along the mean exposed direction.
    points = grid.centres_m(index) + 0.5 * grid.voxel_m * own / k[:, None]
    area = k * grid.voxel_m ** 2 / np.maximum(np.abs(n).sum(axis=1), 1.0)
    return Frontier(index, points, n, area)
