"""The gap analysis as a stage of ``cadless run`` and ``cadless plan`` (issue 15).

:func:`gap_stage` runs :func:`cadless.gaps.analyse.analyse_gaps` on a run's fused frames
(the job's work area first); :func:`gap_warnings` turns holes in the work area into
warnings; :func:`replan_gaps` checks a new job's area against the analysis stored in the
run folder (``gaps-state.npz``, no images); :func:`scan_context` is what ``cadless
rescan`` needs of the scan, stored in ``gaps.json``. The run configuration is passed in
(its ``gaps``, ``fusion``, ``job`` and ``seed``), never imported.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cadless import o3d_adapter
from cadless.errors import InputError
from cadless.gaps.analyse import analyse_gaps, assemble_gaps
from cadless.gaps.job_area import job_area
from cadless.gaps.store import read_gap_state
from cadless.jsonio import read_json
from cadless.scan.merge import frame_groups
from cadless.scan.sensor_range import sensor_range_m

log = logging.getLogger(__name__)


def fused_groups(groups: Sequence[int] | None, frames_used: Sequence[int]) -> list[int] | None:
    """Frames per merged scan among the frames actually fused (the pose source may skip some)."""
    if groups is None:
        return None
    bounds = np.cumsum([0, *groups])
    used = np.asarray(frames_used)
    return [int(((used >= bounds[k]) & (used < bounds[k + 1])).sum()) for k in range(len(groups))]


def scan_context(scan: Any, cam2base: np.ndarray) -> dict[str, Any]:
    """What ``cadless rescan`` needs of the scan, stored in ``gaps.json`` under ``scan``."""
    lo, hi = sensor_range_m(scan.camera, scan.meta)
    last = scan.frames[-1].flange2base
    return {"root": str(scan.root), "camera": scan.camera.to_json(), "cam2flange": scan.cam2flange.tolist(),
            "robot_model": scan.robot_model, "sensor_range_m": [lo, hi],
            "last_flange2base": None if last is None else np.asarray(last).tolist(),
            "last_cam2base": np.asarray(cam2base[-1]).tolist()}


def gap_stage(workpiece: Any, model: Any, depths: Sequence[np.ndarray], cam2base: np.ndarray, scan: Any,
              volume: Any, table: Any, plan_job: Any, cfg: Any, frames_used: Sequence[int],
              warnings: list[str] | None = None) -> Any:
    """The gap analysis of a run (None when ``gaps.enabled`` is off).

    Parameters
    ----------
    workpiece, model : PointSet, Mesh
    depths, cam2base : the fused frames' depth images and camera poses
    scan : Scan
    volume : AxisBox
        The working volume.
    table : Plane or None
    plan_job : PlanJob
        The job (its work area is checked first).
    cfg : RunConfig
    frames_used : sequence of int
        Scan frame index of each fused frame.
    warnings : list of str, optional
        Gets :func:`gap_warnings` of the result.
    """
    gc = cfg.gaps
    if not gc.enabled:
        return None
    noise = cfg.fusion.noise_m_per_m2
    if noise is not None:  # the run's own depth noise (derived from the scan)
        gc = dataclasses.replace(gc, space=dataclasses.replace(gc.space, noise_m_per_m2=float(noise)))
    job = job_area(workpiece, plan_job)
    analysis = analyse_gaps(workpiece, model, depths, cam2base, scan.camera, table, volume, gc, job,
                            fused_groups(frame_groups(scan), frames_used), rng=cfg.seed)
    if warnings is not None:
        warnings.extend(gap_warnings(analysis))
    return analysis


def gap_warnings(analysis: Any) -> list[str]:
    """One warning per hole in the job's work area (``cadless run`` and ``cadless plan``)."""
    if analysis is None:
        return []
    out = []
    for p in analysis.job_holes():
        out.append(f"the job's work area has a hole the scan did not see: {p.why} ({p.area_m2 * 1e6:.0f} mm^2 "
                   f"around {[round(float(c) * 1e3) for c in p.centre_m]} mm); `cadless rescan` proposes views "
                   "that see it")
    if analysis.job.empty and analysis.job.labels:  # planning says so (it cannot plan an empty area)
        log.info("the job's work area (%s) is not on the reconstruction; its gaps were not checked",
                 ", ".join(analysis.job.labels))
    return out


def replan_gaps(folder: str | os.PathLike, cfg: Any, table: Any) -> Any:
    """The stored gap analysis of a run folder for ``cfg``'s job (``cadless plan``), or None
    when the folder has no usable ``gaps-state.npz`` (nothing is analysed again); ``table``: the
    run's table plane (``metrics.json``) or None."""
    folder = Path(folder)
    if not cfg.gaps.enabled or not (folder / "metrics.json").is_file():
        return None
    try:
        metrics = read_json(folder / "metrics.json")
        if not isinstance(metrics, dict):
            raise InputError(f"{folder / 'metrics.json'}: expected a JSON object")
        workpiece = o3d_adapter.read_points(folder / "workpiece.ply")
        grid, views = read_gap_state(folder, len(workpiece))
    except InputError as exc:
        log.info("plan: the job's work area is not checked for holes (%s)", exc)
        return None
    g = metrics.get("gaps") if isinstance(metrics.get("gaps"), dict) else {}
    return assemble_gaps(grid, workpiece, views, table, cfg.gaps,
                         job_area(workpiece, cfg.job.plan_job()), g.get("groups"), rng=cfg.seed)
