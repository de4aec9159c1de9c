"""Reader and writer of scan folders (contracts section 1), validated at the boundary.

A scan folder holds ``scan.json``, ``color/NNNNNN.png`` (8-bit RGB), ``depth/NNNNNN.png``
(16-bit, metres = value / depth_scale, 0 = no data) and, from the simulator only,
``truth/``. :func:`read_scan` checks the JSON, every matrix and every image header (size,
bit depth) without decoding pixels; :func:`load_frame` decodes one frame.
"""

from __future__ import annotations

import json
import math
import os
import stat
import struct
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.camera import MAX_IMAGE_PIXELS, CameraIntrinsics
from cadless.errors import InputError, ScanFormatError
from cadless.geometry import check_transform
from cadless.jsonio import read_json
from cadless.outdir import atomic_output_dir
from cadless.safeio import short
from cadless.robot.kinematics import get_robot

FORMAT = "cadless-scan"
VERSION = 1
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Largest decoded scan (all colour and depth images, 5 bytes a pixel): 8 GiB, about 1,800
#: frames at 1280x720 (use ``cadless import --stride`` for longer recordings).
MAX_DECODED_BYTES = 8 << 30
#: Most frames in one scan.
MAX_FRAMES = 100_000


@dataclass(frozen=True)
class ScanFrame:
    """One frame of a scan: image paths (absolute), capture time and the robot pose."""

    index: int
    color_path: Path
    depth_path: Path
    time_s: float | None = None
    flange2base: np.ndarray | None = None
    joints_rad: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Scan:
    """A validated scan folder.

    ``meta`` keeps every other top-level field of ``scan.json`` (acquisition settings,
    source dataset, ...) so that nothing written by another tool is lost.
    """

    root: Path
    camera: CameraIntrinsics
    cam2flange: np.ndarray
    frames: tuple[ScanFrame, ...]
    robot_model: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    #: False when ``scan.json`` has no ``cam2flange`` (then ``cam2flange`` is the identity,
    #: which the plausibility checks refuse for a robot scan).
    hand_eye_given: bool = True

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def truth_dir(self) -> Path | None:
        """``root/truth`` when the folder has ground truth, else None."""
        d = self.root / "truth"
        return d if (d / "truth.json").is_file() else None

    def cam2base(self, index: int) -> np.ndarray:
        """``flange2base @ cam2flange`` of frame ``index``; raises if the frame has no pose."""
        f = self.frames[index]
        if f.flange2base is None:
            raise ScanFormatError(f"{self.root / 'scan.json'} frames[{index}]: no flange2base")
        return f.flange2base @ self.cam2flange


def read_scan(path: str | os.PathLike, check_images: bool = True) -> Scan:
    """Read and validate a scan folder.

    Parameters
    ----------
    path : path
        The scan folder (or its ``scan.json``).
    check_images : bool
        Check that every image exists and that its PNG header has the expected size and
        bit depth (reads 33 bytes per image, decodes nothing).

    Returns
    -------
    Scan

    Raises
    ------
    ScanFormatError
        With a one-line message naming the file and field: missing/invalid JSON, unknown
        format or version, bad intrinsics, a non-rigid or non-finite matrix, a path outside
        the folder, a missing or unreadable image, a size mismatch.
    """
    root = Path(path)
    if root.name == "scan.json" and root.is_file():
        root = root.parent
    root = root.absolute()
    jpath = root / "scan.json"
    doc = _scan_document(root, jpath)
    camera = CameraIntrinsics.from_json(doc.get("camera"), f"{jpath} camera")
    hand_eye_given = doc.get("cam2flange") is not None
    try:
        cam2flange = check_transform(doc.get("cam2flange") if hand_eye_given else np.eye(4).tolist(),
                                     f"{jpath} cam2flange")
    except ValueError as exc:
        raise ScanFormatError(str(exc)) from None
    robot = doc.get("robot")
    robot_model = robot.get("model") if isinstance(robot, dict) else None
    if robot_model is not None and not isinstance(robot_model, str):
        raise ScanFormatError(f"{jpath} robot.model: expected a string, got {short(robot_model)}")
    frames_doc = doc.get("frames")
    if not isinstance(frames_doc, list) or not frames_doc:
        raise ScanFormatError(f"{jpath} frames: expected a non-empty list")
    decoded = len(frames_doc) * camera.width * camera.height * 5
    if len(frames_doc) > MAX_FRAMES or decoded > MAX_DECODED_BYTES:
        raise ScanFormatError(f"{jpath} frames: {len(frames_doc)} frames of {camera.width}x{camera.height} decode "
                              f"to {decoded / 2**30:.1f} GiB, more than the {MAX_DECODED_BYTES / 2**30:g} GiB "
                              f"(and {MAX_FRAMES} frames) accepted; keep every N-th frame (cadless import --stride)")
    frames = [_scan_frame(root, i, fd, robot_model, f"{jpath} frames[{i}]") for i, fd in enumerate(frames_doc)]
    if frames[0].flange2base is None:
        raise ScanFormatError(f"{jpath} frames[0]: the first frame needs flange2base or joints_rad "
                              "(it anchors the scan in the robot base frame)")
    if check_images:
        for f in frames:
            _check_png(f.color_path, camera, 8, (2,), "8-bit RGB")
            _check_png(f.depth_path, camera, 16, (0,), "16-bit grey")
    meta = {k: v for k, v in doc.items()
            if k not in ("format", "version", "camera", "cam2flange", "robot", "frames")}
    return Scan(root, camera, cam2flange, tuple(frames), robot_model, meta, hand_eye_given)


def _scan_document(root: Path, jpath: Path) -> dict[str, object]:
    """``scan.json`` of the folder ``root``, checked to be a cadless scan of this version."""
    if not root.is_dir():
        raise ScanFormatError(f"{root}: scan folder does not exist")
    if not jpath.exists():
        raise ScanFormatError(f"{jpath}: missing (a scan folder needs scan.json)")
    try:
        doc = read_json(jpath, "missing (a scan folder needs scan.json)")
    except InputError as exc:
        raise ScanFormatError(str(exc)) from None
    if not isinstance(doc, dict):
        raise ScanFormatError(f"{jpath}: expected a JSON object at top level")
    if doc.get("format", FORMAT) != FORMAT:
        raise ScanFormatError(f"{jpath} format: expected {FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("version") != VERSION:
        raise ScanFormatError(f"{jpath} version: expected {VERSION}, got {doc.get('version')!r}")
    return doc


def _scan_frame(root: Path, i: int, fd: object, robot_model: str | None, where: str) -> ScanFrame:
    """Frame ``i`` of ``scan.json``: image paths inside ``root``, time, and the flange pose
    (given, or from the joints by the robot's forward kinematics)."""
    if not isinstance(fd, dict):
        raise ScanFormatError(f"{where}: expected an object")
    color = _inside(root, fd.get("color"), f"{where}.color")
    depth = _inside(root, fd.get("depth"), f"{where}.depth")
    time_s = fd.get("time_s")
    if time_s is not None and (isinstance(time_s, bool) or not isinstance(time_s, (int, float))
                               or not math.isfinite(time_s)):
        raise ScanFormatError(f"{where}.time_s: expected a finite number, got {time_s!r}")
    flange2base = None
    joints = None
    if fd.get("flange2base") is not None:
        try:
            flange2base = check_transform(fd["flange2base"], f"{where}.flange2base")
        except ValueError as exc:
            raise ScanFormatError(str(exc)) from None
    elif fd.get("joints_rad") is not None:
        joints = _joints(fd["joints_rad"], f"{where}.joints_rad")
        flange2base = _forward_kinematics(robot_model, joints, f"{where}.joints_rad")
    return ScanFrame(i, color, depth, None if time_s is None else float(time_s), flange2base, joints)


def load_frame(scan: Scan, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Decode frame ``index``.

    Returns
    -------
    color : (H, W, 3) uint8, RGB
    depth : (H, W) uint16, metres = value / scan.camera.depth_scale, 0 = no data

    Raises
    ------
    ScanFormatError
        If an image cannot be decoded or its size/type is not what the scan declares.
    """
    return load_color(scan, index), load_depth(scan, index)


def load_color(scan: Scan, index: int) -> np.ndarray:
    """Decode frame ``index``'s colour image: (H, W, 3) uint8, RGB. Raises as :func:`load_frame`."""
    import cv2  # deferred: keeps `import cadless.scan` light

    path = scan.frames[index].color_path
    color = _decode(path, index)
    if color.ndim != 3 or color.shape[2] not in (3, 4) or color.dtype != np.uint8:
        raise ScanFormatError(f"{path}: expected 8-bit RGB, got shape {color.shape} {color.dtype}")
    _check_size(path, color, scan.camera, index)
    return cv2.cvtColor(color, cv2.COLOR_BGR2RGB if color.shape[2] == 3 else cv2.COLOR_BGRA2RGB)


def load_depth(scan: Scan, index: int) -> np.ndarray:
    """Decode frame ``index``'s depth image: (H, W) uint16, scan units. Raises as :func:`load_frame`."""
    path = scan.frames[index].depth_path
    depth = _decode(path, index)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise ScanFormatError(f"{path}: expected 16-bit single-channel depth, got "
                              f"shape {depth.shape} {depth.dtype}")
    _check_size(path, depth, scan.camera, index)
    return depth


def _decode(path: Path, index: int) -> np.ndarray:
    """Decode one PNG; its header is checked first (pixel count, size) so nothing huge is allocated."""
    import cv2  # start-up: OpenCV on first use

    _png_header(path, f" (frame {index})")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ScanFormatError(f"{path}: cannot decode image (frame {index})")
    return img


def _check_size(path: Path, img: np.ndarray, cam: CameraIntrinsics, index: int) -> None:
    if img.shape[:2] != (cam.height, cam.width):
        raise ScanFormatError(f"{path}: size {img.shape[1]}x{img.shape[0]} differs from camera "
                              f"{cam.width}x{cam.height} (frame {index})")


class ScanWriter:
    """Write a scan folder atomically (temporary folder renamed when complete).

    Use as a context manager::

        with ScanWriter(out, camera, cam2flange, robot_model="UR5e") as w:
            w.add_frame(color, depth, time_s=0.0, flange2base=f2b)
            w.truth_path("truth.json").write_text(...)
            w.meta["acquisition"] = {...}

    On an exception nothing is left at ``out``.
    """

    def __init__(self, out: str | os.PathLike, camera: CameraIntrinsics, cam2flange: np.ndarray | None,
                 robot_model: str | None = "UR5e", overwrite: bool = True, png_compression: int = 1):
        self.out = Path(out)
        self.camera = camera
        # None: no hand-eye calibration yet (``scan.json`` gets no ``cam2flange``)
        self.cam2flange = None if cam2flange is None else check_transform(cam2flange, "cam2flange")
        self.robot_model = robot_model
        self.meta: dict[str, Any] = {}
        self._frames: list[dict[str, Any]] = []
        self._overwrite = overwrite
        self._png_compression = int(png_compression)
        self._ctx = None
        self._tmp: Path | None = None

    def __enter__(self) -> ScanWriter:
        self._ctx = atomic_output_dir(self.out, overwrite=self._overwrite)
        self._tmp = self._ctx.__enter__()
        (self._tmp / "color").mkdir()
        (self._tmp / "depth").mkdir()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self._ctx is not None and self._tmp is not None
        if exc_type is None:
            try:
                self._write_json()
            except BaseException as e:  # noqa: BLE001 - rethrown through the context
                return bool(self._ctx.__exit__(type(e), e, e.__traceback__))
        return bool(self._ctx.__exit__(exc_type, exc, tb))

    @property
    def path(self) -> Path:
        """The temporary folder being written (valid inside the ``with`` block)."""
        assert self._tmp is not None, "use ScanWriter as a context manager"
        return self._tmp

    def truth_path(self, name: str) -> Path:
        """Path of ``truth/NAME`` inside the folder being written (creates ``truth/``)."""
        d = self.path / "truth"
        d.mkdir(exist_ok=True)
        return d / name

    def add_frame(self, color: np.ndarray, depth: np.ndarray, time_s: float | None = None,
                  flange2base: np.ndarray | None = None,
                  joints_rad: Sequence[float] | None = None, **extra: Any) -> int:
        """Write one frame's images and record its entry; returns the frame index.

        ``color`` is (H, W, 3) uint8 RGB, ``depth`` (H, W) uint16 in scan depth units.
        """
        import cv2  # start-up: OpenCV on first use

        i = len(self._frames)
        cam = self.camera
        if color.shape != (cam.height, cam.width, 3) or color.dtype != np.uint8:
            raise ScanFormatError(f"frame {i}: colour must be ({cam.height}, {cam.width}, 3) uint8, "
                                  f"got {color.shape} {color.dtype}")
        if depth.shape != (cam.height, cam.width) or depth.dtype != np.uint16:
            raise ScanFormatError(f"frame {i}: depth must be ({cam.height}, {cam.width}) uint16, "
                                  f"got {depth.shape} {depth.dtype}")
        cname, dname = f"color/{i:06d}.png", f"depth/{i:06d}.png"
        png = [cv2.IMWRITE_PNG_COMPRESSION, self._png_compression]
        if not cv2.imwrite(str(self.path / cname), np.ascontiguousarray(color[..., ::-1]), png):
            raise OSError(f"{self.path / cname}: could not write image")
        if not cv2.imwrite(str(self.path / dname), depth, png):
            raise OSError(f"{self.path / dname}: could not write image")
        entry: dict[str, Any] = {"color": cname, "depth": dname}
        if time_s is not None:
            entry["time_s"] = float(time_s)
        if flange2base is not None:
            entry["flange2base"] = check_transform(flange2base, f"frame {i} flange2base").tolist()
        if joints_rad is not None:
            entry["joints_rad"] = [float(q) for q in joints_rad]
        entry.update(extra)
        self._frames.append(entry)
        return i

    def _write_json(self) -> None:
        if not self._frames:
            raise ScanFormatError(f"{self.out}: a scan needs at least one frame")
        doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "camera": self.camera.to_json()}
        if self.cam2flange is not None:
            doc["cam2flange"] = self.cam2flange.tolist()
        if self.robot_model:
            doc["robot"] = {"model": self.robot_model}
        doc.update(self.meta)
        doc["frames"] = self._frames
        (self.path / "scan.json").write_text(json.dumps(doc, indent=1))


def _inside(root: Path, rel: Any, where: str) -> Path:
    if not isinstance(rel, str) or not rel:
        raise ScanFormatError(f"{where}: expected a relative path string, got {short(rel)}")
    if "\x00" in rel:
        raise ScanFormatError(f"{where}: path {short(rel)} contains a NUL byte")
    if len(rel) > 4096:
        raise ScanFormatError(f"{where}: path of {len(rel)} characters is too long")
    if os.path.isabs(rel) or rel.startswith(("/", "\\")):
        raise ScanFormatError(f"{where}: path {rel!r} is absolute; paths must stay inside the scan folder")
    try:
        full = (root / rel).resolve()
    except (RuntimeError, OSError) as exc:  # a symlink loop (RuntimeError before Python 3.13)
        raise ScanFormatError(f"{where}: path {short(rel)} cannot be resolved ({exc})") from None
    if os.path.commonpath([str(full), str(root.resolve())]) != str(root.resolve()):
        raise ScanFormatError(f"{where}: path {rel!r} escapes the scan folder")
    return root / rel


def _joints(value: Any, where: str) -> tuple[float, ...]:
    try:
        q = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ScanFormatError(f"{where}: expected 6 numbers, got {value!r}") from None
    if len(q) != 6 or not all(math.isfinite(v) for v in q):
        raise ScanFormatError(f"{where}: expected 6 finite numbers, got {value!r}")
    return tuple(q)


def _forward_kinematics(robot_model: str | None, joints: tuple[float, ...], where: str) -> np.ndarray:
    try:
        robot = get_robot(robot_model or "UR5e")
    except KeyError as exc:
        raise ScanFormatError(f"{where}: cannot compute flange2base: {exc.args[0]}") from None
    return robot.forward(np.asarray(joints))


def _regular_image(path: Path) -> None:
    """Raise unless ``path`` is an existing regular file (a FIFO would block the reader)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ScanFormatError(f"{path}: image file is missing") from None
    except OSError as exc:
        raise ScanFormatError(f"{path}: cannot read image ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ScanFormatError(f"{path}: not a regular file (a folder, FIFO or device cannot be an image)")


def _png_header(path: Path, suffix: str = "") -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's header, refusing huge images.

    Reads 33 bytes of a regular file; raises ScanFormatError for anything else, and for a
    header that claims more than :data:`MAX_IMAGE_PIXELS` pixels (before any decoder
    allocates them).
    """
    _regular_image(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
    except OSError as exc:
        raise ScanFormatError(f"{path}: cannot read image ({exc.strerror}){suffix}") from None
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ScanFormatError(f"{path}: not a PNG image (truncated or wrong format){suffix}")
    width, height, depth_bits, ctype = struct.unpack(">IIBB", head[16:26])
    if width * height > MAX_IMAGE_PIXELS:
        raise ScanFormatError(f"{path}: the PNG header claims {width}x{height} pixels, more than the "
                              f"{MAX_IMAGE_PIXELS} accepted{suffix}")
    return width, height, depth_bits, ctype


def _check_png(path: Path, camera: CameraIntrinsics, bit_depth: int, colour_types: tuple[int, ...],
               what: str) -> None:
    width, height, depth_bits, ctype = _png_header(path)
    if (width, height) != (camera.width, camera.height):
        raise ScanFormatError(f"{path}: size {width}x{height} differs from camera "
                              f"{camera.width}x{camera.height} in scan.json")
    if depth_bits != bit_depth or ctype not in colour_types:
        raise ScanFormatError(f"{path}: expected {what} PNG, got bit depth {depth_bits}, colour type {ctype}")


class FrameLoader:
    """Decode every frame of a scan in background threads, starting at construction.

    PNG decoding (OpenCV) releases the GIL, so frames decode on the other core while the
    caller does other work, such as importing Open3D. :meth:`result` waits for all frames.

    Parameters
    ----------
    scan : Scan
    threads : int
        Decoding threads.
    depth_first : bool
        Decode every depth image before the colour images (for a stage that needs depth
        only, such as inferring the working volume from robot poses, :meth:`depths`);
        otherwise frame by frame, depth then colour (for odometry, which walks the frames
        in order).
    """

    def __init__(self, scan: Scan, threads: int = 2, depth_first: bool = False):
        import cv2  # noqa: F401 - imported here, not in the threads: an import needs the GIL,
        # which the caller's own imports hold most of the time, and decoding waits for it.

        self.scan = scan
        self._t0 = time.perf_counter()
        self._done_s = 0.0
        self.elapsed_s: float | None = None
        n = len(scan.frames)
        pool = ThreadPoolExecutor(max_workers=max(1, threads), thread_name_prefix="cadless-load")
        self._colors: list[Any] = [None] * n
        self._depths: list[Any] = [None] * n
        order = ([(load_depth, i) for i in range(n)] + [(load_color, i) for i in range(n)] if depth_first
                 else [job for i in range(n) for job in ((load_depth, i), (load_color, i))])
        for fn, i in order:
            (self._depths if fn is load_depth else self._colors)[i] = pool.submit(fn, scan, i)
        self._all = [f for pair in zip(self._colors, self._depths) for f in pair]  # frame order
        for f in self._all:
            f.add_done_callback(self._finished)
        pool.shutdown(wait=False)

    def _finished(self, _future: Any) -> None:
        self._done_s = max(self._done_s, time.perf_counter() - self._t0)
        if all(f.done() for f in self._all):
            self.elapsed_s = self._done_s

    def lazy(self) -> tuple[LazyFrames, LazyFrames]:
        """Colours and depths as sequences that wait only for the frame asked for.

        A stage that walks the frames in order (odometry) starts on frame 0 while the
        rest still decode on the other core.
        """
        return LazyFrames(self._colors), LazyFrames(self._depths)

    def depths(self) -> list[np.ndarray]:
        """Depths (H, W) uint16 of every frame, in order; colours may still be decoding.

        Raises
        ------
        ScanFormatError
            The first depth image (in frame order) that failed to decode.
        """
        return self._wait(self._depths)

    def result(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Colours (H, W, 3) uint8 and depths (H, W) uint16 of every frame, in order.

        Raises
        ------
        ScanFormatError
            The first image (in frame order, colour before depth) that failed to decode;
            the other decodes are cancelled.
        """
        images = self._wait(self._all)
        if self.elapsed_s is None:
            self.elapsed_s = time.perf_counter() - self._t0
        return images[0::2], images[1::2]

    def _wait(self, futures: list[Any]) -> list[np.ndarray]:
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in self._all:
                f.cancel()
            raise


class LazyFrames(Sequence):
    """A read-only sequence of decoded images that blocks only on the item asked for."""

    def __init__(self, futures: list):
        self._futures = futures

    def __len__(self) -> int:
        return len(self._futures)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        return self._futures[i].result()
