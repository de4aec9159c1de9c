"""Fusion settings (kept apart from the Open3D code so configs load without importing it)."""

from __future__ import annotations

from dataclasses import dataclass

from cadless.errors import InputError


@dataclass(frozen=True)
class FusionConfig:
    """TSDF fusion settings.

    Attributes
    ----------
    voxel_size_m : float
        Edge of one voxel. The papers found 1.3 mm better than 5 mm.
    block_resolution : int
        Voxels per block edge (Open3D allocates blocks of ``block_resolution**3`` voxels).
    trunc_voxel_multiplier : float
        Truncation distance in voxels (signed distances beyond it are clipped).
    weight_threshold : float or None
        Minimum accumulated weight (one per observing frame, so: the number of frames that
        must have seen a voxel) for it to give surface. None: 1 for up to 12 frames, else 2
        (Open3D's default 3 drops most of a few-view scan).
    depth_max_m : float
        Depth beyond this is ignored.
    device : str
        ``"auto"`` (CUDA when Open3D sees one, else CPU), ``"CPU:0"`` or ``"CUDA:0"``.
    max_memory_gb : float
        Refuse to allocate a volume larger than this.
    edge_jump_m : float or None
        Drop depth pixels next to a jump larger than this (flying pixels at silhouettes,
        see :mod:`cadless.fuse.depth`). None keeps every pixel.
    edge_band_px : int
        Width of the band dropped on each side of such a jump.
    """

    voxel_size_m: float = 0.0013
    block_resolution: int = 8
    trunc_voxel_multiplier: float = 4.0
    weight_threshold: float | None = None
    depth_max_m: float = 3.0
    device: str = "auto"
    max_memory_gb: float = 4.0
    edge_jump_m: float | None = 0.008
    edge_band_px: int = 1

    def check(self) -> FusionConfig:
        """Validate ranges; returns self. Raises :class:`InputError` naming the field."""
        if not (0.0002 <= self.voxel_size_m <= 0.05):
            raise InputError(f"fusion.voxel_size_m: expected 0.0002-0.05 m (0.2-50 mm), got {self.voxel_size_m}")
        if self.block_resolution not in (4, 8, 16, 32):
            raise InputError(f"fusion.block_resolution: expected 4, 8, 16 or 32, got {self.block_resolution}")
        if not (1.0 <= self.trunc_voxel_multiplier <= 32.0):
            raise InputError(f"fusion.trunc_voxel_multiplier: expected 1-32, got {self.trunc_voxel_multiplier}")
        if self.max_memory_gb <= 0:
            raise InputError(f"fusion.max_memory_gb: expected > 0, got {self.max_memory_gb}")
        return self
