"""Reader of the APC 2016 (Zeng et al., apc-vision-toolbox) scene layout.

```
SCENE/cam.info.txt              '#' headers, each followed by a whitespace matrix
SCENE/frame-XXXXXX.color.png    8-bit RGB
SCENE/frame-XXXXXX.depth.png    uint16, registered to colour, 0.1 mm units, every value
                                circularly bit-shifted right by 3
```

``cam.info.txt`` holds the colour intrinsics (3x3), depth intrinsics, the
depth-to-colour extrinsic, ``Bin-to-world`` (4x4; shelf scenes) or ``Tote-to-world``, and
one camera-to-world 4x4 per frame. Depth is decoded here
(``raw = ((d << 13) | (d >> 3)) & 0xFFFF``) and kept in 0.1 mm (``depth_scale`` 10000).
The Bin-to-world matrix is written beside ``scan.json`` as ``bin2world.txt`` (the
``--cad2base`` of ``cadless evaluate`` for ``models/binB.ply``).
"""

from __future__ import annotations

import re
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
    parse_matrix,
    read_image,
    select,
)

DEPTH_SCALE = 10000.0  # 0.1 mm units
_POSE_HEADER = re.compile(r"camera-to-world.*for\s+(frame-\d+)", re.IGNORECASE)


def decode_depth(d: np.ndarray) -> np.ndarray:
    """Undo APC's circular right shift by 3 bits: (H, W) uint16 -> uint16 in 0.1 mm."""
    d = d.astype(np.uint32)
    return (((d << 13) | (d >> 3)) & 0xFFFF).astype(np.uint16)


def encode_depth(raw: np.ndarray) -> np.ndarray:
    """Inverse of :func:`decode_depth` (circular right shift by 3), for writing fixtures."""
    r = raw.astype(np.uint32)
    return (((r >> 13) | (r << 3)) & 0xFFFF).astype(np.uint16)


def parse_cam_info(path: Path) -> dict[str, np.ndarray]:
    """Sections of ``cam.info.txt``: header text (without '#') -> matrix (rows x cols).

    Header lines that are ``key: value`` metadata (``# Environment: shelf``) map to
    zero-size arrays; their text is in :func:`cam_info_fields`.
    """
    if not path.is_file():
        raise ScanFormatError(f"{path}: missing (an APC 2016 scene needs cam.info.txt)")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScanFormatError(f"{path}: unreadable ({exc})") from None
    sections: dict[str, np.ndarray] = {}
    header, rows = None, []

    def close() -> None:
        if header is not None and rows:
            ncols = {len(r) for r in rows}
            if len(ncols) != 1:
                raise ScanFormatError(f"{path}: matrix under '# {header}' has rows of different lengths "
                                      "(truncated?)")
            text = "\n".join(" ".join(r) for r in rows)
            sections[header] = parse_matrix(text, len(rows), ncols.pop(), f"{path} '# {header}'")

    for line in lines:
        s = line.strip()
        if s.startswith("#"):
            close()
            header, rows = s.lstrip("#").strip(), []
        elif s:
            rows.append(s.split())
    close()
    return sections


def _section(sections: dict[str, np.ndarray], path: Path, pattern: str, shape: tuple[int, int]) -> np.ndarray | None:
    for k, m in sections.items():
        if re.search(pattern, k, re.IGNORECASE):
            if m.shape != shape:
                raise ScanFormatError(f"{path} '# {k}': expected a {shape[0]}x{shape[1]} matrix, got "
                                      f"{m.shape[0]}x{m.shape[1]} (truncated?)")
            return m
    return None


def read_apc2016(src: Path, cfg: ImportConfig) -> Dataset:
    """Read an APC 2016 scene folder.

    Parameters
    ----------
    src : Path
        The scene folder (holds ``cam.info.txt`` and ``frame-*.color.png``).
    cfg : ImportConfig

    Returns
    -------
    Dataset
        ``camera`` = colour intrinsics (depth is registered to colour), depth in 0.1 mm.

    Raises
    ------
    ScanFormatError
        Missing ``cam.info.txt`` or colour intrinsics, a frame without a camera pose, a
        truncated matrix, missing/undecodable images, colour/depth size mismatch.
    """
    info_path = src / "cam.info.txt"
    sections = parse_cam_info(info_path)
    k = _section(sections, info_path, r"^color camera intrinsic", (3, 3))
    if k is None:
        raise ScanFormatError(f"{info_path}: no '# Color camera intrinsic matrix' section")
    poses = {}
    for key, m in sections.items():
        hit = _POSE_HEADER.search(key)
        if hit:
            poses[hit.group(1)] = m
    colors = numbered(list(src.glob("frame-*.color.png")))
    if not colors:
        raise ScanFormatError(f"{src}: no frame-XXXXXX.color.png images (not an APC 2016 scene folder?)")
    camera = camera_from_first_image(colors, k, cfg.depth_scale or DEPTH_SCALE,
                                     cfg.camera_model or "Intel RealSense F200 (APC 2016)")
    frames = []
    for cpath in colors:
        name = cpath.name[: -len(".color.png")]
        dpath = src / f"{name}.depth.png"
        if name not in poses:
            raise ScanFormatError(f"{info_path}: no camera-to-world matrix for {name} (missing pose)")
        cam2world = check_cam2world(poses[name], f"{info_path} '{name}'")

        def load(cpath: Path = cpath, dpath: Path = dpath) -> tuple[np.ndarray, np.ndarray]:
            color = read_image(cpath, "color")
            depth = decode_depth(read_image(dpath, "depth"))
            check_pair(color, depth, cpath, dpath, camera)
            return color, depth

        if not dpath.is_file():
            raise ScanFormatError(f"{dpath}: missing depth image for {cpath.name}")
        frames.append(DatasetFrame(load, cam2world, None, name))
    extra = {}
    meta = {"format": "apc2016", "world": "robot base (APC shelf/tote frame of the dataset)"}
    for label, pattern in (("bin2world", r"^bin-to-world"), ("tote2world", r"^tote-to-world")):
        m = _section(sections, info_path, pattern, (4, 4))
        if m is not None:
            check_cam2world(m, f"{info_path} '{label}'")
            extra[f"{label}.txt"] = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n"
            meta[label] = m.tolist()
    depth_k = _section(sections, info_path, r"^depth camera intrinsic", (3, 3))
    if depth_k is not None:
        meta["depth_intrinsics_unused"] = "depth is already registered to colour"
    return Dataset(camera, select(frames, cfg), meta, extra)
