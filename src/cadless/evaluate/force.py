"""Stability of the contact force along the path (the papers' 2 / 5 / 10 N zigzag test),
and the collisions of the simulated execution.

:func:`force_kpis` summarises an :class:`~cadless.robot.execution.ExecutionLog` over the
phase where the contact waypoints are followed: force mean / std / min / max and the
share of that phase (by time and by path length) with contact lost. :func:`force_sweep`
runs one trajectory at several setpoints on an execution backend; the run at the
program's own setpoint runs against the reconstructed scene
(:mod:`cadless.robot.execution.scene`), and every collision it reports is a failed
verdict (:func:`collision_verdicts`).
"""

from __future__ import annotations

import json
import math
import logging
import os
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import EmptyRegionError, InputError
from cadless.liberrors import library_errors
from cadless.metrics import update_metrics
from cadless.outdir import write_atomic
from cadless.robot.cellmodel import ToolGeometry
from cadless.robot.execution.collisions import collision_line
from cadless.robot.safety import SafetyLimits
from cadless.trajectory import read_trajectory

log = logging.getLogger(__name__)

#: The papers' setpoints (newtons).
PAPER_SETPOINTS_N = (2.0, 5.0, 10.0)


@dataclass(frozen=True)
class ForceKpiConfig:
    """How contact loss is judged.

    Attributes
    ----------
    contact_lost_n : float, newtons
        Without a physical contact flag in the log: force below this counts as lost.
    band_fraction : float
        The force band around the setpoint (0.5: +-50 %) of the verdicts.
    max_outside_fraction : float
        Share of the following phase the force may spend outside the band before the
        verdict fails (noise spikes of a few samples do not).
    """

    contact_lost_n: float = 0.2
    band_fraction: float = 0.5
    max_outside_fraction: float = 0.05


def force_verdicts(runs: Sequence[dict[str, Any]], max_force_n: float,
                   cfg: ForceKpiConfig = ForceKpiConfig(), band_setpoints_n: Collection[float] | None = None
                   ) -> list[str]:
    """What a user must not miss in a force sweep: one line per failed check.

    A run fails when its peak force exceeds ``max_force_n`` (the job's
    ``limits.max_force_n``), or, for the setpoints in ``band_setpoints_n`` (None: every
    run), when the force lies outside ``+-band_fraction`` of the setpoint for more than
    ``max_outside_fraction`` of the following phase (touch-down and settling excluded).
    """
    out = []
    for r in runs:
        sp = r["setpoint_n"]
        if r["max_n"] > max_force_n:
            out.append(f"force {sp:g} N: peak {r['max_n']:.1f} N exceeds the limit {max_force_n:g} N "
                       "(limits.max_force_n)")
        frac = r.get("outside_band_fraction", 0.0)
        judged = band_setpoints_n is None or any(abs(sp - b) < 1e-9 for b in band_setpoints_n)
        if judged and frac > cfg.max_outside_fraction:
            out.append(f"force {sp:g} N: outside {sp * (1 - cfg.band_fraction):.1f}..{sp * (1 + cfg.band_fraction):.1f} N "
                       f"for {100 * frac:.1f} % of the contact path (more than {100 * cfg.max_outside_fraction:g} %)")
    return out


def sweep_verdict(kpis: Sequence[dict[str, Any]], band_setpoint_n: float, max_force_n: float,
                  execution: dict[str, Any] | None) -> dict[str, Any]:
    """``metrics.json`` ``force.verdict`` of a sweep: the band judged at ``band_setpoint_n`` (the
    sweep's setpoint nearest the program's own: the force the program runs at), the peak everywhere,
    the collisions of the executed program; the papers' other setpoints outside their band
    are ``notes`` (they characterise the force loop on this path; the papers lose contact at
    the lowest one)."""
    problems = force_verdicts(kpis, max_force_n, band_setpoints_n=(band_setpoint_n,))
    notes = [line for line in force_verdicts(kpis, math.inf) if line not in problems]
    problems += collision_verdicts(execution["collisions"] if execution else [])
    for line in problems:
        log.warning("%s", line)
    return {"ok": not problems, "problems": problems, "notes": notes, "max_force_n": max_force_n,
            "band_setpoint_n": band_setpoint_n, "band_fraction": ForceKpiConfig().band_fraction}


#: Most collision lines among the verdicts (the rest is counted; all are in metrics.json).
MAX_COLLISION_LINES = 10


def collision_verdicts(collisions: Sequence[dict[str, Any]]) -> list[str]:
    """One verdict line per collision of the simulated execution (``execution.collisions``
    entries), at most :data:`MAX_COLLISION_LINES` and a count of the rest."""
    out = [collision_line(c) for c in collisions[:MAX_COLLISION_LINES]]
    if len(collisions) > MAX_COLLISION_LINES:
        out.append(f"... and {len(collisions) - MAX_COLLISION_LINES} more collision(s) (metrics.json "
                   "execution.collisions)")
    return out


def force_kpis(log_: Any, cfg: ForceKpiConfig = ForceKpiConfig()) -> dict[str, Any]:
    """Force KPIs over the following phase of an execution log.

    Parameters
    ----------
    log_ : ExecutionLog
    cfg : ForceKpiConfig

    Returns
    -------
    dict
        ``setpoint_n``, ``mean_n``, ``std_n``, ``min_n``, ``max_n``, ``mean_error_n``,
        ``contact_lost_time_fraction``, ``contact_lost_path_fraction``, ``duration_s``,
        ``path_m``, ``samples``, ``contact_source`` ("physical" or "force threshold").

    Raises
    ------
    EmptyRegionError
        If the log has no following phase.
    """
    fol = np.asarray(log_.following, dtype=bool)
    if not fol.any():
        raise EmptyRegionError("force KPIs: the execution never followed a contact waypoint")
    f = np.asarray(log_.force_n)[fol]
    sp = np.asarray(log_.setpoint_n)[fol]
    if log_.contact is not None:
        touching = np.asarray(log_.contact, dtype=bool)[fol]
        source = "physical"
    else:
        touching = f >= cfg.contact_lost_n
        source = f"force below {cfg.contact_lost_n} N"
    s = np.asarray(log_.path_s_m)[fol]
    ds = np.clip(np.diff(s, prepend=s[0]), 0.0, None)  # a backend may restart s at each pass
    path = float(ds.sum())
    lost_path = float(ds[~touching].sum()) / path if path > 0 else float(np.mean(~touching))
    t = np.asarray(log_.time_s)[fol]
    outside = np.abs(f - sp) > cfg.band_fraction * np.maximum(sp, 1e-9)
    return {"setpoint_n": float(np.median(sp)), "mean_n": float(f.mean()), "std_n": float(f.std()),
            "outside_band_fraction": float(np.mean(outside)), "band_fraction": cfg.band_fraction,
            "min_n": float(f.min()), "max_n": float(f.max()), "mean_error_n": float(f.mean() - np.median(sp)),
            "contact_lost_time_fraction": float(np.mean(~touching)), "contact_lost_path_fraction": lost_path,
            "duration_s": float(len(t) * np.median(np.diff(log_.time_s))) if len(log_.time_s) > 1 else 0.0,
            "path_m": path, "samples": int(len(f)),
            "contact_source": source}


def force_curve(log_: Any, max_points: int = 3000) -> dict[str, list[float]]:
    """Time, force and setpoint of the following phase, downsampled, for the report."""
    fol = np.asarray(log_.following, dtype=bool)
    idx = np.flatnonzero(fol)
    step = max(1, int(np.ceil(len(idx) / max_points)))
    idx = idx[::step]
    t0 = float(log_.time_s[idx[0]]) if len(idx) else 0.0
    return {"time_s": (np.asarray(log_.time_s)[idx] - t0).round(4).tolist(),
            "force_n": np.asarray(log_.force_n)[idx].round(4).tolist(),
            "setpoint_n": np.asarray(log_.setpoint_n)[idx].round(4).tolist()}


def _run_one(backend: Any, trajectory: Any, force_n: float, cfg: ForceKpiConfig,
             progress: Callable[[float], None] | None = None) -> tuple[dict[str, Any], Any]:
    lg = backend.execute(trajectory.with_force(float(force_n)), progress)
    k = force_kpis(lg, cfg)
    k["execution"] = {key: v for key, v in lg.info.items() if key not in ("collisions", "configuration_changes")}
    return k, lg


def force_sweep(backend: Any, trajectory: Any, setpoints_n: Sequence[float] = PAPER_SETPOINTS_N,
                cfg: ForceKpiConfig = ForceKpiConfig(),
                progress: Callable[[float], None] | None = None,
                checked: tuple[Any, float] | None = None) -> list[tuple[dict[str, Any], Any]]:
    """Run ``trajectory`` on ``backend`` once per setpoint (every contact waypoint set to it).

    Parameters
    ----------
    backend : ExecutionBackend
    trajectory : Trajectory
    setpoints_n : sequence of float, newtons
    cfg : ForceKpiConfig
    progress : callable, optional
        Called with the fraction done.
    checked : (ExecutionBackend, float), optional
        Another backend (one with the collision scene) for the run at that setpoint.

    Returns
    -------
    list of (kpis, ExecutionLog)
        In the order of ``setpoints_n``; each ``kpis`` also holds the backend's info
        (without its ``collisions``: the log's ``info`` has them).
    """
    n = len(setpoints_n)
    out = []
    for i, f in enumerate(setpoints_n):
        part = None if progress is None else (lambda fr, i=i: progress((i + fr) / n))
        runner = checked[0] if checked is not None and abs(float(f) - checked[1]) < 1e-9 else backend
        out.append(_run_one(runner, trajectory, f, cfg, part))
    for k, lg in out:
        log.info("force %.1f N: mean %.2f N, std %.2f N, contact lost %.1f %% of the path (%.1fx real time)",
                 k["setpoint_n"], k["mean_n"], k["std_n"], 100 * k["contact_lost_path_fraction"],
                 lg.info.get("real_time_factor", float("nan")))
    return out


def evaluate_force_output(out_dir: str | os.PathLike, truth_stl: str | os.PathLike, table_z_m: float = 0.0,
                          setpoints_n: Sequence[float] | None = None, backend_cfg: object | None = None,
                          progress: Callable[[float], None] | None = None,
                          heightfield_cell_m: float = 0.001, backend_name: str = "mujoco",
                          max_force_n: float | None = None, tool: ToolGeometry | None = None,
                          collisions: bool = True, keepout_boxes_m: np.ndarray | None = None
                          ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Execute ``OUT/trajectory.json`` on the true workpiece at several setpoints (MuJoCo by default),
    the run at the program's own setpoint against the run's reconstructed scene.

    Parameters
    ----------
    out_dir : path
        Run folder with ``trajectory.json``.
    truth_stl : path
        The true workpiece (base frame); made into a heightfield.
    table_z_m : float, metres
        Table height (where the heightfield's rays miss the workpiece).
    setpoints_n : sequence of float, newtons, optional
        Default: the papers' 2, 5, 10 N plus the trajectory's own setpoint.
    backend_cfg : optional
        The backend's configuration (``MujocoConfig`` for ``mujoco``); None: its default.
    backend_name : str
        An execution backend (:data:`cadless.robot.execution.BACKENDS`).
    progress : callable, optional
    heightfield_cell_m : float, metres
        Grid of the workpiece heightfield (0.5 mm: about 1.5 times slower than 1 mm).
    max_force_n : float, newtons, optional
        The job's ``limits.max_force_n`` for the verdicts (default: the default limit).
    tool : ToolGeometry, optional
        The job's ``tool:`` cylinder (None: the default tool).
    collisions : bool
        Check the run nearest the own setpoint against the run's scene (``scene_from_run``).
    keepout_boxes_m : (K, 2, 3) float, metres, optional
        The job's ``cell.keep_out`` boxes.

    Returns
    -------
    report : dict
        ``backend``, ``trajectory_setpoint_n``, ``runs``, ``verdict``, ``execution`` (None: unchecked).
    curves : dict
        ``{"<setpoint>": force_curve}``.

    Raises
    ------
    InputError
        If the trajectory or STL is missing or invalid, or has no contact waypoint.
    """
    from cadless.evaluate.distance import load_cad  # start-up: CAD readers, Open3D registration
    from cadless.robot.execution import check_executable, get_backend  # start-up: execution backends
    from cadless.robot.execution.heightfield import heightfield_from_mesh  # start-up: Open3D ray casting
    from cadless.robot.execution.scene import scene_from_run  # start-up: Open3D's PLY reader

    traj = check_executable(read_trajectory(Path(out_dir) / "trajectory.json"), str(Path(out_dir) / "trajectory.json"))
    if not traj.contact.any():
        raise InputError(f"{Path(out_dir) / 'trajectory.json'}: no contact waypoint (force_n > 0)")
    own = float(np.median(traj.force_n[traj.contact]))
    if setpoints_n is None:
        setpoints_n = sorted(set(PAPER_SETPOINTS_N) | {round(own, 3)})
    cad = load_cad(truth_stl)
    hf = heightfield_from_mesh(cad.vertices, cad.triangles, cell_m=heightfield_cell_m, table_z_m=table_z_m)
    backend = get_backend(backend_name, heightfield=hf, cfg=backend_cfg)
    scene = scene_from_run(out_dir, traj.tcp2flange, tool or ToolGeometry(), keepout_boxes_m) if collisions else None
    own_sp = float(min(setpoints_n, key=lambda f: abs(float(f) - own)))   # the setpoint the program runs at
    checked = None if scene is None else (get_backend(backend_name, heightfield=hf, cfg=backend_cfg, scene=scene),
                                          own_sp)
    runs = force_sweep(backend, traj, setpoints_n, progress=progress, checked=checked)
    execution = None if checked is None else _execution_report(runs, checked[1], scene)
    max_force_n = float(SafetyLimits().max_force_n if max_force_n is None else max_force_n)
    kpis = [k for k, _ in runs]
    report = {"backend": backend.name, "trajectory_setpoint_n": own, "runs": kpis,
              "verdict": sweep_verdict(kpis, own_sp, max_force_n, execution),
              "definition": "over the following of the contact waypoints (after touch-down and settling); "
                            "contact lost = no physical tip contact", "execution": execution}
    curves = {f"{k['setpoint_n']:g}": force_curve(lg) for k, lg in runs}
    return report, curves


def _execution_report(runs: list[tuple[dict[str, Any], Any]], setpoint_n: float, scene: Any
                      ) -> dict[str, Any] | None:
    """``metrics.json`` ``execution``: the collisions of the checked run and how they were looked
    for (None if the backend checked none: one that ignores the scene)."""
    checked = [lg for _, lg in runs if "collision_checks" in lg.info]
    if not checked:
        return None
    info = checked[0].info
    return {"collisions": info.get("collisions", []), "setpoint_n": setpoint_n,
            "collision_checks": info["collision_checks"], "collision_time_s": info.get("collision_time_s"),
            "sim_time_s": round(float(info["sim_time_s"]), 3), "home_moves": info.get("home_moves"),
            "configuration_changes": info.get("configuration_changes", []),
            "scene": scene.describe(),
            "definition": "MuJoCo collision of the arm's capsules, the tool cylinder and shaft and the camera box "
                          "against the reconstructed scene (workpiece and other objects as height maps, table "
                          "plane, keep-out boxes) along the whole executed program (home, approach, travel, "
                          "passes, retract, home); allowed: the tool on the workpiece from the last approach "
                          "waypoint to the first retract waypoint. Also: the simulated tip on the true "
                          "workpiece outside those phases."}


def evaluate_trajectory_output(out_dir: str | os.PathLike, truth_dir: str | os.PathLike, execution: bool = True,
                               setpoints_n: Sequence[float] | None = None,
                               progress: Callable[[float], None] | None = None,
                               max_force_n: float | None = None, tool: ToolGeometry | None = None,
                               keepout_boxes_m: np.ndarray | None = None) -> dict[str, Any]:
    """Touch-stop and (optionally) force simulation of ``OUT/trajectory.json`` against the truth.

    Fills ``metrics.json["trajectory_accuracy"]``, ``["force"]`` and ``["execution"]`` (the
    collisions; replaced atomically) and writes the curves for the report to
    ``OUT/evaluation.json``.

    Parameters
    ----------
    out_dir : path
        Run folder with ``trajectory.json`` and ``metrics.json``.
    truth_dir : path
        The simulator's ``truth/`` folder.
    execution : bool
        Also run the MuJoCo force sweep (about 10 s of CPU per setpoint for the default
        zigzag).
    setpoints_n : sequence of float, optional
    progress : callable, optional
    max_force_n : float, newtons, optional
        The job's ``limits.max_force_n`` for the force verdicts.
    tool : ToolGeometry, optional
        The job's tool cylinder, for the collision check.
    keepout_boxes_m : (K, 2, 3) float, metres, optional
        The job's ``cell.keep_out`` boxes, for the collision check.

    Returns
    -------
    dict
        ``{"trajectory_accuracy": ..., "force": ... or None, "execution": ... or None}``;
        ``force["verdict"]["problems"]`` lists the force and collision verdicts that failed.

    Raises
    ------
    InputError
        If a file is missing or invalid.
    """
    from cadless.evaluate.distance import read_truth  # start-up: CAD readers, Open3D registration
    from cadless.evaluate.touch import evaluate_touch_output  # start-up: with the CAD readers

    out = Path(out_dir)
    truth = read_truth(truth_dir)
    with library_errors("evaluate", "the touch-stop simulation (Open3D ray casting)"):
        touch, touch_c = evaluate_touch_output(out, truth.stl_path)
    curves: dict[str, Any] = {"touch": touch_c}
    force = run = None
    if execution:
        with library_errors("evaluate", "the force-controlled execution in MuJoCo",
                            "run `cadless evaluate` with --no-execution to skip it"):
            force, force_c = evaluate_force_output(out, truth.stl_path, truth.table.height_m, setpoints_n,
                                                   progress=progress, max_force_n=max_force_n, tool=tool,
                                                   keepout_boxes_m=keepout_boxes_m)
        curves["force"] = force_c
        run = force.pop("execution")
    update_metrics(out / "metrics.json", trajectory_accuracy=touch, force=force, execution=run)
    write_atomic(out / "evaluation.json", json.dumps({"format": "cadless-evaluation-curves", "version": 1, **curves}))
    return {"trajectory_accuracy": touch, "force": force, "execution": run}
