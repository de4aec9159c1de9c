"""TSDF fusion with Open3D's tensor ``VoxelBlockGrid``, restricted to the working volume.

Only the voxel blocks that intersect the working volume are allocated and integrated, so
time and memory scale with the part and the table around it, not with the room the
cameras also saw. (Open3D 0.20's legacy scalable TSDF volume silently produces an empty
volume; it is not used.)
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from cadless import o3d_adapter as adapter
from cadless.errors import EmptyRegionError, ResourceLimitError, StageError
from cadless.fuse.config import FusionConfig
from cadless.geometry import AxisBox
from cadless.camera import CameraIntrinsics
from cadless.surface import Mesh
from cadless.fuse.depth import depth_edge_mask, relative_jump_mask
from cadless.liberrors import clean_library_message, is_library_error

__all__ = ["FusionConfig", "TSDFVolume"]

# tsdf (float32) + weight (float32) + colour (3 x float32) per voxel.
_BYTES_PER_VOXEL = 4 + 4 + 12


class TSDFVolume:
    """A TSDF volume being filled frame by frame (the one stateful object of fusion).

    Parameters
    ----------
    camera : CameraIntrinsics
        Intrinsics shared by the aligned colour and depth images.
    cfg : FusionConfig
    volume : AxisBox or None
        Working volume in the base frame; blocks outside it are never allocated.
    """

    def __init__(self, camera: CameraIntrinsics, cfg: FusionConfig = FusionConfig(),
                 volume: AxisBox | None = None):
        from cadless.fuse.defaults import fill_static_defaults  # start-up: OpenCV, once per scan

        cfg = fill_static_defaults(cfg.check(), camera)  # fields the caller did not derive from a scan
        self.cfg = cfg
        self.camera = camera
        self.volume = volume
        self.frames = 0
        self._dev = adapter.device(cfg.device)
        self._block_m = cfg.voxel_size_m * cfg.block_resolution
        self._bytes_per_block = _BYTES_PER_VOXEL * cfg.block_resolution ** 3
        self._max_blocks = int(cfg.max_memory_gb * 1e9 / self._bytes_per_block)
        if volume is not None:
            est = self.estimate_blocks(volume)
            if est > self._max_blocks:
                raise ResourceLimitError(
                    f"fusion: voxel size {cfg.voxel_size_m * 1e3:.2f} mm over a working volume of "
                    f"{_mm(volume.size_m)} mm needs about {est * self._bytes_per_block / 1e9:.1f} GB "
                    f"(limit fusion.max_memory_gb = {cfg.max_memory_gb:g}); use a larger voxel size "
                    f"(>= {self.suggest_voxel_m(volume) * 1e3:.1f} mm) or a smaller working area")
            capacity = max(1024, min(est, self._max_blocks))
        else:
            capacity = 20000
        self._vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=cfg.voxel_size_m, block_resolution=cfg.block_resolution,
            block_count=int(capacity), device=self._dev)
        if volume is not None:
            self._lo = np.floor(volume.min_m / self._block_m).astype(np.int64)
            self._hi = np.floor(volume.max_m / self._block_m).astype(np.int64)

    def estimate_blocks(self, volume: AxisBox) -> int:
        """Upper estimate of blocks a scan of ``volume`` allocates: its surface shell.

        The surfaces inside a box (table, part) have at most a few times the box's
        footprint in area; the truncation band is one or two blocks thick.
        """
        from cadless.fuse.defaults import estimate_blocks  # start-up: OpenCV, once per scan

        return estimate_blocks(volume, self.cfg.voxel_m, self.cfg.block_resolution, self.cfg.trunc_voxels)

    def suggest_voxel_m(self, volume: AxisBox) -> float:
        """Smallest voxel size whose estimate fits the memory limit."""
        from cadless.fuse.defaults import fits_memory  # start-up: OpenCV, once per scan

        v = self.cfg.voxel_m
        while v < 0.05 and not fits_memory(volume, v, self.cfg, self.cfg.trunc_voxels):
            v *= 1.25
        return v

    def integrate(self, depth: np.ndarray, color: np.ndarray, cam2base: np.ndarray) -> int:
        """Fuse one frame; returns the number of blocks it touched inside the volume.

        Parameters
        ----------
        depth : (H, W) uint16, scan units (metres = value / camera.depth_scale), 0 = no data
        color : (H, W, 3) uint8, RGB, pixel-aligned to ``depth``
        cam2base : (4, 4) float64, camera optical frame -> base frame

        Raises
        ------
        ResourceLimitError
            If the volume would grow past ``cfg.max_memory_gb``.
        """
        cfg = self.cfg
        scale = float(self.camera.depth_scale)
        depth, color, K = self._crop_to_volume(depth, color, cam2base)
        if depth.size == 0 or not depth.any():
            self.frames += 1
            return 0
        d_img = adapter.image(depth, self._dev)
        c_img = adapter.image(color, self._dev)
        ext = adapter.extrinsic_tensor(cam2base)
        try:
            coords = self._vbg.compute_unique_block_coordinates(
                d_img, K, ext, scale, cfg.depth_max_m, cfg.trunc_voxels)
        except RuntimeError as exc:
            if "No block is touched" not in str(exc):
                raise self._error(exc, "finding the voxel blocks the depth touches")
            self.frames += 1  # no depth within fusion.depth_max_m: the frame adds nothing
            return 0
        if self.volume is not None and len(coords) > 0:
            c = coords.cpu().numpy()
            keep = np.all((c >= self._lo) & (c <= self._hi), axis=1)
            if not keep.all():
                coords = o3c.Tensor(np.ascontiguousarray(c[keep])).to(self._dev)
        n = len(coords)
        if n == 0:
            self.frames += 1
            return 0
        if self._vbg.hashmap().size() + n > self._max_blocks:
            raise ResourceLimitError(
                f"fusion: frame {self.frames} would grow the volume past fusion.max_memory_gb = "
                f"{cfg.max_memory_gb:g} ({self._vbg.hashmap().size() + n} blocks of "
                f"{self._bytes_per_block / 1e3:.0f} kB); use a larger voxel size or a working area")
        try:
            self._vbg.integrate(coords, d_img, c_img, K, K, ext, scale, cfg.depth_max_m, cfg.trunc_voxels)
        except RuntimeError as exc:
            raise self._error(exc, "TSDF integration")
        self.frames += 1
        return n

    def _error(self, exc: BaseException, what: str) -> BaseException:
        """A StageError for an Open3D failure; ``exc`` itself (a bug, not Open3D's report) otherwise."""
        if not is_library_error(exc):
            return exc
        return StageError(f"fusion: {what} failed (frame {self.frames}): {clean_library_message(exc)}; check the "
                          f"frame's depth and pose, or set fusion.depth_max_m / fusion.voxel_size_m")

    def _crop_to_volume(self, depth: np.ndarray, color: np.ndarray, cam2base: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, o3c.Tensor]:
        """Cut the images to the rectangle the working volume projects to, drop depth outside
        the volume's depth range and at flying-pixel edges; intrinsics shifted to match."""
        cam = self.camera
        cfg = self.cfg
        x0, y0, x1, y1 = 0, 0, cam.width, cam.height
        z_lo, z_hi = cfg.depth_range_m
        if self.volume is not None:
            lo, hi = self.volume.min_m, self.volume.max_m
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            base2cam = np.linalg.inv(cam2base)
            pc = corners @ base2cam[:3, :3].T + base2cam[:3, 3]
            trunc = cfg.trunc_voxels * cfg.voxel_m
            z_lo, z_hi = max(z_lo, pc[:, 2].min() - trunc), min(z_hi, pc[:, 2].max() + trunc)
            if pc[:, 2].min() > 1e-3:  # all corners in front: the projection bounds the volume
                u = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx
                v = cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
                x0 = int(np.clip(np.floor(u.min()) - 2, 0, cam.width))
                x1 = int(np.clip(np.ceil(u.max()) + 3, 0, cam.width))
                y0 = int(np.clip(np.floor(v.min()) - 2, 0, cam.height))
                y1 = int(np.clip(np.ceil(v.max()) + 3, 0, cam.height))
        d = np.array(depth[y0:y1, x0:x1])
        c = np.ascontiguousarray(color[y0:y1, x0:x1])
        if d.size:
            s = cam.depth_scale
            d[(d < z_lo * s) | (d > z_hi * s)] = 0
            if cfg.edge_filter and cfg.edge_jump_m is not None:
                d[depth_edge_mask(d, cfg.edge_jump_m * s, cfg.edge_band_px)] = 0
            elif cfg.edge_filter:
                d[relative_jump_mask(d, s, cam.fx, cfg.noise_m_per_m2, cfg.edge_max_incidence_deg,
                                     cfg.edge_band_px)] = 0
        return d, c, adapter.integration_intrinsic_tensor(cam, x0, y0)

    @property
    def block_count(self) -> int:
        return int(self._vbg.hashmap().size())

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the allocated voxel blocks."""
        return self.block_count * self._bytes_per_block

    def weight_threshold(self) -> float:
        if self.cfg.weight_threshold is not None:
            return float(self.cfg.weight_threshold)
        return 1.0 if self.frames <= 12 else 2.0

    def extract_mesh(self) -> Mesh:
        """The zero-crossing surface as a coloured mesh with normals (base frame).

        Raises
        ------
        EmptyRegionError
            If no surface was observed inside the working volume.
        """
        if self.block_count == 0:
            raise EmptyRegionError(
                f"fusion: no depth fell inside the working volume {self.volume!r} in any of "
                f"{self.frames} frames")
        # Open3D keeps voxels with weight strictly above the threshold; weights count frames.
        try:
            mesh = self._vbg.extract_triangle_mesh(weight_threshold=self.weight_threshold() - 0.5)
        except RuntimeError as exc:
            if "number of keys" in str(exc) or "No block" in str(exc):  # nothing above the threshold
                raise EmptyRegionError(
                    f"fusion: the volume holds no surface with weight >= {self.weight_threshold():g} "
                    f"({self.frames} frames, {self.block_count} blocks); lower fusion.weight_threshold") from None
            raise self._error(exc, "surface extraction")
        out = adapter.mesh_from_o3d(mesh)  # Open3D returns colours already in [0, 1]
        if len(out) == 0:
            raise EmptyRegionError(
                f"fusion: the volume holds no surface with weight >= {self.weight_threshold():g} "
                f"({self.frames} frames, {self.block_count} blocks)")
        return out


def _mm(size_m: np.ndarray) -> str:
    return " x ".join(f"{v * 1e3:.0f}" for v in size_m)
