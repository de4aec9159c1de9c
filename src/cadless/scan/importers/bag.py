"""Reader of RealSense ``.bag`` recordings, through Open3D's ``RSBagReader``.

Open3D aligns depth to colour while reading. A bag has no robot or camera poses: the first
frame is placed at the origin (``flange2base`` = identity, the scan's world is the first
camera frame) and the others carry no pose, so only odometry (``--poses odometry``) can
reconstruct it. Timestamps are the bag's, in seconds from its start.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import ScanFormatError
from cadless.liberrors import clean_library_message, is_library_error
from cadless.camera import CameraIntrinsics
from cadless.scan.importers._common import Dataset, DatasetFrame, ImportConfig, check_pair, select


def open_bag(path: Path) -> Any:
    """Open a bag with Open3D (the one place that touches ``RSBagReader``)."""
    import open3d as o3d  # start-up: Open3D on first use

    reader = o3d.t.io.RSBagReader()
    if not reader.open(str(path)):
        raise ScanFormatError(f"{path}: Open3D cannot open it as a RealSense bag (truncated or not a .bag)")
    return reader


def read_bag(src: Path, cfg: ImportConfig, opener: Any = open_bag) -> Dataset:
    """Read a RealSense bag (all frames are decoded here: a bag is read sequentially).

    Raises
    ------
    ScanFormatError
        Not a file or not a readable bag, no depth or no colour stream, frames whose
        colour and depth differ in size.
    """
    if not src.is_file():
        raise ScanFormatError(f"{src}: not a file (a RealSense recording .bag is expected)")
    reader = opener(src)
    try:
        return _read_frames(src, cfg, reader)
    except Exception as exc:  # noqa: BLE001 - Open3D's report of a corrupt recording is bad input
        if not is_library_error(exc):
            raise
        raise ScanFormatError(f"{src}: Open3D cannot read the recording: {clean_library_message(exc)} "
                              "(truncated or corrupt .bag?)") from None
    finally:
        reader.close()


def _read_frames(src: Path, cfg: ImportConfig, reader: Any) -> Dataset:
    """Every frame of an open bag (see :func:`read_bag`)."""
    md = reader.metadata
    if not getattr(md, "depth_format", "") or getattr(md, "depth_scale", 0) <= 0:
        raise ScanFormatError(f"{src}: the bag has no depth stream (record with depth enabled)")
    if not getattr(md, "color_format", ""):
        raise ScanFormatError(f"{src}: the bag has no colour stream")
    k = np.asarray(md.intrinsics.intrinsic_matrix, dtype=np.float64)
    camera = CameraIntrinsics(int(md.width), int(md.height), float(k[0, 0]), float(k[1, 1]),
                              float(k[0, 2]), float(k[1, 2]), cfg.depth_scale or float(md.depth_scale),
                              cfg.camera_model or (getattr(md, "device_name", "") or "Intel RealSense"))
    frames = []
    t0 = None
    n = 0
    while not reader.is_eof():
        rgbd = reader.next_frame()
        t_us = reader.get_timestamp()
        if rgbd is None or (hasattr(rgbd, "is_empty") and rgbd.is_empty()):
            continue
        color = np.asarray(rgbd.color.to_legacy() if hasattr(rgbd.color, "to_legacy") else rgbd.color)
        depth = np.asarray(rgbd.depth.to_legacy() if hasattr(rgbd.depth, "to_legacy") else rgbd.depth)
        depth = depth.reshape(depth.shape[:2])
        if depth.size == 0:
            raise ScanFormatError(f"{src}: frame {n} has no depth image (a bag without depth?)")
        if depth.dtype != np.uint16:
            raise ScanFormatError(f"{src}: frame {n} depth is {depth.dtype}, expected 16-bit (Z16)")
        color = np.ascontiguousarray(color[..., :3]).astype(np.uint8)
        check_pair(color, depth, f"{src} frame {n} colour", f"{src} frame {n}", camera)
        t0 = t_us if t0 is None else t0
        pose = np.eye(4) if n == 0 else None
        frames.append(DatasetFrame(lambda c=color, d=depth: (c, d), pose, (t_us - t0) * 1e-6, f"frame{n:06d}"))
        n += 1
    if not frames:
        raise ScanFormatError(f"{src}: the bag holds no frames")
    return Dataset(camera, select(frames, cfg),
                   {"format": "bag", "dataset": "RealSense recording", "sensor": camera.model,
                    "world": "the first camera frame (a bag has no poses)"})
