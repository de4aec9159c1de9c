"""Reader of the TUM RGB-D benchmark layout.

```
SEQ/rgb.txt            "timestamp rgb/XXXX.png" lines ('#' comments)
SEQ/depth.txt          "timestamp depth/XXXX.png"
SEQ/groundtruth.txt    "timestamp tx ty tz qx qy qz qw": the colour camera's optical centre
                       in the motion-capture world frame (camera-to-world)
SEQ/rgb/*.png  SEQ/depth/*.png     depth uint16, 5000 units per metre
```

Colour and depth are paired by ``associations.txt`` (or ``associate.txt``: the output of
the benchmark's ``associate.py``, "t_rgb rgb/X.png t_depth depth/Y.png" per line) when the
folder has one, else by nearest timestamp (``max_dt_s``, ``associate.py``'s default
0.02 s); the ground-truth pose is the one nearest in time within the same tolerance.
Colour frames with no depth or no pose that close are skipped (logged). Without
``groundtruth.txt`` (own recordings, the benchmark's test sequences) the first frame is
placed at the origin and the others carry no pose: only odometry can place them.
Intrinsics: ``camera_intrinsic.json`` (Open3D's format) in SEQ if present, else the
published ones of freiburg1/2/3 from the folder name, else the benchmark's default
525/525/319.5/239.5 (warned). The images are used as stored (TUM recommends
undistortion only for fr1/fr2 precision work).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cadless.errors import ScanFormatError
from cadless.camera import CameraIntrinsics
from cadless.scan.importers._common import (Dataset, DatasetFrame, ImportConfig, check_cam2world, check_pair,
                                            missing_file_error, read_image, select)
from cadless.scan.importers.open3d_layout import read_intrinsic_json

log = logging.getLogger(__name__)

DEPTH_SCALE = 5000.0
MAX_DT_S = 0.02
#: Published colour intrinsics (fx, fy, cx, cy) of the TUM RGB-D sensors.
FREIBURG_INTRINSICS = {"freiburg1": (517.3, 516.5, 318.6, 255.3), "freiburg2": (520.9, 521.0, 325.1, 249.7),
                       "freiburg3": (535.4, 539.2, 320.1, 247.6)}
DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
ASSOCIATION_FILES = ("associations.txt", "associate.txt")


def read_list(path: Path, ncols: int, at_least: bool = False) -> list[tuple[float, list[str]]]:
    """Lines ``timestamp v1 v2 ...`` of a TUM list file, sorted by time.

    ``at_least``: lines may carry more than ``ncols`` values (kept).
    """
    if not path.is_file():
        raise missing_file_error(path.parent, path.name, [path.name] + (
            [] if path.name == "groundtruth.txt" else [f"or {' / '.join(ASSOCIATION_FILES)} instead of rgb.txt "
                                                       "and depth.txt"]))
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != ncols + 1 and not (at_least and len(parts) > ncols + 1):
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
        cam = read_intrinsic_json(j, 1.0)
        return cam.fx, cam.fy, cam.cx, cam.cy
    for key, k in FREIBURG_INTRINSICS.items():
        if key in src.absolute().name or key in str(src.absolute()):
            return k
    log.warning("%s: no camera_intrinsic.json and no freiburg1/2/3 in the name; using the TUM default "
                "intrinsics %s", src, DEFAULT_INTRINSICS)
    return DEFAULT_INTRINSICS


def _pairs(src: Path) -> tuple[list[tuple[float, str, float, str]], str]:
    """Colour/depth pairs ``(t_rgb, rgb path, t_depth, depth path)`` and how they were paired."""
    assoc = next((src / n for n in ASSOCIATION_FILES if (src / n).is_file()), None)
    if assoc is not None:
        rows = read_list(assoc, 3, at_least=True)
        try:
            return [(t, v[0], float(v[1]), v[2]) for t, v in rows], assoc.name
        except ValueError:
            raise ScanFormatError(f"{assoc}: expected 't_rgb rgb/X.png t_depth depth/Y.png' lines") from None
    rgb = read_list(src / "rgb.txt", 1)
    depth = read_list(src / "depth.txt", 1)
    dt_times = np.array([t for t, _ in depth])
    pairs = []
    for t, (rel,) in rgb:
        jd = nearest(dt_times, t)
        pairs.append((t, rel, float(dt_times[jd]), depth[jd][1][0]))
    return pairs, f"nearest timestamp within {MAX_DT_S} s"


def _poses(src: Path) -> tuple[np.ndarray, list] | None:
    """Ground-truth times and values, or None when the sequence has no ``groundtruth.txt``."""
    if not (src / "groundtruth.txt").is_file():
        return None
    gt = read_list(src / "groundtruth.txt", 7)
    return np.array([t for t, _ in gt]), gt


def _pose(src: Path, gt: list, j: int, t_gt: float) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in gt[j][1]])
    except ValueError:
        raise ScanFormatError(f"{src / 'groundtruth.txt'}: pose at {t_gt:.4f} is not numbers") from None
    cam2world = np.eye(4)
    cam2world[:3, :3] = quat_to_matrix(vals[3:])
    cam2world[:3, 3] = vals[:3]
    return check_cam2world(cam2world, f"{src / 'groundtruth.txt'} t={t_gt:.4f}")


def read_tum(src: Path, cfg: ImportConfig) -> Dataset:
    """Read a TUM RGB-D sequence folder.

    Raises
    ------
    ScanFormatError
        Missing or malformed list files (naming what was looked for), no colour frame with
        both depth and a pose within ``MAX_DT_S``, undecodable images, colour/depth size
        mismatch.
    """
    pairs, paired_by = _pairs(src)
    gt = _poses(src)
    fx, fy, cx, cy = _intrinsics(src)
    frames = []
    skipped = 0
    camera = None
    t0 = pairs[0][0]
    for t, rel, t_d, rel_d in pairs:
        if abs(t_d - t) > MAX_DT_S:
            skipped += 1
            continue
        cam2world = None
        if gt is not None:
            jg = nearest(gt[0], t)
            if abs(gt[0][jg] - t) > MAX_DT_S:
                skipped += 1
                continue
            cam2world = _pose(src, gt[1], jg, float(gt[0][jg]))
        elif not frames:
            cam2world = np.eye(4)  # no ground truth: the first frame is the world
        cpath, dpath = src / rel, src / rel_d
        if camera is None:
            import cv2  # start-up: OpenCV on first use

            first = cv2.imread(str(cpath), cv2.IMREAD_UNCHANGED)
            if first is None:
                raise ScanFormatError(f"{cpath}: cannot decode colour image (missing, truncated or not an image)")
            camera = _sized(CameraIntrinsics(640, 480, fx, fy, cx, cy, cfg.depth_scale or DEPTH_SCALE,
                                             cfg.camera_model or "Kinect (TUM RGB-D)"), first.shape[1], first.shape[0],
                            cpath)

        def load(cpath: Path = cpath, dpath: Path = dpath, camera: CameraIntrinsics = camera):
            color = read_image(cpath, "color")
            d = read_image(dpath, "depth")
            check_pair(color, d, cpath, dpath, camera)
            return color, d

        frames.append(DatasetFrame(load, cam2world, t - t0, Path(rel).stem))
    if not frames:
        raise ScanFormatError(f"{src / 'groundtruth.txt'}: no colour frame has depth and a ground-truth pose within "
                              f"{MAX_DT_S} s (missing poses?)")
    if skipped:
        log.info("%s: skipped %d colour frames without depth or pose within %g s", src, skipped, MAX_DT_S)
    if gt is None:
        log.warning("%s: no groundtruth.txt: the first frame is the world and the others have no pose (use "
                    "--poses odometry)", src)
    assert camera is not None
    meta = {"format": "tum", "dataset": "TUM RGB-D", "sensor": camera.model, "scene_kind": "room",
            "skipped_unassociated": skipped, "time_origin_s": t0, "paired_by": paired_by,
            "poses_from": "groundtruth.txt" if gt is not None else None}
    if gt is None:
        meta["world"] = "the first camera frame (no groundtruth.txt)"
    return Dataset(camera, select(frames, cfg), meta)


def _sized(camera: CameraIntrinsics, width: int, height: int, where: Path) -> CameraIntrinsics:
    """The sensor's 640x480 intrinsics, scaled when the images were resized (same aspect)."""
    if (width, height) == (camera.width, camera.height):
        return camera
    if abs(width / camera.width - height / camera.height) > 0.01:
        raise ScanFormatError(f"{where}: {width}x{height} images but the TUM sensors' intrinsics are for 640x480 "
                              "(another aspect ratio: cropped? give the intrinsics with the dataset)")
    log.warning("%s: %dx%d images: the TUM sensors' 640x480 intrinsics scaled to them", where, width, height)
    return camera.scaled(width / camera.width)
