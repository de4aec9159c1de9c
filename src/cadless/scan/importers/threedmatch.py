"""Reader of the 3DMatch / 7-Scenes layout.

```
SEQ/camera-intrinsics.txt       3x3 K (may sit in SEQ or its parent)
SEQ/frame-XXXXXX.color.png      8-bit RGB (7-Scenes: 640x480, 3DMatch: 640x480)
SEQ/frame-XXXXXX.depth.png      uint16 millimetres, 0 = no depth
SEQ/frame-XXXXXX.pose.txt       4x4 camera-to-world
```

7-Scenes' depth is not registered to colour (its own intrinsics differ slightly); 3DMatch
frames are. Frames are imported as stored: the intrinsics file is taken for the pixel-
aligned pair.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cadless.errors import ScanFormatError
from cadless.scan.importers._common import (
    Dataset,
    DatasetFrame,
    ImportConfig,
    camera_from_first_image,
    check_cam2world,
    check_pair,
    numbered,
    read_image,
    read_matrix_text,
    select,
)

DEPTH_SCALE = 1000.0  # millimetres


def read_3dmatch(src: Path, cfg: ImportConfig) -> Dataset:
    """Read a 3DMatch / 7-Scenes sequence folder.

    Raises
    ------
    ScanFormatError
        Missing ``camera-intrinsics.txt``, a frame without ``.pose.txt`` or depth, a
        truncated matrix or image, colour/depth size mismatch.
    """
    kpath = src / "camera-intrinsics.txt"
    if not kpath.is_file() and (src.parent / "camera-intrinsics.txt").is_file():
        kpath = src.parent / "camera-intrinsics.txt"
    k = read_matrix_text(kpath, 3, 3, "camera intrinsics")
    colors = numbered(list(src.glob("frame-*.color.png")) + list(src.glob("frame-*.color.jpg")))
    if not colors:
        raise ScanFormatError(f"{src}: no frame-XXXXXX.color.png images (not a 3DMatch/7-Scenes folder?)")
    camera = camera_from_first_image(colors, k, cfg.depth_scale or DEPTH_SCALE,
                                     cfg.camera_model or "unknown (3DMatch/7-Scenes)")
    frames = []
    for cpath in colors:
        name = cpath.name.split(".color.")[0]
        dpath = src / f"{name}.depth.png"
        ppath = src / f"{name}.pose.txt"
        if not dpath.is_file():
            raise ScanFormatError(f"{dpath}: missing depth image for {cpath.name}")
        if not ppath.is_file():
            raise ScanFormatError(f"{ppath}: missing camera pose for {cpath.name}")
        cam2world = check_cam2world(read_matrix_text(ppath, 4, 4, "camera pose"), str(ppath))

        def load(cpath: Path = cpath, dpath: Path = dpath) -> tuple[np.ndarray, np.ndarray]:
            color = read_image(cpath, "color")
            depth = read_image(dpath, "depth")
            depth = np.where(depth == 65535, 0, depth).astype(np.uint16)  # 7-Scenes: 65535 = invalid
            check_pair(color, depth, cpath, dpath, camera)
            return color, depth

        frames.append(DatasetFrame(load, cam2world, None, name))
    return Dataset(camera, select(frames, cfg), {"format": "3dmatch"})
