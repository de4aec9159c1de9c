"""The camera poses a run used: ``poses.json`` and ``poses.tum`` in the run folder.

``poses.json`` (contracts section 3; the format is ours, documented in docs/formats.md)::

    {"format": "cadless-poses", "version": 1, "frame": "base",
     "source": "auto", "used": "hybrid",
     "frames": [{"index": 0, "time_s": 0.0, "cam2base": [[4x4]], "source": "hybrid", ...}],
     "skipped": [5, 6]}

``index`` is the frame's index in the scan; ``cam2base`` maps the camera optical frame to
the robot base (metres); extra per-frame fields carry the source's quality figures
(odometry: ``fitness``, ``residual``, ``target``, ``keyframe``; hybrid: the robot-pose
correction). ``poses.tum`` has the same poses, one line per fused frame, in the TUM RGB-D
trajectory format ``time_s tx ty tz qx qy qz qw`` (Hamilton quaternion, base frame).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_transform, make_transform, matrix_to_quaternion, quaternion_to_matrix
from cadless.jsonio import read_json

POSES_FORMAT = "cadless-poses"


def poses_document(cam2base: np.ndarray, frames: tuple[int, ...], times_s: list[float | None], source: str,
                   used: str, per_frame: list[dict[str, Any]] | None = None,
                   n_scan_frames: int | None = None) -> dict[str, Any]:
    """The ``poses.json`` document (JSON-ready).

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
        Poses of the fused frames.
    frames : tuple of N int
        Their indices in the scan.
    times_s : list of float or None
        Capture time of every scan frame (None where the scan has none).
    source, used : str
        The ``--poses`` asked for and the source that produced the poses (``auto`` uses
        ``hybrid`` or ``robot``).
    per_frame : list of N dict, optional
        Extra fields for each fused frame.
    n_scan_frames : int, optional
        Frames in the scan; those not in ``frames`` are listed as ``skipped``.
    """
    rows = []
    for k, (i, c) in enumerate(zip(frames, cam2base)):
        t = times_s[i] if i < len(times_s) else None
        row = {"index": int(i), "time_s": None if t is None else float(t),
               "cam2base": [[float(x) for x in r] for r in c], "source": used}
        if per_frame is not None:
            row.update(per_frame[k])
        rows.append(row)
    kept = set(int(i) for i in frames)
    n = n_scan_frames if n_scan_frames is not None else (max(kept) + 1 if kept else 0)
    return {"format": POSES_FORMAT, "version": 1, "frame": "base", "source": source, "used": used,
            "frames": rows, "skipped": [i for i in range(n) if i not in kept]}


def tum_lines(doc: dict[str, Any]) -> str:
    """``poses.tum`` text: ``time_s tx ty tz qx qy qz qw`` per frame (frame index as time
    when the scan has no timestamps)."""
    out = ["# cadless camera poses (cam2base, robot base frame, metres): time_s tx ty tz qx qy qz qw"]
    for row in doc["frames"]:
        m = np.asarray(row["cam2base"])
        t = row["time_s"] if row["time_s"] is not None else float(row["index"])
        q = matrix_to_quaternion(m[:3, :3])
        out.append(" ".join(f"{v:.9f}" for v in (t, *m[:3, 3], *q)))
    return "\n".join(out) + "\n"


def write_poses(folder: str | os.PathLike, doc: dict[str, Any]) -> list[Path]:
    """Write ``poses.json`` and ``poses.tum`` into ``folder``; returns their paths."""
    folder = Path(folder)
    (folder / "poses.json").write_text(json.dumps(doc, indent=None, separators=(",", ":")).replace(
        '{"index"', '\n {"index"') + "\n")
    (folder / "poses.tum").write_text(tum_lines(doc))
    return [folder / "poses.json", folder / "poses.tum"]


def read_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read ``poses.json``: (frame indices (N,) int, cam2base (N, 4, 4) float64).

    Raises
    ------
    InputError
        Naming the file and the field that is wrong.
    """
    p = Path(path)
    doc = read_json(p, missing="poses file not found")
    if not isinstance(doc, dict) or doc.get("format") != POSES_FORMAT:
        raise InputError(f"{p}: not a cadless poses file (format {POSES_FORMAT!r} expected)")
    if doc.get("version") != 1:
        raise InputError(f"{p}: unknown version {doc.get('version')!r} (expected 1)")
    rows = doc.get("frames")
    if not isinstance(rows, list):
        raise InputError(f"{p}: frames: expected a list")
    idx, mats = [], []
    for k, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("index"), int):
            raise InputError(f"{p}: frames[{k}].index: expected an integer")
        idx.append(row["index"])
        mats.append(check_transform(row.get("cam2base"), f"{p} frames[{k}].cam2base"))
    return np.array(idx, dtype=np.int64), np.array(mats).reshape(-1, 4, 4)


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file: (times (N,), poses (N, 4, 4)); ``#`` lines are comments."""
    p = Path(path)
    times, mats = [], []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        v = line.split()
        if len(v) != 8:
            raise InputError(f"{p}:{n}: expected 8 numbers (time tx ty tz qx qy qz qw), got {len(v)}")
        try:
            f = [float(x) for x in v]
        except ValueError:
            raise InputError(f"{p}:{n}: not numbers") from None
        times.append(f[0])
        mats.append(make_transform(quaternion_to_matrix(f[4:]), f[1:4]))
    return np.array(times), np.array(mats).reshape(-1, 4, 4)
