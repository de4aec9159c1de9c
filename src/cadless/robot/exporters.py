"""Exporters: a trajectory -> a file. :data:`EXPORTERS` is the registry (file name -> function).

* ``trajectory.json``: contracts section 2 (plus ``kind`` per waypoint and a ``segments``
  summary, which the contract allows);
* ``program.script``: URScript for a UR e-Series with force mode (:mod:`cadless.robot.urscript`);
* ``trajectory.csv``: one row per waypoint, SI units, for spreadsheets and other robots.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cadless import __version__
from cadless.errors import InputError
from cadless.jsonio import read_json
from cadless.safeio import short
from cadless.geometry import check_transform, rotvec_to_matrix
from cadless.robot.frames import continuous_rotvecs
from cadless.robot.safety import SafetyLimitError, SafetyLimits, check_trajectory
from cadless.robot.urscript_lint import lint_program
from cadless.robot.urscript import URScriptConfig, trajectory_to_urscript
from cadless.toolpath.types import KIND_NAMES, ToolPath, Trajectory

TRAJECTORY_FORMAT = "cadless-trajectory"
TRAJECTORY_VERSION = 1


@dataclass(frozen=True, eq=False)
class ExportContext:
    """What exporters may need besides the trajectory."""

    limits: SafetyLimits = field(default_factory=SafetyLimits)
    urscript: URScriptConfig = field(default_factory=URScriptConfig)


class Exporter(Protocol):
    def __call__(self, traj: Trajectory, ctx: ExportContext) -> str: ...


def _r(x: float, nd: int = 9) -> float:
    v = round(float(x), nd)
    return 0.0 if v == 0 else v


def trajectory_to_json(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """``trajectory.json`` text (contracts section 2)."""
    w = traj.stacked()
    rvs = continuous_rotvecs(w["rotations"])
    wps = []
    for i in range(len(w["positions_m"])):
        wps.append({"position_m": [_r(v) for v in w["positions_m"][i]],
                    "rotvec_rad": [_r(v) for v in rvs[i]],
                    "speed_m_s": _r(w["speed_m_s"][i]), "force_n": _r(w["force_n"][i], 6),
                    "segment": int(w["segment"][i]), "kind": KIND_NAMES[int(w["kind"][i])]})
    doc = {"format": TRAJECTORY_FORMAT, "version": TRAJECTORY_VERSION, "frame": "base",
           "tcp2flange": [[_r(v) for v in row] for row in traj.tcp2flange],
           "payload_kg": _r(traj.payload_kg), "cog_m": [_r(v) for v in traj.cog_m],
           "generator": f"cadless {__version__}",
           "segments": [{"segment": i, "label": s.label, "waypoints": len(s),
                         "contact_waypoints": int(s.contact.sum()), "length_m": _r(s.length_m(), 6)}
                        for i, s in enumerate(traj.segments)],
           }
    # One waypoint per line: readable and diffable, and written by json's C encoder (an
    # indented dump goes through the pure-Python one, ~4x slower on a few hundred points).
    head = json.dumps(doc, indent=1)[:-2]   # without the closing "\n}"
    body = ",\n".join("  " + json.dumps(w) for w in wps)
    return head + ',\n "waypoints": [' + (f"\n{body}\n ]" if wps else "]") + "\n}\n"


def trajectory_to_csv(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """CSV: segment, kind, x_m, y_m, z_m, rx_rad, ry_rad, rz_rad, speed_m_s, force_n."""
    w = traj.stacked()
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["segment", "kind", "x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad", "speed_m_s", "force_n"])
    rvs = continuous_rotvecs(w["rotations"])
    for i in range(len(w["positions_m"])):
        rv = rvs[i]
        wr.writerow([int(w["segment"][i]), KIND_NAMES[int(w["kind"][i])],
                     *(f"{_r(v):.9g}" for v in w["positions_m"][i]), *(f"{_r(v):.9g}" for v in rv),
                     f"{_r(w['speed_m_s'][i]):.9g}", f"{_r(w['force_n'][i]):.6g}"])
    return buf.getvalue()


def trajectory_to_script(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """``program.script`` text, linted against the limits before anything is written.

    Raises
    ------
    SafetyLimitError
        ``program.script refused by the URScript lint: line N: ...`` (at most 5 issues
        named, with the count).
    """
    ctx = ctx or ExportContext()
    text = trajectory_to_urscript(traj, ctx.limits, ctx.urscript)
    issues = lint_program(text, ctx.limits)
    if issues:
        more = f" (and {len(issues) - 5} more)" if len(issues) > 5 else ""
        raise SafetyLimitError("program.script refused by the URScript lint: "
                               + "; ".join(str(i) for i in issues[:5]) + more)
    return text


#: Output file name -> exporter. A new robot or format is one new entry.
EXPORTERS: dict[str, Exporter] = {
    "trajectory.json": trajectory_to_json,
    "program.script": trajectory_to_script,
    "trajectory.csv": trajectory_to_csv,
}
#: What ``cadless run`` and ``cadless plan`` write into the run folder.
RUN_EXPORTS = ("trajectory.json", "program.script")
#: ``cadless export --format`` -> the exporter (file name) that writes it.
EXPORT_FORMATS = {"csv": "trajectory.csv", "urscript": "program.script", "json": "trajectory.json"}


def export(traj: Trajectory, folder: str | os.PathLike, names: tuple[str, ...] = RUN_EXPORTS,
           ctx: ExportContext | None = None) -> list[Path]:
    """Write the named exports into ``folder``; returns the paths written.

    The trajectory is checked against ``ctx.limits`` first (:func:`check_trajectory`) and
    every text is produced (the program linted) before the first file is written, so a
    refusal writes nothing.

    Raises
    ------
    SafetyLimitError
        The trajectory or the program breaks the limits.
    """
    ctx = ctx or ExportContext()
    check_trajectory(traj, ctx.limits)
    texts = []
    for name in names:
        if name not in EXPORTERS:
            raise InputError(f"exporter {name!r}: expected one of {', '.join(EXPORTERS)}")
        texts.append((Path(folder) / name, EXPORTERS[name](traj, ctx)))
    for p, text in texts:
        p.write_text(text)
    return [p for p, _ in texts]


#: Most waypoints a trajectory file may hold (a program of a few MB).
MAX_READ_WAYPOINTS = 1_000_000


def export_run(out: str | os.PathLike, fmt: str, to: str | os.PathLike | None = None) -> Path | None:
    """``cadless export OUT --format F [--to FILE]``: a run's trajectory in another format.

    Reads ``OUT/trajectory.json`` (and the safety limits of the job in ``OUT/config.yaml``
    for URScript) and writes ``to``: by default ``OUT/trajectory.csv`` or
    ``OUT/program.script``, and stdout for json; ``-`` is stdout.

    Returns
    -------
    Path or None
        The file written (None for stdout).

    Raises
    ------
    InputError
        An unknown format, or no readable ``trajectory.json``.
    """
    import sys

    if fmt not in EXPORT_FORMATS:
        raise InputError(f"--format: expected one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    folder = Path(out)
    traj = read_trajectory(folder / "trajectory.json")
    ctx = ExportContext()
    if (folder / "config.yaml").is_file():
        from cadless.config import load_run_config  # deferred: the config pulls in every stage's options

        ctx = ExportContext(limits=load_run_config(folder / "config.yaml").job.plan_job().limits)
    # json: the run's own file, byte for byte (it already is the contract's format)
    text = (folder / "trajectory.json").read_text() if fmt == "json" else EXPORTERS[EXPORT_FORMATS[fmt]](traj, ctx)
    if to is None and fmt == "json" or to == "-":
        sys.stdout.write(text)
        return None
    target = Path(to) if to is not None else folder / EXPORT_FORMATS[fmt]
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, target)
    return target


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """Read a ``trajectory.json`` back (one :class:`ToolPath` per segment).

    Raises
    ------
    InputError
        Naming the file and the field (and the waypoint) of anything malformed.
    """
    p = Path(path)
    doc = read_json(p, "trajectory file not found")
    if not isinstance(doc, dict):
        raise InputError(f"{p}: expected a JSON object")
    if doc.get("format") != TRAJECTORY_FORMAT or doc.get("version") != TRAJECTORY_VERSION:
        raise InputError(f"{p}: expected format {TRAJECTORY_FORMAT!r} version {TRAJECTORY_VERSION}")
    if doc.get("frame") != "base":
        raise InputError(f"{p} frame: expected 'base', got {short(doc.get('frame'))}")
    tcp2flange = check_transform(doc.get("tcp2flange"), f"{p} tcp2flange")
    waypoints = doc.get("waypoints", [])
    if not isinstance(waypoints, list) or len(waypoints) > MAX_READ_WAYPOINTS:
        raise InputError(f"{p} waypoints: expected a list of at most {MAX_READ_WAYPOINTS} waypoints")
    segs: dict[int, list[tuple[Any, ...]]] = {}
    for i, w in enumerate(waypoints):
        seg, row = _waypoint(w, f"{p} waypoints[{i}]")
        segs.setdefault(seg, []).append(row)
    # cadless's own "segments" summary names each pass (other writers may omit it)
    summary = doc.get("segments") if isinstance(doc.get("segments"), list) else []
    labels = {s.get("segment"): s["label"][:80] for s in summary if isinstance(s, dict) and isinstance(s.get("label"), str)}
    paths = []
    for k in sorted(segs):
        pos, rv, speed, force, kind = (np.array(col) for col in zip(*segs[k]))
        rot = np.array([rotvec_to_matrix(r) for r in rv]).reshape(-1, 3, 3)
        paths.append(ToolPath(pos.reshape(-1, 3), -rot[:, :, 2], speed, force, kind.astype(np.int8), rot,
                              labels.get(k, "")))
    payload = doc.get("payload_kg", 0.0)
    if isinstance(payload, bool) or not isinstance(payload, (int, float)) or not 0 <= payload < 1e3:
        raise InputError(f"{p} payload_kg: expected a number >= 0, got {short(payload)}")
    cog = _numbers(doc.get("cog_m", [0.0, 0.0, 0.0]), 3, f"{p} cog_m")
    return Trajectory(tuple(paths), tcp2flange, float(payload), np.asarray(cog))


def _numbers(v: Any, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v):
        raise InputError(f"{where}: expected {n} finite numbers, got {short(v)}")
    return [float(x) for x in v]


def _waypoint(w: Any, where: str) -> tuple[int, tuple[Any, ...]]:
    """(segment, (position, rotvec, speed, force, kind)) of one waypoint object."""
    names = {v: k for k, v in KIND_NAMES.items()}
    if not isinstance(w, dict):
        raise InputError(f"{where}: expected an object, got {short(w)}")
    seg = w.get("segment")
    if isinstance(seg, bool) or not isinstance(seg, int) or not 0 <= seg < MAX_READ_WAYPOINTS:
        raise InputError(f"{where}.segment: expected an integer >= 0, got {short(seg)}")
    pos = _numbers(w.get("position_m"), 3, f"{where}.position_m")
    rv = _numbers(w.get("rotvec_rad"), 3, f"{where}.rotvec_rad")
    speed, force = (_numbers([w.get(k)], 1, f"{where}.{k}")[0] for k in ("speed_m_s", "force_n"))
    if speed < 0 or force < 0:
        raise InputError(f"{where}: speed_m_s and force_n must be >= 0, got {speed:g}, {force:g}")
    kind = w.get("kind")
    if kind is None:
        kind_id = 0 if force > 0 else 1
    elif isinstance(kind, str) and kind in names:
        kind_id = names[kind]
    else:
        raise InputError(f"{where}.kind: expected one of {', '.join(names)}, got {short(kind)}")
    return seg, (pos, rv, speed, force, kind_id)
