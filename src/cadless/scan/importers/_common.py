"""Shared pieces of the dataset readers: the data they yield and the checks they share.

A reader turns a dataset folder (or file) into a :class:`Dataset`: the camera intrinsics
of the colour image that depth is aligned to, and a lazy sequence of :class:`DatasetFrame`.
:func:`cadless.scan.importers.import_dataset` writes it as a scan folder. Every problem
raises :class:`~cadless.errors.ScanFormatError` with a one-line message naming the file.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError, ScanFormatError
from cadless.geometry import check_transform
from cadless.camera import CameraIntrinsics

log = logging.getLogger(__name__)

#: How many entries of a folder a missing-file error lists.
LIST_ENTRIES = 12


@dataclass(frozen=True)
class ImportConfig:
    """Options of ``cadless import``.

    Attributes
    ----------
    depth_scale : float or None
        Depth units per metre (metres = value / depth_scale). None: the format's own
        (3DMatch/7-Scenes 1000, APC 10000, TUM 5000, Open3D 1000, bag: from the file).
    stride : int
        Keep every ``stride``-th frame.
    max_frames : int or None
        Keep at most this many frames (after ``stride``).
    camera_model : str or None
        Name recorded in ``scan.json`` ``camera.model`` (None: the format's).
    depth_encoding : str
        ``"auto"`` (detected from the first depth image), ``"plain"`` or ``"apc"`` (0.1 mm,
        circularly bit-shifted right by 3); for the ``frame-XXXXXX`` folders (3DMatch, APC).
    """

    depth_scale: float | None = None
    stride: int = 1
    max_frames: int | None = None
    camera_model: str | None = None
    depth_encoding: str = "auto"

    def check(self) -> ImportConfig:
        if self.depth_scale is not None and not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise InputError(f"depth_scale: expected a positive number of units per metre, got {self.depth_scale}")
        if self.stride < 1:
            raise InputError(f"stride: expected an integer >= 1, got {self.stride}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"max_frames: expected an integer >= 1, got {self.max_frames}")
        if self.depth_encoding not in ("auto", "plain", "apc"):
            raise InputError(f"depth_encoding: expected auto, plain or apc, got {self.depth_encoding!r}")
        return self


@dataclass(frozen=True, eq=False)
class DatasetFrame:
    """One frame read from a dataset, before it is written.

    Attributes
    ----------
    load : callable () -> (color, depth)
        Decodes the images: colour (H, W, 3) uint8 RGB, depth (H, W) uint16 in the
        dataset's units. Deferred so a long dataset is not held in memory.
    cam2world : (4, 4) float64 or None
        Camera optical frame -> the dataset's world frame (becomes ``flange2base``).
    time_s : float or None
        Capture time, seconds.
    name : str
        The frame's name in the dataset (file stem), recorded in ``scan.json``.
    """

    load: Callable[[], tuple[np.ndarray, np.ndarray]]
    cam2world: np.ndarray | None
    time_s: float | None
    name: str


@dataclass(frozen=True, eq=False)
class Dataset:
    """What a reader found: intrinsics, frames (lazy), and what to record about the source.

    Attributes
    ----------
    camera : CameraIntrinsics
        Of the colour image that depth is aligned to; ``depth_scale`` in the dataset's units.
    frames : list of DatasetFrame
    meta : dict
        JSON-ready facts about the source, stored under ``scan.json`` ``source``.
    extra_files : dict of str -> str
        Text files to write beside ``scan.json`` (e.g. ``bin2world.txt`` for APC).
    """

    camera: CameraIntrinsics
    frames: list[DatasetFrame]
    meta: dict[str, Any] = field(default_factory=dict)
    extra_files: dict[str, str] = field(default_factory=dict)


Reader = Callable[[Path, ImportConfig], Dataset]


def read_image(path: Path, kind: str) -> np.ndarray:
    """Decode ``path`` as colour (``kind="color"``: (H, W, 3) uint8 RGB) or depth ((H, W) uint16).

    Raises
    ------
    ScanFormatError
        Missing, truncated or undecodable file, or the wrong pixel type.
    """
    import cv2  # start-up: OpenCV on first use

    if not path.is_file():
        raise ScanFormatError(f"{path}: missing {kind} image")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ScanFormatError(f"{path}: cannot decode {kind} image (truncated or not an image)")
    if kind == "color":
        if img.ndim == 2 and img.dtype == np.uint8:
            img = np.repeat(img[..., None], 3, axis=2)
        if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
            raise ScanFormatError(f"{path}: expected an 8-bit colour image, got shape {img.shape} {img.dtype}")
        return np.ascontiguousarray(img[..., 2::-1])
    if img.ndim != 2 or img.dtype != np.uint16:
        raise ScanFormatError(f"{path}: expected a 16-bit single-channel depth image, got shape "
                              f"{img.shape} {img.dtype}")
    return img


def check_pair(color: np.ndarray, depth: np.ndarray, color_path: Any, depth_path: Any,
               camera: CameraIntrinsics) -> None:
    """Raise when colour and depth differ in size, or differ from the intrinsics' size."""
    if color.shape[:2] != depth.shape[:2]:
        raise ScanFormatError(f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but colour "
                              f"{color_path} is {color.shape[1]}x{color.shape[0]}; they must be "
                              "pixel-aligned (register depth to colour first)")
    if color.shape[:2] != (camera.height, camera.width):
        raise ScanFormatError(f"{color_path}: size {color.shape[1]}x{color.shape[0]} differs from the "
                              f"intrinsics' {camera.width}x{camera.height}")


def missing_file_error(folder: Path, what: str, looked_for: list[str]) -> ScanFormatError:
    """A one-line error: what is missing, the names looked for, and what ``folder`` holds."""
    try:
        entries = sorted(p.name + ("/" if p.is_dir() else "") for p in Path(folder).iterdir())
    except OSError:
        entries = []
    shown = ", ".join(entries[:LIST_ENTRIES]) + (f" ... ({len(entries)} entries)" if len(entries) > LIST_ENTRIES
                                                 else "")
    return ScanFormatError(f"{folder}: no {what}: looked for {', '.join(looked_for)}; the folder holds "
                           f"{shown or 'nothing'}")


def read_matrix_text(path: Path, rows: int = 4, cols: int = 4, what: str = "matrix") -> np.ndarray:
    """Read a whitespace-separated ``rows`` x ``cols`` matrix of numbers from a text file."""
    if not path.is_file():
        raise ScanFormatError(f"{path}: missing {what} file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScanFormatError(f"{path}: unreadable ({exc})") from None
    return parse_matrix(text, rows, cols, f"{path}", what)


def parse_matrix(text: str, rows: int, cols: int, where: str, what: str = "matrix") -> np.ndarray:
    try:
        vals = [float(v) for v in text.split()]
    except ValueError:
        raise ScanFormatError(f"{where}: {what} must be {rows}x{cols} numbers, found text that is not a number") from None
    if len(vals) != rows * cols:
        raise ScanFormatError(f"{where}: {what} must be {rows}x{cols} = {rows * cols} numbers, got {len(vals)} "
                              "(truncated?)")
    return np.array(vals, dtype=np.float64).reshape(rows, cols)


def check_cam2world(m: np.ndarray, where: str, tol: float = 1e-4) -> np.ndarray:
    """Validate a camera-to-world pose read from a dataset, re-orthonormalising tiny errors.

    Datasets store poses as printed text (often 6-9 digits), so the rotation block is
    orthonormal only to ~1e-6; it is projected onto the nearest rotation when within ``tol``.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ScanFormatError(f"{where}: camera pose is not a finite 4x4 matrix (missing or invalid pose)")
    u, _, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0 or np.abs(r - m[:3, :3]).max() > tol:
        raise ScanFormatError(f"{where}: camera pose is not a rigid transform (rotation block off by "
                              f"{np.abs(r - m[:3, :3]).max():.2e})")
    out = m.copy()
    out[:3, :3] = r
    try:
        return check_transform(out, where)
    except InputError as exc:
        raise ScanFormatError(str(exc)) from None


_NUM = re.compile(r"(\d+)")


def camera_from_first_image(colors: list[Path], k: np.ndarray, depth_scale: float, model: str) -> CameraIntrinsics:
    """Intrinsics from a 3x3 K and the size of the first colour image (decoded once).

    Raises
    ------
    ScanFormatError
        If the first image cannot be decoded.
    """
    import cv2  # start-up: OpenCV on first use

    first = cv2.imread(str(colors[0]), cv2.IMREAD_UNCHANGED)
    if first is None:
        raise ScanFormatError(f"{colors[0]}: cannot decode colour image (truncated or not an image)")
    h, w = first.shape[:2]
    return CameraIntrinsics(w, h, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                            depth_scale, model)


def numbered(paths: list[Path]) -> list[Path]:
    """Sort paths by the last number in their name (frame-000010 after frame-000009)."""
    def key(p: Path) -> tuple[int, str]:
        nums = _NUM.findall(p.name)
        return (int(nums[-1]) if nums else -1, p.name)
    return sorted(paths, key=key)


def select(frames: list[DatasetFrame], cfg: ImportConfig) -> list[DatasetFrame]:
    """Apply ``stride`` and ``max_frames``."""
    frames = frames[:: cfg.stride]
    return frames[: cfg.max_frames] if cfg.max_frames else frames
