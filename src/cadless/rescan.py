"""``cadless rescan``: the gap analysis of a finished run read back, and the views that see its gaps.

``cadless run`` analyses what the scan missed (:func:`gap_stage`) and writes
``gaps.json`` / ``gaps-state.npz``; a hole in the job's work area becomes a warning.
``cadless rescan OUT`` reads them back (no images needed; a run without them is analysed
again from its scan folder), proposes up to K views (:mod:`cadless.gaps.nbv`) and writes
a scan plan (contracts section 6), ``OUT/rescan-plan.json`` by default.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless import o3d_adapter
from cadless.config import load_run_config
from cadless.errors import InputError, StageError, UnreachableError
from cadless.gaps.analyse import assemble_gaps
from cadless.gaps.job_area import job_area
from cadless.gaps.nbv import ViewPlanConfig, propose_views, scene_obstacles
from cadless.gaps.stage import gap_stage, scan_context
from cadless.gaps.store import read_gap_state, read_gaps_json
from cadless.geometry import AxisBox
from cadless.jsonio import read_json
from cadless.pipeline import _table_from_metrics
from cadless.robot.clearance import ClearanceSpheres
from cadless.scan.folder import CameraIntrinsics, load_depth, read_scan
from cadless.scan.plan import write_scan_plan
from cadless.scan.scanpath import plan_robot_poses

log = logging.getLogger(__name__)

PLAN_FILE = "rescan-plan.json"


@dataclass(frozen=True, eq=False)
class RunGaps:
    """A run's gap analysis read back, with what view planning needs of its scan."""

    analysis: Any
    camera: Any
    cam2flange: np.ndarray
    range_m: tuple[float, float]
    last_flange2base: np.ndarray | None
    model_points_m: np.ndarray | None
    scan_root: Path | None


def load_run_gaps(out: str | os.PathLike, job: Any = None) -> RunGaps:
    """The gap analysis of a finished run folder, for ``job`` (default: the run's own job).

    Raises
    ------
    InputError
        Not a finished run folder, or its gap files are damaged and its scan folder is gone.
    """

    folder = Path(out)
    for name in ("workpiece.ply", "config.yaml", "metrics.json", "poses.json"):
        if not (folder / name).is_file():
            raise InputError(f"{folder}: not a finished run folder ({name} missing); run `cadless run` first")
    cfg = load_run_config(folder / "config.yaml")
    if job is not None:
        cfg = dataclasses.replace(cfg, job=job)
    metrics = read_json(folder / "metrics.json")
    workpiece = o3d_adapter.read_points(folder / "workpiece.ply")
    table = _table(metrics, folder)
    try:
        doc = read_gaps_json(folder)
        grid, views = read_gap_state(folder, len(workpiece))
        ctx = doc.get("scan") or {}
        camera = CameraIntrinsics.from_json(ctx.get("camera"), f"{folder / 'gaps.json'} scan.camera")
    except InputError as exc:
        log.info("%s; analysing the gaps again from the scan folder", exc)
        return _reanalyse(folder, cfg, metrics, workpiece, table)
    groups = (metrics.get("gaps") or {}).get("groups") if isinstance(metrics.get("gaps"), dict) else None
    analysis = assemble_gaps(grid, workpiece, views, table, cfg.gaps, job_area(workpiece, cfg.job.plan_job()),
                             groups, rng=cfg.seed)
    model = o3d_adapter.read_mesh(folder / "model.ply").vertices_m if (folder / "model.ply").is_file() else None
    last = ctx.get("last_flange2base")
    return RunGaps(analysis, camera, np.asarray(ctx.get("cam2flange", np.eye(4).tolist()), dtype=np.float64),
                   tuple(float(v) for v in ctx.get("sensor_range_m", (0.45, 3.0))),  # type: ignore[arg-type]
                   None if last is None else np.asarray(last, dtype=np.float64), model,
                   Path(ctx["root"]) if ctx.get("root") else None)


def _table(metrics: dict[str, Any], folder: Path) -> Any:

    return _table_from_metrics(metrics, folder)


def _reanalyse(folder: Path, cfg: Any, metrics: dict[str, Any], workpiece: Any, table: Any) -> RunGaps:
    """The gaps analysed again from the run's scan folder and poses (a run without gap files)."""

    scan_path = metrics.get("scan")
    if not isinstance(scan_path, str) or not Path(scan_path).is_dir():
        raise InputError(f"{folder}: no usable gaps-state.npz and its scan folder {scan_path!r} is gone; "
                         "run `cadless run` again")
    scan = read_scan(scan_path)
    poses = read_json(folder / "poses.json")
    frames = [int(f["index"]) for f in poses["frames"]]
    cam2base = np.array([f["cam2base"] for f in poses["frames"]], dtype=np.float64)
    depths = [load_depth(scan, i) for i in frames]
    wa = metrics.get("working_area") or {}
    volume = AxisBox(wa["min_m"], wa["max_m"])
    model = o3d_adapter.read_mesh(folder / "model.ply") if (folder / "model.ply").is_file() else None
    analysis = gap_stage(workpiece, model, depths, cam2base, scan, volume, table, cfg.job.plan_job(),
                         dataclasses.replace(cfg, gaps=dataclasses.replace(cfg.gaps, enabled=True)), frames)
    ctx = scan_context(scan, cam2base)
    return RunGaps(analysis, scan.camera, scan.cam2flange, tuple(ctx["sensor_range_m"]),  # type: ignore[arg-type]
                   scan.frames[-1].flange2base, None if model is None else model.vertices_m, scan.root)


@dataclass(frozen=True, eq=False)
class RescanResult:
    """What ``cadless rescan`` wrote and found."""

    path: Path
    proposal: Any
    totals: dict[str, Any]
    seconds: float


def rescan(out: str | os.PathLike, views: int = 3, job: Any = None, out_file: str | os.PathLike | None = None,
           overwrite: bool = False, plan_cfg: Any = None) -> RescanResult:
    """Propose up to ``views`` views that see what the run missed, and write them as a scan plan.

    Raises
    ------
    InputError
        Not a finished run, an existing plan file without ``overwrite``, bad ``views``.
    StageError
        No view is reachable that would add anything (the message says why; nothing is written).
    """

    t0 = time.perf_counter()
    target = Path(out_file) if out_file is not None else Path(out) / PLAN_FILE
    if target.exists() and not overwrite:
        raise InputError(f"{target}: exists; pass --overwrite to replace it")
    cfg = dataclasses.replace(plan_cfg or ViewPlanConfig(), max_views=views).check()
    rg = load_run_gaps(out, job)
    a = rg.analysis
    table = a.table
    checker = ClearanceSpheres(scene_obstacles(a, rg.model_points_m, table),
                               None if table is None else table.normal, None if table is None else table.offset_m,
                               rg.cam2flange, cfg=cfg.clearance)
    start = _start_joints(rg.last_flange2base, cfg.table_clearance_m)
    proposal = propose_views(a, rg.camera, rg.cam2flange, rg.range_m, cfg, checker, start)
    if not proposal.views:
        raise StageError(f"rescan {out}: no view proposed: {proposal.stop_reason} (coverage estimate "
                         f"{100 * a.totals['coverage_estimate']:.1f} %)")
    write_scan_plan(target, proposal.to_plan(rg.cam2flange))
    return RescanResult(target, proposal, a.totals, time.perf_counter() - t0)


def _start_joints(flange2base: np.ndarray | None, clearance_m: float) -> np.ndarray | None:
    """The arm's joints at the scan's last view (best IK branch), or None."""

    if flange2base is None:
        return None
    try:
        return plan_robot_poses(flange2base[None], np.eye(4), table_clearance_m=clearance_m).joints_rad[0]
    except UnreachableError:
        return None
