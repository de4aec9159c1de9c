"""Exporters: a trajectory -> a file. :data:`EXPORTERS` is the registry (file name -> function).

* ``trajectory.json``: contracts section 2 (:func:`cadless.trajectory.trajectory_to_json`;
  read it back with :func:`cadless.trajectory.read_trajectory`);
* ``program.script``: URScript for a UR e-Series with force mode (:mod:`cadless.robot.urscript`);
* ``trajectory.csv``: one row per waypoint, SI units, for spreadsheets and other robots;
* ``program-dryrun.script``: the dry run (:mod:`cadless.robot.dryrun`), written only from a
  collision-checked :class:`~cadless.robot.dryrun.DryRun` (``ExportContext.dryrun``).
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from cadless.errors import InputError
from cadless.geometry import continuous_rotvecs
from cadless.robot.dryrun import DRYRUN_FILE, DryRun
from cadless.robot.safety import SafetyLimitError, SafetyLimits, check_trajectory
from cadless.robot.urscript import URScriptConfig, trajectory_to_dryrun_urscript, trajectory_to_urscript
from cadless.robot.urscript_lint import lint_program
from cadless.trajectory import KIND_NAMES, Trajectory, rounded, trajectory_to_json


@dataclass(frozen=True, eq=False)
class ExportContext:
    """What exporters may need besides the trajectory.

    Attributes
    ----------
    limits : SafetyLimits
    urscript : URScriptConfig
    dryrun : DryRun or None
        The checked dry run of the trajectory (``program-dryrun.script``).
    """

    limits: SafetyLimits = field(default_factory=SafetyLimits)
    urscript: URScriptConfig = field(default_factory=URScriptConfig)
    dryrun: DryRun | None = None


class Exporter(Protocol):
    def __call__(self, traj: Trajectory, ctx: ExportContext) -> str: ...


def _json(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """``trajectory.json`` text (:func:`cadless.trajectory.trajectory_to_json`)."""
    return trajectory_to_json(traj)


def trajectory_to_csv(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """CSV: segment, kind, x_m, y_m, z_m, rx_rad, ry_rad, rz_rad, speed_m_s, force_n."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["segment", "kind", "x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad", "speed_m_s", "force_n"])
    rvs = continuous_rotvecs(traj.rotations)
    for i in range(len(traj)):
        wr.writerow([int(traj.segment[i]), KIND_NAMES[int(traj.kind[i])],
                     *(f"{rounded(v):.9g}" for v in traj.positions_m[i]), *(f"{rounded(v):.9g}" for v in rvs[i]),
                     f"{rounded(traj.speed_m_s[i]):.9g}", f"{rounded(traj.force_n[i]):.6g}"])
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
    return _linted("program.script", trajectory_to_urscript(traj, ctx.limits, ctx.urscript), ctx.limits)


def _linted(name: str, text: str, limits: SafetyLimits) -> str:
    """``text`` if the URScript lint finds nothing against ``limits``; else SafetyLimitError."""
    issues = lint_program(text, limits)
    if issues:
        more = f" (and {len(issues) - 5} more)" if len(issues) > 5 else ""
        raise SafetyLimitError(f"{name} refused by the URScript lint: " + "; ".join(str(i) for i in issues[:5]) + more)
    return text


def dryrun_to_script(traj: Trajectory, ctx: ExportContext | None = None) -> str:
    """``program-dryrun.script`` text of the checked dry run in ``ctx.dryrun``, linted.

    ``traj`` is the program's trajectory; the dry run's own waypoints come from
    ``ctx.dryrun`` (:func:`cadless.robot.dryrun.plan_dryrun`), which measured them.

    Raises
    ------
    SafetyLimitError
        No checked dry run (or one that failed its check), or a lint issue.
    """
    ctx = ctx or ExportContext()
    dry = ctx.dryrun
    if dry is None or dry.trajectory is None:
        why = "it was not collision-checked" if dry is None else dry.problem
        raise SafetyLimitError(f"{DRYRUN_FILE} not written: {why}")
    c = dry.cfg
    expected = traj.positions_m - c.dryrun_offset_m * traj.tool_z
    if len(dry.trajectory) != len(traj) or not np.allclose(dry.trajectory.positions_m, expected, atol=1e-9):
        raise SafetyLimitError(f"{DRYRUN_FILE} not written: the checked dry run is not this trajectory's")
    note = (f"program.script's path {1e3 * c.dryrun_offset_m:g} mm away from the surface along tool z, "
            f"{100 * c.dryrun_speed_factor:g} % speed, at most {1e3 * c.dryrun_max_speed_m_s:g} mm/s; "
            f"collision-checked (closest: {1e3 * (dry.min_clearance_m or 0):.1f} mm)")
    text = trajectory_to_dryrun_urscript(dry.trajectory, ctx.urscript, c.dryrun_speed_factor, note)
    return _linted(DRYRUN_FILE, text, ctx.limits)


#: Output file name -> exporter. A new robot or format is one new entry.
EXPORTERS: dict[str, Exporter] = {
    "trajectory.json": _json,
    "program.script": trajectory_to_script,
    "trajectory.csv": trajectory_to_csv,
    DRYRUN_FILE: dryrun_to_script,
}
#: What ``cadless run`` and ``cadless plan`` write into the run folder.
RUN_EXPORTS = ("trajectory.json", "program.script")
#: ``cadless export --format`` -> the exporter (file name) that writes it.
EXPORT_FORMATS = {"csv": "trajectory.csv", "urscript": "program.script", "json": "trajectory.json"}


def register_exporter(name: str, exporter: Exporter, fmt: str | None = None) -> None:
    """Register an exporter writing file ``name``; ``fmt``: its ``cadless export --format`` name."""
    EXPORTERS[name] = exporter
    if fmt is not None:
        EXPORT_FORMATS[fmt] = name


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
