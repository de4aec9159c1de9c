"""``cadless export``: a finished run's trajectory in another format.

An application-level step (beside :mod:`cadless.pipeline`): it reads a run folder,
including the job's safety limits in its ``config.yaml``, so it may import the run
configuration, which :mod:`cadless.robot` may not (docs/architecture.md).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from cadless.config import load_run_config
from cadless.errors import InputError
from cadless.outdir import write_atomic
from cadless.robot.exporters import EXPORT_FORMATS, EXPORTERS, ExportContext
from cadless.trajectory import read_trajectory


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
    if fmt not in EXPORT_FORMATS:
        raise InputError(f"--format: expected one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    folder = Path(out)
    traj = read_trajectory(folder / "trajectory.json")
    ctx = ExportContext()
    if (folder / "config.yaml").is_file():
        ctx = ExportContext(limits=load_run_config(folder / "config.yaml").job.plan_job().limits)
    # json: the run's own file, byte for byte (it already is the contract's format)
    text = (folder / "trajectory.json").read_text() if fmt == "json" else EXPORTERS[EXPORT_FORMATS[fmt]](traj, ctx)
    if to is None and fmt == "json" or to == "-":
        sys.stdout.write(text)
        return None
    target = Path(to) if to is not None else folder / EXPORT_FORMATS[fmt]
    return write_atomic(target, text)
