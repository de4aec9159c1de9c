"""The tracking model of pose source ``odometry``: a TSDF of the frames tracked so far.

Frame-to-model tracking (KinectFusion, Newcombe et al. 2011): each new frame is aligned to
a view of everything fused so far, rendered at the frame's predicted pose, instead of to
one earlier image. The rendered view has the overlap of all earlier frames (a frame that
leaves the last keyframe's field of view still sees the part of the table an earlier frame
saw), and its noise and holes are averaged out, so errors add up more slowly than along a
chain of keyframes.

Open3D's tensor ``VoxelBlockGrid`` (``integrate`` and ``ray_cast``) holds and renders the
model; the alignment itself is the same Open3D multi-scale RGB-D odometry as the keyframe
pairs (:func:`cadless.o3d_adapter.rgbd_odometry_source2target`), the rendered view as its
target, started at identity (it is rendered at the prediction). Open3D's own
``t.pipelines.slam.Model`` is not used: its ``track_frame_to_model`` cannot start from a
prediction and does not re-project its rotation onto SO(3).

The model lives in the odometry's world frame (camera 0) on the keyframes' image grid. Its
voxel is a few pixels of that grid at the scan's typical depth: finer would only store
sensor noise, coarser would blur the texture the photometric term needs.

Off by default (``odometry.model``): on the randomized sweeps it was not better than
frame-to-keyframe tracking (docs/poses.md, "The randomized sweeps"), and it costs about a
second a frame of ray casting at 848x480 on one thread.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cadless.camera import CameraIntrinsics
from cadless.geometry import invert_transform, make_transform

#: Open3D's ray casting reads the voxel at ``floor(p / voxel)`` (its corner), so the surface
#: it finds lies this many voxels along +x, +y, +z on average (measured: 1.0-1.1 mm at 2 mm
#: voxels before, 0.06-0.1 mm after moving the camera by as much, tests/poses/test_model.py).
RAY_CAST_SHIFT_VOXELS = 0.5

#: Voxel-block edge in voxels (8: 2-5 cm blocks at the model's voxel sizes, so that the
#: blocks a sweep touches stay few where its depth reaches a far background).
BLOCK_RESOLUTION = 8


def scan_median_depth_m(camera: CameraIntrinsics, depths: list) -> float:
    """Median valid depth (metres) over a few frames spread through the scan (0.5 if none)."""
    pick = np.unique(np.linspace(0, len(depths) - 1, min(5, len(depths))).round().astype(int))
    z = np.concatenate([d[::8, ::8][d[::8, ::8] > 0] for d in (depths[i] for i in pick)])
    return float(np.median(z)) / camera.depth_scale if z.size else 0.5


def model_voxel_m(camera: CameraIntrinsics, stride: int, depths: list, pixels: float = 2.0,
                  limits_m: tuple[float, float] = (0.0015, 0.008)) -> float:
    """Voxel of the tracking model: ``pixels`` pixels of the tracking grid at the scan's
    median depth (a few frames spread through it), clamped to ``limits_m``.

    Parameters
    ----------
    camera : CameraIntrinsics
    stride : int
        Subsampling of the tracking images.
    depths : list of (H, W) uint16, scan units
    """
    footprint_m = scan_median_depth_m(camera, depths) * stride / camera.fx
    return float(np.clip(pixels * footprint_m, *limits_m))


class TrackingModel:
    """TSDF of the tracked frames (odometry world frame), rendered at a given pose.

    Parameters
    ----------
    camera : CameraIntrinsics
        The scan's camera (full resolution).
    stride : int
        The tracking images keep every ``stride``-th pixel (:func:`cadless.o3d_adapter.odometry_frame`).
    width, height : int
        Size of the tracking images (pixels).
    depth_max_m : float
        Depth beyond this is neither fused nor rendered.
    voxel_m : float
    trunc_voxels : float
        Truncation distance in voxels.
    """

    def __init__(self, camera: CameraIntrinsics, stride: int, width: int, height: int, depth_max_m: float,
                 voxel_m: float, trunc_voxels: float = 4.0):
        import open3d as o3d  # start-up: Open3D on first use
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.camera, self.width, self.height = camera, int(width), int(height)
        self.depth_scale, self.depth_max_m = float(camera.depth_scale), float(depth_max_m)
        self.voxel_m, self.trunc_voxels = float(voxel_m), float(trunc_voxels)
        k = camera.matrix()
        k[:2] /= stride
        self._K_render = o3c.Tensor(k, o3c.float64)
        # Open3D's integration reads pixel int(u): the half-pixel shift makes that the nearest
        # pixel (cadless.o3d_adapter.integration_intrinsic_tensor); its ray casting does not.
        k_fuse = k.copy()
        k_fuse[0, 2] += 0.5
        k_fuse[1, 2] += 0.5
        self._K_fuse = o3c.Tensor(k_fuse, o3c.float64)
        self._vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)), voxel_size=self.voxel_m, block_resolution=BLOCK_RESOLUTION,
            block_count=20000, device=o3c.Device("CPU:0"))
        self.frames = 0
        # Open3D's ray casting does not return when its range map's factor does not divide
        # the image (320x180 with 8): the largest of 8, 4, 2, 1 that divides both sides.
        self._range_factor = next(f for f in (8, 4, 2, 1) if self.width % f == 0 and self.height % f == 0)

    def integrate(self, rgbd: Any, cam2world: np.ndarray) -> None:
        """Fuse one tracking image (an Open3D ``RGBDImage``: uint8 colour, uint16 depth) at
        ``cam2world`` (4, 4) float64, camera -> odometry world (camera 0)."""
        o3c = self._o3c
        extrinsic = o3c.Tensor(invert_transform(cam2world), o3c.float64)
        try:
            coords = self._vbg.compute_unique_block_coordinates(
                rgbd.depth, self._K_fuse, extrinsic, self.depth_scale, self.depth_max_m, self.trunc_voxels)
        except RuntimeError as exc:
            if "No block is touched" in str(exc):
                return                       # no depth in range: the frame adds nothing
            raise
        self._vbg.integrate(coords, rgbd.depth, rgbd.color, self._K_fuse, self._K_fuse, extrinsic,
                            self.depth_scale, self.depth_max_m, self.trunc_voxels)
        self.frames += 1

    def render(self, cam2world: np.ndarray, fill_color: np.ndarray | None = None) -> Any | None:
        """The model seen from ``cam2world``: an Open3D ``RGBDImage`` like a tracking image
        (uint8 colour, uint16 depth in scan units, 0 where no surface), or None while the
        model is empty.

        ``fill_color`` (H, W, 3) uint8, the frame about to be aligned (at about this pose),
        colours the pixels where the model has no surface: black there would be an edge
        that the photometric term's image gradients see around every hole and at the
        model's depth limit (on a tilted sweep that bias was 2-6 mm a frame).
        """
        o3d, o3c = self._o3d, self._o3c
        if self.frames == 0:
            return None
        hm = self._vbg.hashmap()
        coords = hm.key_tensor()[hm.active_buf_indices().to(o3c.int64)]
        # The camera moved by the ray cast's shift sees the surface where it was fused.
        shifted = make_transform(np.eye(3), np.full(3, RAY_CAST_SHIFT_VOXELS * self.voxel_m)) @ cam2world
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            # (Open3D says so when its range map needs more fragments; it reallocates itself.)
            r = self._vbg.ray_cast(block_coords=coords, intrinsic=self._K_render,
                                   extrinsic=o3c.Tensor(invert_transform(shifted), o3c.float64),
                                   width=self.width, height=self.height, render_attributes=["depth", "color"],
                                   depth_scale=self.depth_scale, depth_min=0.05, depth_max=self.depth_max_m,
                                   weight_threshold=1.0, trunc_voxel_multiplier=self.trunc_voxels,
                                   range_map_down_factor=self._range_factor)
        depth = r["depth"].numpy().reshape(self.height, self.width)
        color = r["color"].numpy().reshape(self.height, self.width, 3)
        d = np.where(np.isfinite(depth) & (depth > 0), np.rint(depth), 0.0)
        d16 = np.clip(d, 0, 65535).astype(np.uint16)
        c8 = np.clip(np.rint(np.nan_to_num(color) * 255.0), 0, 255).astype(np.uint8)   # ray casting gives 0-1
        if fill_color is not None:
            c8[d16 == 0] = fill_color[d16 == 0]
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(c8))),
                                        o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d16))))

    @property
    def blocks(self) -> int:
        return int(self._vbg.hashmap().size())

