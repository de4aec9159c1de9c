"""Reader of Open3D's reconstruction-system layout (and the Redwood datasets it reads).

```
DATA/color/*.jpg|png         8-bit colour, sorted by name
DATA/depth/*.png             uint16, 1000 units per metre by default (--depth-scale)
DATA/camera_intrinsic.json   {"width", "height", "intrinsic_matrix": 9 numbers, column-major}
DATA/trajectory.log          per frame: a line "i j n", then the 4x4 camera-to-world
                             (Open3D writes it to DATA/scene/trajectory.log)
```
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cadless.errors import ScanFormatError
from cadless.camera import CameraIntrinsics
from cadless.scan.importers._common import (
    Dataset,
    DatasetFrame,
    ImportConfig,
    check_cam2world,
    check_pair,
    numbered,
    parse_matrix,
    read_image,
    select,
)

DEPTH_SCALE = 1000.0


def read_intrinsic_json(path: Path, depth_scale: float) -> CameraIntrinsics:
    """Open3D's ``PinholeCameraIntrinsic`` JSON (``intrinsic_matrix`` is column-major)."""
    try:
        d = json.loads(path.read_text())
        k = np.array(d["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        w, h = int(d["width"]), int(d["height"])
    except FileNotFoundError:
        raise ScanFormatError(f"{path}: missing camera intrinsics") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ScanFormatError(f"{path}: not an Open3D camera intrinsic JSON "
                              f"(width, height, 9-number intrinsic_matrix): {type(exc).__name__} {exc}") from None
    return CameraIntrinsics(w, h, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), depth_scale,
                            "unknown (Open3D dataset)")


def read_trajectory_log(path: Path) -> list[np.ndarray]:
    """The camera-to-world matrices of a ``trajectory.log``, in order."""
    try:
        lines = [s.strip() for s in path.read_text().splitlines() if s.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise ScanFormatError(f"{path}: unreadable ({exc})") from None
    if len(lines) % 5:
        raise ScanFormatError(f"{path}: expected blocks of 5 lines (a header 'i j n' and 4 matrix rows), "
                              f"got {len(lines)} lines (truncated?)")
    return [check_cam2world(parse_matrix(" ".join(lines[i + 1:i + 5]), 4, 4, f"{path} entry {i // 5}"),
                            f"{path} entry {i // 5}") for i in range(0, len(lines), 5)]


def read_open3d(src: Path, cfg: ImportConfig) -> Dataset:
    """Read an Open3D reconstruction-system dataset folder.

    Raises
    ------
    ScanFormatError
        Missing intrinsics or trajectory, a different number of colour, depth and poses,
        truncated files, colour/depth size mismatch.
    """
    camera = read_intrinsic_json(src / "camera_intrinsic.json", cfg.depth_scale or DEPTH_SCALE)
    if cfg.camera_model:
        camera = CameraIntrinsics(**{**camera.to_json(), "model": cfg.camera_model})
    traj = next((p for p in (src / "trajectory.log", src / "scene" / "trajectory.log") if p.is_file()), None)
    if traj is None:
        raise ScanFormatError(f"{src / 'trajectory.log'}: missing (neither it nor scene/trajectory.log exists; "
                              "the camera poses are needed)")
    poses = read_trajectory_log(traj)
    colors = numbered([p for p in (src / "color").glob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg")])
    depths = numbered(list((src / "depth").glob("*.png")))
    if not colors:
        raise ScanFormatError(f"{src / 'color'}: no colour images")
    if len(depths) != len(colors):
        raise ScanFormatError(f"{src / 'depth'}: {len(depths)} depth images for {len(colors)} colour images")
    if len(poses) < len(colors):
        raise ScanFormatError(f"{traj}: {len(poses)} poses for {len(colors)} frames (missing poses)")
    frames = []
    for cpath, dpath, cam2world in zip(colors, depths, poses):
        def load(cpath: Path = cpath, dpath: Path = dpath):
            color = read_image(cpath, "color")
            depth = read_image(dpath, "depth")
            check_pair(color, depth, cpath, dpath, camera)
            return color, depth

        frames.append(DatasetFrame(load, cam2world, None, cpath.stem))
    # Redwood / Open3D's own recordings: the sensor and the scene are not recorded (auto decides).
    return Dataset(camera, select(frames, cfg), {"format": "open3d", "dataset": "Open3D reconstruction system",
                                                 "trajectory": str(traj)})
