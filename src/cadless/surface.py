"""Plain surface types passed between stages: a coloured mesh and a coloured point set.

Arrays are in the base frame unless a name says otherwise; colours are RGB in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh with per-vertex normals and colours.

    Attributes
    ----------
    vertices_m : (N, 3) float64, metres
    triangles : (M, 3) int32, vertex indices
    normals : (N, 3) float64, unit, outward (toward the cameras that saw the surface)
    colors : (N, 3) float64, RGB in [0, 1]
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.vertices_m)


@dataclass(frozen=True, eq=False)
class PointSet:
    """Points with normals and colours.

    Attributes
    ----------
    points_m : (N, 3) float64, metres
    normals : (N, 3) float64, unit, outward
    colors : (N, 3) float64, RGB in [0, 1]
    """

    points_m: np.ndarray
    normals: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.points_m)

    def subset(self, mask_or_index: np.ndarray) -> PointSet:
        """The points selected by a boolean mask or an index array."""
        return PointSet(self.points_m[mask_or_index], self.normals[mask_or_index],
                        self.colors[mask_or_index])
