"""Dataset readers: ``cadless import SRC OUT_SCAN --format NAME`` converts to a scan folder.

Each format is one module with one reader function ``(src, cfg) -> Dataset``, registered
in :data:`READERS` (:func:`register_reader`); a new format is one new file plus one
registration line (``cadless import --format`` takes its choices from the registry). Datasets give camera-to-world poses and
no robot: they become ``flange2base`` with an identity ``cam2flange``, ``scan.json`` has
no ``robot`` entry, and ``scan.json`` ``source`` records where the data came from and
that the poses are the dataset's camera poses (``"robot": null``).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from cadless.errors import InputError, ScanFormatError
from cadless.progress import progress
from cadless.scan.folder import ScanWriter
from cadless.scan.depth_scale import check_depth_scale
from cadless.scan.importers._common import Dataset, DatasetFrame, ImportConfig, Reader
from cadless.scan.importers.apc2016 import read_apc2016
from cadless.scan.importers.bag import read_bag
from cadless.scan.importers.open3d_layout import read_open3d
from cadless.scan.importers.threedmatch import read_3dmatch
from cadless.scan.importers.tum import read_tum

log = logging.getLogger(__name__)

READERS: dict[str, Reader] = {
    "3dmatch": read_3dmatch,
    "apc2016": read_apc2016,
    "open3d": read_open3d,
    "bag": read_bag,
    "tum": read_tum,
}

__all__ = ["READERS", "Dataset", "DatasetFrame", "ImportConfig", "import_dataset", "read_dataset", "register_reader"]


def register_reader(name: str, reader: Reader) -> None:
    """Register dataset format ``name`` (``cadless import --format NAME``)."""
    READERS[name] = reader


def read_dataset(src: str | os.PathLike, fmt: str, cfg: ImportConfig = ImportConfig()) -> Dataset:
    """Read ``src`` with the reader registered as ``fmt`` (no images decoded yet)."""
    if fmt not in READERS:
        raise InputError(f"--format: expected one of {', '.join(READERS)}, got {fmt!r}")
    src_p = Path(src)
    if not src_p.exists():
        raise ScanFormatError(f"{src_p}: does not exist")
    return READERS[fmt](src_p, cfg.check())


def _check_scale(depth: np.ndarray, ds: Dataset, where: str) -> bool:
    """:func:`check_depth_scale`, naming the depth encoding too when one was chosen (True: checked)."""
    try:
        return check_depth_scale(depth, ds.camera.depth_scale, where) is not None
    except InputError as exc:
        enc = ds.meta.get("depth_encoding")
        if enc is None:
            raise
        raise InputError(f"{exc}; or the depth encoding is wrong (read as {enc}: "
                         f"{ds.meta.get('depth_encoding_reason', '')}; --depth-encoding)") from None


def import_dataset(src: str | os.PathLike, out: str | os.PathLike, fmt: str,
                   cfg: ImportConfig = ImportConfig()) -> Path:
    """Convert a dataset to a scan folder (contracts section 1), written atomically.

    Parameters
    ----------
    src : path
        The dataset folder (or ``.bag`` file).
    out : path
        The scan folder to write.
    fmt : str
        A key of :data:`READERS`.
    cfg : ImportConfig

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ScanFormatError
        One line naming the file: a missing or truncated file, a missing pose, colour and
        depth of different sizes, a bag without depth.
    InputError
        A median depth outside 0.1-10 m at the depth scale (a wrong scale), naming the
        likely ``--depth-scale``.
    """
    ds = read_dataset(src, fmt, cfg)
    if not ds.frames:
        raise ScanFormatError(f"{src}: no frames to import")
    if ds.frames[0].cam2world is None:
        raise ScanFormatError(f"{src}: frame {ds.frames[0].name} has no camera pose; the first frame "
                              "must have one (it anchors the scan)")
    missing = [f.name for f in ds.frames if f.cam2world is None]
    if missing:
        log.warning("%s: %d frames have no camera pose (imported without one; only odometry can place "
                    "them): %s", src, len(missing), ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
    checked = False
    with ScanWriter(out, ds.camera, np.eye(4), robot_model=None) as w:
        for f in progress(ds.frames, "import", len(ds.frames)):
            color, depth = f.load()
            if not checked:  # the first frame with depth: is the depth scale plausible?
                checked = _check_scale(depth, ds, f"{src} {f.name}")
            w.add_frame(color, depth, time_s=f.time_s, flange2base=f.cam2world, source_name=f.name)
        w.meta["source"] = {"dataset": None, "sensor": None, "scene_kind": None, **ds.meta, "format": fmt,
                            "path": str(Path(src).absolute()), "robot": None,
                            "poses": "camera-to-world from the dataset, stored as flange2base with an "
                                     "identity cam2flange (no robot known)"}
        for name, text in ds.extra_files.items():
            (w.path / name).write_text(text)
    log.info("imported %d frames from %s (%s) into %s", len(ds.frames), src, fmt, out)
    return Path(out)
