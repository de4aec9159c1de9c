"""Reader of the TUM RGB-D benchmark layout.

```
SEQ/rgb.txt            "timestamp rgb/XXXX.png" lines ('#' comments)
SEQ/depth.txt          "timestamp depth/XXXX.png"
SEQ/groundtruth.txt    "timestamp tx ty tz qx qy qz qw": the colour camera's optical centre
                       in the motion-capture world frame (camera-to-world)
SEQ/rgb/*.png  SEQ/depth/*.png     depth uint16, 5000 units per metre
```

Colour, depth and ground truth are associated by nearest timestamp (``max_dt_s``, the
benchmark's ``associate.py`` default 0.02 s); colour frames with no depth or no pose that
close are skipped (logged). Intrinsics: ``camera_intrinsic.json`` (Open3D's format) in SEQ
if present, else the published ones of freiburg1/2/3 from the folder name, else the
benchmark's default 525/525/319.5/239.5 (warned). The images are used as stored (TUM
recommends undistortion only for fr1/fr2 precision work).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cadless.errors import ScanFormatError
from cadless.scan.folder import CameraIntrinsics
from cadless.scan.importers._common import Dataset, DatasetFrame, ImportConfig, check_cam2world, check_pair, read_image, select

log = logging.getLogger(__name__)

DEPTH_SCALE = 5000.0
MAX_DT_S = 0.02
#: Published colour intrinsics (fx, fy, cx, cy) of the TUM RGB-D sensors.
FREIBURG_INTRINSICS = {"freiburg1": (517.3, 516.5, 318.6, 255.3), "freiburg2": (520.9, 521.0, 325.1, 249.7),
                       "freiburg3": (535.4, 539.2, 320.1, 247.6)}
DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)


def read_list(path: Path, ncols: int) -> list[tuple[float, list[str]]]:
    """Lines ``timestamp v1 v2 ...`` of a TUM list file, sorted by time."""
    if not path.is_file():
        raise ScanFormatError(f"{path}: missing (a TUM RGB-D sequence needs rgb.txt, depth.txt, groundtruth.txt)")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != ncols + 1:
            raise ScanFormatError(f"{path} line {n}: expected a timestamp and {ncols} values, got {len(parts)} "
                                  "fields (truncated?)")
        try:
            out.append((float(parts[0]), parts[1:]))
        except ValueError:
            raise ScanFormatError(f"{path} line {n}: timestamp {parts[0]!r} is not a number") from None
    if not out:
        raise ScanFormatError(f"{path}: no entries")
    return sorted(out, key=lambda e: e[0])


def nearest(times: np.ndarray, t: float) -> int:
    """Index of the entry of sorted ``times`` closest to ``t``."""
    i = int(np.searchsorted(times, t))
    cands = [j for j in (i - 1, i) if 0 <= j < len(times)]
    return min(cands, key=lambda j: abs(times[j] - t))


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _intrinsics(src: Path) -> tuple[float, float, float, float]:
    j = src / "camera_intrinsic.json"
    if j.is_file():
        from cadless.scan.importers.open3d_layout import read_intrinsic_json

        cam = read_intrinsic_json(j, 1.0)
        return cam.fx, cam.fy, cam.cx, cam.cy
    for key, k in FREIBURG_INTRINSICS.items():
        if key in src.absolute().name or key in str(src.absolute()):
            return k
    log.warning("%s: no camera_intrinsic.json and no freiburg1/2/3 in the name; using the TUM default "
                "intrinsics %s", src, DEFAULT_INTRINSICS)
    return DEFAULT_INTRINSICS


def read_tum(src: Path, cfg: ImportConfig) -> Dataset:
    """Read a TUM RGB-D sequence folder.

    Raises
    ------
    ScanFormatError
        Missing or malformed list files, no colour frame with both depth and a pose within
        ``MAX_DT_S``, undecodable images, colour/depth size mismatch.
    """
    rgb = read_list(src / "rgb.txt", 1)
    depth = read_list(src / "depth.txt", 1)
    gt = read_list(src / "groundtruth.txt", 7)
    dt_times = np.array([t for t, _ in depth])
    gt_times = np.array([t for t, _ in gt])
    fx, fy, cx, cy = _intrinsics(src)
    frames = []
    skipped = 0
    camera = None
    for t, (rel,) in rgb:
        jd, jg = nearest(dt_times, t), nearest(gt_times, t)
        if abs(dt_times[jd] - t) > MAX_DT_S or abs(gt_times[jg] - t) > MAX_DT_S:
            skipped += 1
            continue
        cpath, dpath = src / rel, src / depth[jd][1][0]
        if camera is None:
            import cv2

            first = cv2.imread(str(cpath), cv2.IMREAD_UNCHANGED)
            if first is None:
                raise ScanFormatError(f"{cpath}: cannot decode colour image (missing, truncated or not an image)")
            camera = CameraIntrinsics(first.shape[1], first.shape[0], fx, fy, cx, cy,
                                      cfg.depth_scale or DEPTH_SCALE, cfg.camera_model or "Kinect (TUM RGB-D)")
        try:
            vals = np.array([float(v) for v in gt[jg][1]])
        except ValueError:
            raise ScanFormatError(f"{src / 'groundtruth.txt'}: pose at {gt_times[jg]:.4f} is not numbers") from None
        cam2world = np.eye(4)
        cam2world[:3, :3] = quat_to_matrix(vals[3:])
        cam2world[:3, 3] = vals[:3]
        cam2world = check_cam2world(cam2world, f"{src / 'groundtruth.txt'} t={gt_times[jg]:.4f}")

        def load(cpath: Path = cpath, dpath: Path = dpath, camera: CameraIntrinsics = camera):
            color = read_image(cpath, "color")
            d = read_image(dpath, "depth")
            check_pair(color, d, cpath, dpath, camera)
            return color, d

        frames.append(DatasetFrame(load, cam2world, t - rgb[0][0], Path(rel).stem))
    if not frames:
        raise ScanFormatError(f"{src / 'groundtruth.txt'}: no colour frame has depth and a ground-truth pose within "
                              f"{MAX_DT_S} s (missing poses?)")
    if skipped:
        log.info("%s: skipped %d colour frames without depth or pose within %g s", src, skipped, MAX_DT_S)
    assert camera is not None
    return Dataset(camera, select(frames, cfg), {"format": "tum", "skipped_unassociated": skipped,
                                                 "time_origin_s": rgb[0][0]})
