"""The gap analysis in a run folder: ``gaps.json`` for people and tools, ``gaps-state.npz`` for
``cadless rescan`` and ``cadless plan`` (so neither needs the scan's images again).

``gaps-state.npz`` holds the space grid (:class:`~cadless.gaps.space.SpaceGrid`) and, per
workpiece point of ``workpiece.ply`` in its order, which fused frames saw it, its best
incidence and its area. Both files are written into the run's temporary folder with
the rest of the run, and replaced together by ``cadless plan``.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.gaps.analyse import GapAnalysis
from cadless.gaps.observed import SurfaceViews
from cadless.gaps.space import SpaceGrid
from cadless.jsonio import read_json

GAPS_FILE = "gaps.json"
STATE_FILE = "gaps-state.npz"
#: Both files, replaced together.
GAP_FILES = (GAPS_FILE, STATE_FILE)
STATE_FORMAT = "cadless-gaps-state"
STATE_VERSION = 1


def write_gaps(folder: str | os.PathLike, analysis: GapAnalysis | None,
               extra: dict[str, Any] | None = None) -> list[Path]:
    """Write ``gaps.json`` (with ``extra`` top-level fields) and ``gaps-state.npz`` into ``folder``
    (nothing for no analysis: ``gaps.enabled`` off)."""
    if analysis is None:
        return []
    folder = Path(folder)
    (folder / GAPS_FILE).write_text(json_lines({**analysis.to_json(), **(extra or {})}))
    g, v = analysis.grid, analysis.views
    tmp = folder / f".{STATE_FILE}.tmp.npz"
    _savez_fast(tmp, format=np.array(STATE_FORMAT), version=np.array(STATE_VERSION),
                origin_m=g.origin_m, voxel_m=np.array(g.voxel_m), free_views=g.free_views,
                hit_views=g.hit_views, seen_by=np.packbits(v.seen_by, axis=1),
                frames=np.array(v.seen_by.shape[1]), best_incidence_rad=v.best_incidence_rad.astype(np.float32),
                area_m2=v.area_m2.astype(np.float32))
    os.replace(tmp, folder / STATE_FILE)
    return [folder / GAPS_FILE, folder / STATE_FILE]


def json_lines(doc: dict[str, Any]) -> str:
    """``doc`` as JSON with one top-level field per line and one element per line of a list
    of objects (the patches): readable, and written by the json module's C encoder (an
    ``indent`` makes it use its pure-Python one: 0.07 s instead of 0.02 s for the APC scene's
    776 patches; the same document when read back)."""
    fields = []
    for k, v in doc.items():
        if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            fields.append(f"{json.dumps(k)}: [\n  " + ",\n  ".join(json.dumps(e) for e in v) + "\n ]")
        else:
            fields.append(f"{json.dumps(k)}: {json.dumps(v)}")
    return "{\n " + ",\n ".join(fields) + "\n}\n"


def _savez_fast(path: Path, **arrays: np.ndarray) -> None:
    """``numpy.savez_compressed`` at zlib level 1 (numpy's is level 6): the same ``.npz`` for
    ``numpy.load``, in 0.04 s instead of 0.10 s for the APC scene's 2.1 M-voxel grids, 8 % larger."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True, compresslevel=1) as zf:
        for name, a in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)


def read_gap_state(folder: str | os.PathLike, points: int) -> tuple[SpaceGrid, SurfaceViews]:
    """The grid and the workpiece's views from ``gaps-state.npz``.

    Raises
    ------
    InputError
        Missing, damaged or another version, or made for another ``workpiece.ply``
        (``points`` differs).
    """
    path = Path(folder) / STATE_FILE
    if not path.is_file():
        raise InputError(f"{path}: missing (written by `cadless run` with gaps.enabled)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != STATE_FORMAT or int(z["version"]) != STATE_VERSION:
                raise InputError(f"{path}: not a {STATE_FORMAT} v{STATE_VERSION} file")
            grid = SpaceGrid(np.asarray(z["origin_m"], np.float64).reshape(3), float(z["voxel_m"]),
                             np.asarray(z["free_views"], np.uint8), np.asarray(z["hit_views"], np.uint8))
            frames = int(z["frames"])
            seen = np.unpackbits(np.asarray(z["seen_by"], np.uint8), axis=1, count=frames).astype(bool)
            views = SurfaceViews(seen, np.asarray(z["best_incidence_rad"], np.float64),
                                 np.asarray(z["area_m2"], np.float64))
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: cannot read ({' '.join(str(exc).split())})") from None
    if grid.free_views.ndim != 3 or grid.free_views.shape != grid.hit_views.shape:
        raise InputError(f"{path}: inconsistent space grid arrays")
    if len(views.area_m2) != points or views.seen_by.shape[0] != points:
        raise InputError(f"{path}: made for a workpiece of {len(views.area_m2)} points, workpiece.ply has {points} "
                         "(run `cadless run` again)")
    return grid, views


def read_gaps_json(folder: str | os.PathLike) -> dict[str, Any]:
    """``gaps.json`` of a run folder, checked for its format."""
    path = Path(folder) / GAPS_FILE
    doc = read_json(path, "missing (written by `cadless run`)")
    if not isinstance(doc, dict) or doc.get("format") != "cadless-gaps":
        raise InputError(f"{path}: not a cadless-gaps file")
    return doc
