"""The one place that knows the order of the stages.

``run``: scan -> camera poses -> working volume -> TSDF fusion -> workpiece extraction ->
planning (areas, tool paths, safety limits, UR5e reachability) -> outputs written atomically
(``replan`` re-plans a finished run folder).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless import __version__
from cadless.config import RunConfig
from cadless.errors import InputError, ScanFormatError, StageError
from cadless.liberrors import library_errors
from cadless.metrics import METRICS_FORMAT, METRICS_VERSION, write_metrics
from cadless.observe import NullObserver
from cadless.outdir import atomic_output_dir, check_overwrite, clean_stale, link_tree
from cadless.plausibility import (Plausibility, check_contacts_above_table, check_odometry_drift, check_scan,
                                  check_static_poses, check_table, check_view_agreement)
from cadless.progress import progress
from cadless.scan.folder import FrameLoader, Scan, read_scan

log = logging.getLogger(__name__)

#: The working volume is inferred from at most this many views, evenly spread over the scan
#: (its co-observation check costs N^2; 100 continuous frames took 6 s, 16 take 0.2 s).
VOLUME_MAX_VIEWS = 16


@dataclass
class StageTimer:
    """Wall-clock seconds per stage, in the order the stages ran, and since the run began.

    ``ends`` holds when each stage (or :meth:`mark`) last ended (``time.perf_counter``, s):
    a live run's timeline after its last frame (``metrics.json`` ``live.after_last_frame_s``).
    """

    timings_s: dict[str, float] = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    ends: dict[str, float] = field(default_factory=dict)

    def stage(self, name: str) -> _Stage:
        return _Stage(self, name)

    def mark(self, name: str) -> None:
        """Record that ``name`` (a file written, a step that is no stage) is done now."""
        self.ends[name] = time.perf_counter()

    def elapsed_s(self) -> float:
        """Seconds since the timer was made (the start of the run)."""
        return time.perf_counter() - self.started


class _Stage:
    def __init__(self, timer: StageTimer, name: str):
        self.timer, self.name = timer, name

    def __enter__(self) -> _Stage:
        self.t = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        now = time.perf_counter()
        self.timer.timings_s[self.name] = self.timer.timings_s.get(self.name, 0.0) + now - self.t
        self.timer.ends[self.name] = now


def process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc, 10 ms resolution), else None."""
    try:
        ticks = os.sysconf("SC_CLK_TCK")
        with open("/proc/self/stat") as fh:
            start = int(fh.read().rsplit(")", 1)[1].split()[19]) / ticks
        with open("/proc/uptime") as fh:
            return max(0.0, float(fh.read().split()[0]) - start)
    except (OSError, ValueError, IndexError):
        return None


@dataclass(frozen=True, eq=False)
class RunResult:
    """What :func:`run` produced (the folder is already written)."""

    out: Path
    metrics: dict[str, Any]


def check_depth_present(scan: Scan, depths: list[np.ndarray]) -> None:
    """Raise if no frame has depth; warn about single frames without any."""
    empty = [i for i, d in enumerate(depths) if not d.any()]
    if len(empty) == len(depths):
        raise ScanFormatError(f"{scan.root}: no frame has any depth (all {len(depths)} depth images are 0)")
    if empty:
        log.warning("frames %s have no depth at all; they add nothing", empty)


# ------------------------------------------------------------------------------ stage results


class RunContext:
    """What the stages of one run share: the configuration, the checks, the observer, the clock.

    ``cfg`` is replaced once the fusion defaults are derived from the scan (the resolved
    configuration is what ``config.yaml`` records).
    """

    def __init__(self, cfg: RunConfig, allow: tuple[str, ...] = (), observer: Any = None):
        self.cfg = cfg
        self.plan_job = cfg.job.plan_job()  # planning sections validated before any work
        self.plaus = Plausibility(allow)
        self.observer = observer if observer is not None else NullObserver()
        self.timer = StageTimer()
        self.rng = np.random.default_rng(cfg.seed)
        self.volume_rng = np.random.default_rng([cfg.seed, 1])  # its own stream: same result early or late
        self.gaps: Any = None  # issue 15: what the scan missed (cadless.gaps), once the workpiece is extracted
        self.gap_job: Any = None  # the gap analysis running alongside the dry run and export (start_gap_stage)
        self.gap_warnings: list[str] = []  # its warnings (holes in the job's work area)

    def finish_gaps(self) -> Any:
        """Wait for the gap analysis started by :func:`start_gap_stage` (None when there is none)."""
        if self.gap_job is not None:
            self.gaps, self.gap_job = self.gap_job.result(), None
        return self.gaps


@dataclass(frozen=True, eq=False)
class PosedFrames:
    """The pose stage's result: the frames the fusion uses and their camera poses.

    Attributes
    ----------
    scan : Scan
        The scan, with the intrinsics the pose source corrected (if it did).
    poses : cadless.poses.source.PoseResult
    colors, depths : list of (H, W, 3) uint8 and (H, W) uint16
        The images of the frames in ``poses.frames``, in that order.
    """

    scan: Scan
    poses: Any
    colors: list[np.ndarray]
    depths: list[np.ndarray]

    @property
    def cam2base(self) -> np.ndarray:
        """(N, 4, 4) float64: camera optical frame -> base frame of each frame used."""
        return self.poses.cam2base


@dataclass(frozen=True, eq=False)
class VolumeDecision:
    """Where fusion happens and how: the working volume, the extraction mode, the fusion defaults.

    Attributes
    ----------
    area : AxisBox
        The working volume, base frame, metres.
    source : str
        Where it came from (``job``, ``inferred (object)``, ...).
    choice : cadless.segment.mode.ModeChoice
        ``table`` or ``scene`` (or ``auto`` in a job's working area), with the reason.
    fusion : FusionConfig
        Every field resolved (:func:`cadless.fuse.defaults.derive_fusion_config`).
    derived : list of cadless.fuse.defaults.Derived
        What was derived from the scan, and why.
    views : int
        How many frames the decision was made from (all of them in a batch run; the first
        ones in a live run, :mod:`cadless.live`).
    """

    area: Any
    source: str
    choice: Any
    fusion: Any
    derived: list[Any]
    views: int


class FrameFusion:
    """The TSDF being filled frame by frame under one :class:`VolumeDecision` (batch and live alike).

    Parameters
    ----------
    camera : CameraIntrinsics
    decision : VolumeDecision
    observer : cadless.observe.RunObserver
    """

    def __init__(self, camera: Any, decision: VolumeDecision, observer: Any):
        from cadless.fuse.tsdf import TSDFVolume  # deferred: Open3D, only when a run fuses

        self.camera, self.decision, self.observer = camera, decision, observer
        self.volume = TSDFVolume(camera, decision.fusion, decision.area)
        self.added = 0

    def add(self, index: int, color: np.ndarray, depth: np.ndarray, cam2base: np.ndarray) -> None:
        """Fuse one frame ((H, W, 3) uint8, (H, W) uint16 scan units, (4, 4) cam2base)."""
        self.observer.frame(index, color, depth, cam2base, self.camera)
        _integrate(self.volume, depth, color, cam2base, index)
        self.added += 1

    def extract(self) -> Any:
        """The fused model (:class:`~cadless.surface.Mesh`, base frame)."""
        return self.volume.extract_mesh()


@dataclass(frozen=True, eq=False)
class Extraction:
    """The extraction stage's result: the workpiece, the mode that found it, the run's warnings so far."""

    result: Any
    choice: Any
    to_extraction_s: float
    warnings: list[str]


# ------------------------------------------------------------------------------ the run


def run(scan_path: str | os.PathLike | Scan, out: str | os.PathLike, cfg: RunConfig = RunConfig(),
        loader: FrameLoader | None = None, overwrite: bool = False, allow: tuple[str, ...] = (),
        observer: Any = None) -> RunResult:
    """Reconstruct the workpiece of a scan and write the run folder (contracts section 3).

    The stages, in order: load, poses (:func:`pose_stage`), the working volume and fusion
    defaults (:func:`decide_volume`), TSDF fusion frame by frame (:class:`FrameFusion`),
    then :func:`finish_run` (extraction, planning, the outputs). A live scan
    (:mod:`cadless.live`) fuses its frames as they arrive and ends with the same
    :func:`finish_run`.

    Parameters
    ----------
    scan_path : path or Scan
        A scan folder (contracts section 1), or one already read.
    out : path
        Output folder; written to a temporary sibling and swapped in only when complete
        (:mod:`cadless.outdir`).
    cfg : RunConfig
    loader : FrameLoader, optional
        Frames already decoding in the background (the CLI starts it before the heavy
        imports so decoding overlaps them), or any object with its interface (frames
        already in memory); by default one is started here.
    overwrite : bool
        Replace an existing non-empty ``out`` (``--overwrite``); otherwise it is refused
        before any work. A run whose planning fails never replaces a folder that holds a
        program.
    allow : tuple of str
        Plausibility checks to override (``--allow-implausible``, :mod:`cadless.plausibility`).
    observer : cadless.observe.RunObserver, optional
        Told about the scan, each fused frame, the working volume, the model, the
        workpiece and the path as they come (the live view of ``cadless run --view``).

    Returns
    -------
    RunResult

    Raises
    ------
    CadlessError
        Any stage error, with a one-line message naming the file, frame or field;
        :class:`~cadless.plausibility.ImplausibleScanError` for an implausible scan.
    """
    cfg = cfg.check()
    check_overwrite(out, overwrite)  # cleans what killed runs left beside it first
    ctx = RunContext(cfg, allow, observer)
    loader = load_stage(ctx, scan_path, loader)
    return run_stages(ctx, loader, out, overwrite)


def run_stages(ctx: RunContext, loader: Any, out: str | os.PathLike, overwrite: bool, into: Path | None = None,
               live: dict[str, Any] | None = None) -> RunResult:
    """Every stage after loading, with all frames at hand (``loader``: a FrameLoader or frames in memory).

    ``into`` and ``live``: see :func:`finish_run`.
    """
    early_volume = _start_early_volume(ctx, loader)
    import_stages()
    posed = pose_stage(ctx, loader)
    decision = decide_volume(ctx, posed, early_volume)
    with ctx.timer.stage("fusion"), _fusion_errors():
        fusion = FrameFusion(posed.scan.camera, decision, ctx.observer)
        for i in progress(range(len(posed.depths)), "fuse", len(posed.depths)):
            fusion.add(i, posed.colors[i], posed.depths[i], posed.cam2base[i])
        model = fusion.extract()
    return finish_run(ctx, out, overwrite, posed, decision, fusion.volume, model, live, into)


def load_stage(ctx: RunContext, scan_path: str | os.PathLike | Scan, loader: Any) -> Any:
    """Read ``scan.json`` and start decoding the frames (unless ``loader`` already does); refuse
    an implausible scan header before any work."""
    cfg = ctx.cfg
    with ctx.timer.stage("load"):
        if loader is None:
            scan = scan_path if isinstance(scan_path, Scan) else read_scan(scan_path)
            loader = FrameLoader(scan, cfg.load_threads, depth_first=cfg.early_working_volume)
        ctx.observer.scan(loader.scan)
        ctx.plaus.enforce(check_scan(loader.scan, cfg.plausibility))  # scan.json alone, before any work
    return loader


def _start_early_volume(ctx: RunContext, loader: Any) -> Any:
    """Infer the working volume from robot poses on the other core while Open3D is imported
    (robot poses and the volume need numpy only); a future, or None (also when table mode
    cannot keep it, its only use: a job's working area, scene mode asked for, or scene mode
    implied by ``scan.json``: an APC scene saves 0.1-0.4 s of CPU during the start-up)."""
    if not ctx.cfg.early_working_volume or not _early_volume_usable(ctx.cfg, loader.scan):
        return None
    from concurrent.futures import ThreadPoolExecutor  # start-up time: only runs that use it

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cadless-volume")
    future = pool.submit(_robot_working_volume, loader, ctx.cfg, ctx.volume_rng)
    pool.shutdown(wait=False)
    return future


def _early_volume_usable(cfg: RunConfig, scan: Scan) -> bool:
    """Whether :func:`_working_volume` may keep an inferred volume (in table mode only; the
    configuration's side is :attr:`RunConfig.early_working_volume`, the scan's is here)."""
    from cadless.segment.mode import mode_from_source  # deferred: start-up time of every command

    implied = mode_from_source(scan.meta) if cfg.extraction.mode == "auto" else None
    return implied is None or implied.mode == "table"


def import_stages() -> None:
    """Import the stages' modules (Open3D among them) now, while the frames decode and the
    early working volume is inferred on the other core; deferred because the CLI imports
    this module for every command (start-up time)."""
    from cadless import o3d_adapter  # noqa: F401
    from cadless.fuse import tsdf  # noqa: F401
    from cadless.poses import io, robot, source  # noqa: F401
    from cadless.segment import workpiece  # noqa: F401
    from cadless import surface  # noqa: F401


def pose_stage(ctx: RunContext, loader: Any) -> PosedFrames:
    """Camera poses from ``cfg.poses``, the frames they belong to, and the view checks.

    Frames keep decoding in the background: each stage waits only for the frames it asks
    for (odometry walks them in order while the rest decode on the other core).
    """
    from cadless.poses.source import camera_poses  # deferred: the CLI imports this module for every command

    cfg = ctx.cfg
    scan = loader.scan
    colors, depths = loader.lazy()
    with ctx.timer.stage("poses"), library_errors("poses", f"the {cfg.poses} pose source",
                                                  "try another --poses source or check the frames"):
        poses = camera_poses(cfg.poses, scan, colors, depths, cfg.pose_options())
        colors, depths = loader.result()  # every frame decoded by now
        check_depth_present(scan, depths)
        if len(poses.frames) != len(scan.frames):  # the source skipped frames
            colors = [colors[i] for i in poses.frames]
            depths = [depths[i] for i in poses.frames]
        if poses.camera is not None:  # the source corrected the intrinsics (e.g. depth scale)
            scan = dataclasses.replace(scan, camera=poses.camera)
    with ctx.timer.stage("plausibility"):
        _check_odometry(ctx.plaus, poses, scan, depths, cfg)
        _check_views(ctx.plaus, poses.cam2base, scan, depths, poses.frames, cfg)
    # Decoding ran in the background from the loader's start (overlapping start-up imports
    # and, for odometry, the pose stage); report its own duration.
    ctx.timer.timings_s["load"] = max(ctx.timer.timings_s.get("load", 0.0), loader.elapsed_s or 0.0)
    return PosedFrames(scan, poses, list(colors), list(depths))


def decide_volume(ctx: RunContext, posed: PosedFrames, early_volume: Any = None) -> VolumeDecision:
    """The working volume, the extraction mode and the fusion defaults from the posed frames.

    ``early_volume`` is the background inference of :func:`_start_early_volume` (used when
    the volume is inferred in table mode from robot poses). ``ctx.cfg`` becomes the
    resolved configuration.
    """
    cfg, scan, cam2base, depths = ctx.cfg, posed.scan, posed.cam2base, posed.depths
    with ctx.timer.stage("working_volume"):
        if early_volume is not None and not _early_ok(early_volume):
            early_volume = None        # a frame without a robot pose: inferred from the poses found
        area, area_source, choice = _working_volume(scan, cam2base, depths, cfg, early_volume, ctx.volume_rng)
    inferred = area_source.startswith("inferred (") and choice.mode == "table"
    if early_volume is not None and inferred:
        ctx.timer.timings_s["working_volume"] = early_volume.result()[1]
    log.info("working volume (%s): %s", area_source, area)
    ctx.observer.working_volume(area, area_source)
    log.info("extraction: %s mode (%s)", choice.mode, choice.reason)
    with ctx.timer.stage("fusion"), _fusion_errors():
        from cadless.fuse.defaults import derive_fusion_config  # deferred: start-up time of every command

        early = early_volume.result()[2] if early_volume is not None and inferred and posed.poses.camera is None \
            else None
        if isinstance(early, Exception):
            raise early
        # Derived on the other core alongside the imports (robot poses, the same volume), else here.
        fusion_cfg, derived = early or derive_fusion_config(cfg.fusion, scan.camera, depths, cam2base, area,
                                                            scan.meta, str(scan.root / "scan.json"))
    ctx.cfg = dataclasses.replace(cfg, fusion=fusion_cfg,
                                  extraction=dataclasses.replace(cfg.extraction, mode=choice.mode))
    for d in derived:
        log.info("fusion default %s = %s: %s", d.field, d.value, d.reason)
    return VolumeDecision(area, area_source, choice, fusion_cfg, list(derived), len(depths))


def _fusion_errors() -> Any:
    return library_errors("fusion", hint="check the depth images and poses, or set "
                                         "fusion.voxel_size_m / fusion.depth_max_m")


def finish_run(ctx: RunContext, out: str | os.PathLike, overwrite: bool, posed: PosedFrames,
               decision: VolumeDecision, volume: Any, model: Any, live: dict[str, Any] | None = None,
               into: Path | None = None, view_checks: Any = None, reuse: Any = None) -> RunResult:
    """After fusion: extract the workpiece, plan, write the run folder atomically.

    ``program.script`` and ``trajectory.json`` are written first (what the robot waits for),
    then the dry run, the other files, ``metrics.json`` and the report; the folder is swapped
    in only when all are written.

    Parameters
    ----------
    volume : cadless.fuse.tsdf.TSDFVolume
        The filled volume (for the model figures in ``metrics.json``).
    model : cadless.surface.Mesh
        The fused model, base frame.
    live : dict, optional
        A live run's figures (``metrics.json`` ``live``).
    into : Path, optional
        An open temporary folder (:func:`cadless.outdir.atomic_output_dir`) to write into;
        the caller swaps it in. By default one is opened and swapped in here.
    view_checks : concurrent.futures.Future, optional
        The findings of :func:`view_findings`, still being computed (a live run); enforced
        before anything is written.
    reuse : Speculation, optional
        The workpiece and the plan of a model found identical to ``model`` (a live run's
        speculation on its first frames, :mod:`cadless.live`): its extraction and planning are
        not run again, their plausibility checks are.
    """
    ctx.observer.model(model)
    try:
        ext = extraction_stage(ctx, posed, decision, model, None if reuse is None else reuse.extraction)
        planning = planning_stage(ctx, posed.scan, ext, model, dryrun=False,
                                  planned=None if reuse is None else reuse.planning)
    except StageError:
        if view_checks is not None:  # wrong poses explain a failed extraction: say that, as a batch run does
            ctx.plaus.enforce(view_checks.result())
        raise
    if view_checks is not None:
        with ctx.timer.stage("plausibility"):
            ctx.plaus.enforce(view_checks.result())
    warnings = planning.warnings + ctx.plaus.warnings  # the extraction's and the gaps' go first (_write_run)
    _keep_previous_program(out, planning)
    if into is not None:
        return _write_run(ctx, into, out, posed, decision, volume, model, ext, planning, warnings, live)
    with atomic_output_dir(out, overwrite=overwrite) as tmp:
        return _write_run(ctx, tmp, out, posed, decision, volume, model, ext, planning, warnings, live)


def _write_run(ctx: RunContext, tmp: Path, out: str | os.PathLike, posed: PosedFrames, decision: VolumeDecision,
               volume: Any, model: Any, ext: Extraction, planning: Planning, warnings: list[str],
               live: dict[str, Any] | None) -> RunResult:
    """Every file of the run folder into ``tmp``: the program first, metrics.json and the report last."""
    with ctx.timer.stage("export"):
        export_planning(tmp, planning, ctx.plan_job, RUN_PROGRAM)  # what the robot waits for
    ctx.timer.mark("program")
    started = None if live is None else live.get("started_s")
    if started is not None:  # a live run: the program is written now
        live = {**{k: v for k, v in live.items() if k != "started_s"},
                "program_after_last_frame_s": round(ctx.timer.ends["program"] - started, 4)}
    # The gap analysis on the other core alongside the dry run and the other files, not alongside
    # planning: it would compete with it for the GIL and the cores before the program is out.
    start_gap_stage(ctx, posed, decision, ext, model)
    planning = dryrun_stage(ctx, ext, planning)
    _export(ctx, tmp, posed, decision, ext, model, planning)
    warnings = ext.warnings + ctx.gap_warnings + warnings
    if started is not None:
        ctx.timer.mark("metrics")
        live["after_last_frame_s"] = _timeline(ctx.timer, started)
    metrics = RunMetrics.collect(ctx, posed, decision, volume, model, ext, planning, warnings, live)
    write_metrics(tmp / "metrics.json", metrics.to_json())
    from cadless.report import write_report  # issue 5: the run's report (evaluate adds sections)

    write_report(tmp)
    doc = metrics.to_json()
    if started is not None:  # the report's end on the timeline too (it reads metrics.json first)
        ctx.timer.mark("report")
        doc["live"]["after_last_frame_s"] = _timeline(ctx.timer, started)
        write_metrics(tmp / "metrics.json", doc)
    return RunResult(Path(out), doc)


#: What a run writes first: the program and its trajectory (the dry run and the rest after).
RUN_PROGRAM = ("trajectory.json", "program.script")


def _timeline(timer: StageTimer, started: float) -> dict[str, float]:
    """Seconds from ``started`` (a live run's last frame) to the end of each stage that ended after it,
    in the order they ended (``metrics.json`` ``live.after_last_frame_s``)."""
    ends = sorted((t, k) for k, t in timer.ends.items() if t >= started)
    return {k: round(t - started, 4) for t, k in ends}


def extraction_stage(ctx: RunContext, posed: PosedFrames, decision: VolumeDecision, model: Any,
                     extracted: Any = None) -> Extraction:
    """The workpiece from the model (table removed, cropped to the volume, largest cluster).

    ``extracted``: the :class:`cadless.segment.workpiece.Extraction` of this very model and
    these viewpoints, already computed (a live run's speculation); only its checks run.
    """
    # Deferred: the CLI imports this module for every command (start-up time).
    from cadless.segment.workpiece import extract_workpiece
    from cadless.surface import PointSet

    cfg, choice = ctx.cfg, decision.choice
    with ctx.timer.stage("extraction"), library_errors("extraction", hint="try --extract scene or a job's "
                                                                          "cell.working_area"):
        scene = PointSet(model.vertices_m, model.normals, model.colors)
        extraction = extracted if extracted is not None else extract_workpiece(
            scene, decision.area, cfg.extraction, ctx.rng, posed.cam2base[:, :3, 3], cfg.fusion.voxel_size_m)
    if choice.mode == "auto":  # the job's working area: the extraction found out
        from cadless.segment.mode import ModeChoice

        choice = ModeChoice("table" if extraction.table is not None else "scene",
                            "in the job's working area " + ("a table plane was found" if extraction.table is not None
                                                            else "no table plane was found"))
    # Wall time of the stages up to the workpiece (load, poses, working volume, fusion,
    # extraction) as they overlap; frames that decoded during the start-up imports are
    # not in it (`cadless bench` also measures it warm, with nothing to hide behind).
    to_extraction_s = ctx.timer.elapsed_s()
    ctx.observer.workpiece(extraction.workpiece)
    ctx.plaus.enforce(check_table(None if extraction.table is None else extraction.table.normal, cfg.plausibility))
    warnings = pose_warnings(posed.poses)
    if extraction.touches:
        warnings.append(f"the workpiece reaches the working area's {', '.join(extraction.touches)} side(s); "
                        "it may extend beyond the area and be cut there (give a larger "
                        "cell.working_area in the job)")
    for w in warnings:
        log.info("warning: %s", w)
    return Extraction(extraction, choice, to_extraction_s, warnings)


def planning_stage(ctx: RunContext, scan: Scan, ext: Extraction, model: Any = None, dryrun: bool = True,
                   planned: Planning | None = None) -> Planning:
    """Tool paths on the workpiece (none for a scan that records no robot), collision-checked
    against the table, the fused ``model`` and the camera (issue 14).

    ``dryrun``: the dry run too (:func:`dryrun_stage`; a run writes the program first and
    checks the dry run after). ``planned``: the plan of this very workpiece and scene,
    already made (a live run's speculation); only its checks run.
    """
    scene = None
    with ctx.timer.stage("planning"):
        if planned is not None:
            planning = planned
        elif scan.robot_model is None:
            # An imported dataset: its poses are camera-to-world of an unknown rig, not a
            # robot's base frame, so a robot program would be meaningless.
            planning = Planning(None, {"ok": None, "skipped": "the scan records no robot (scan.json "
                                       "has no robot.model); no tool path planned"}, [])
        else:
            scene = _cell_scene(ext.result.table, model, scan, ctx.cfg.job.keep_out)
            planning = plan_workpiece(ext.result.workpiece, ctx.plan_job, raise_errors=False, scene=scene,
                                      cycle=dryrun)
            planning = dataclasses.replace(planning, scene=scene)
        if planning.trajectory is not None:
            ctx.plaus.enforce(_below_table(planning.trajectory, ext.result.table, ctx.cfg))
    if dryrun:
        planning = dryrun_stage(ctx, ext, planning)
    ctx.observer.trajectory(planning.trajectory)
    return planning


def dryrun_stage(ctx: RunContext, ext: Extraction, planning: Planning) -> Planning:
    """``planning`` with its cycle time (:func:`with_cycle_time`) and its checked dry run (issue 14:
    ``program-dryrun.script``, checked in the scene the program was), unless it has them already
    or there is no program: what a run adds once the program is written."""
    if planning.trajectory is None or "dryrun" in planning.info:
        return planning
    with ctx.timer.stage("dryrun"):
        planning = with_cycle_time(planning, ctx.plan_job)
        return with_dryrun(planning, ext.result.workpiece, planning.scene, ctx.plan_job, ctx.cfg.export)


def _export(ctx: RunContext, tmp: Path, posed: PosedFrames, decision: VolumeDecision, ext: Extraction,
            model: Any, planning: Planning) -> None:
    """model.ply, workpiece.ply, poses.tum/json, config.yaml, program-dryrun.script and gaps.json
    (trajectory.json and program.script are written before: :func:`_write_run`)."""
    from cadless import o3d_adapter  # deferred: start-up time of every command
    from cadless.poses.io import poses_document, write_poses

    cfg, scan, poses = ctx.cfg, posed.scan, posed.poses
    with ctx.timer.stage("export"):
        o3d_adapter.write_mesh(tmp / "model.ply", model)
        o3d_adapter.write_points(tmp / "workpiece.ply", ext.result.workpiece)
        write_poses(tmp, poses_document(posed.cam2base, poses.frames, [f.time_s for f in scan.frames], cfg.poses,
                                        poses.used, poses.per_frame, len(scan.frames)))
        (tmp / "config.yaml").write_text(cfg.to_yaml(_config_notes(ext.choice, decision.derived)))
        export_planning(tmp, planning, ctx.plan_job, tuple(n for n in planning_files(planning)
                                                            if n not in RUN_PROGRAM))  # the dry run
        from cadless.gaps.stage import scan_context  # deferred: Open3D is imported while frames decode
        from cadless.gaps.store import write_gaps  # deferred: as above

        write_gaps(tmp, ctx.finish_gaps(), {"scan": scan_context(scan, posed.cam2base)})


def start_gap_stage(ctx: RunContext, posed: PosedFrames, decision: VolumeDecision, ext: Extraction,
                    model: Any) -> None:
    """Start the gap analysis (issue 15) on another thread; :meth:`RunContext.finish_gaps` waits
    for it. It needs only the workpiece, the model and the frames, so it runs once the
    program is written, while the dry run is checked and the other files are written (numpy
    and OpenCV release the GIL); its ``timings_s`` entry is its own duration."""
    from concurrent.futures import ThreadPoolExecutor  # start-up time: only runs use it

    from cadless.gaps.stage import gap_stage  # deferred: it imports Open3D, which a run imports while frames decode

    def job() -> Any:
        t = time.perf_counter()
        try:
            return gap_stage(ext.result.workpiece, model, posed.depths, posed.cam2base, posed.scan, decision.area,
                             ext.result.table, ctx.plan_job, ctx.cfg, posed.poses.frames, ctx.gap_warnings)
        finally:
            ctx.timer.timings_s["gaps"] = time.perf_counter() - t

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cadless-gaps")
    ctx.gap_job = pool.submit(job)
    pool.shutdown(wait=False)


#: The stages of ``metrics.json`` ``timings_s``, in order.
TIMED_STAGES = ("load", "poses", "plausibility", "working_volume", "fusion", "extraction", "gaps", "planning",
                "dryrun", "export", "total")


@dataclass(frozen=True, eq=False)
class RunMetrics:
    """``metrics.json`` of a run (contracts section 3; the keys are a contract), from the stage results."""

    scan: str
    frames: int
    pose_source: str
    poses: dict[str, Any]
    timings_s: dict[str, float]
    acquisition_time_s: float | None
    working_area: dict[str, Any]
    extraction: dict[str, str]
    derived_defaults: dict[str, Any]
    table_plane: dict[str, Any] | None
    points: dict[str, Any]
    model: dict[str, Any]
    workpiece: dict[str, Any]
    warnings: list[str]
    planning: dict[str, Any]
    plausibility: dict[str, Any]
    peak_memory_mb: float
    live: dict[str, Any] | None = None
    gaps: dict[str, Any] | None = None

    @classmethod
    def collect(cls, ctx: RunContext, posed: PosedFrames, decision: VolumeDecision, volume: Any, model: Any,
                ext: Extraction, planning: Planning, warnings: list[str],
                live: dict[str, Any] | None = None) -> RunMetrics:
        """The figures of a finished run (the timings up to now: call it last)."""
        from cadless.poses.robot import acquisition_time_s  # deferred: start-up time of every command

        cfg, scan, poses, res = ctx.cfg, posed.scan, posed.poses, ext.result
        wp = res.workpiece.points_m
        return cls(
            scan=str(scan.root), frames=len(scan.frames), pose_source=cfg.poses,
            poses={"frames_used": len(poses.frames), "used": poses.used, **poses.info},
            timings_s=_timings(ctx.timer, ext.to_extraction_s),
            # No robot recorded (an imported dataset): no robot time to estimate.
            acquisition_time_s=acquisition_time_s(scan) if scan.robot_model is not None else None,
            working_area={"source": decision.source, **decision.area.to_json()},
            extraction=ext.choice.to_json(),
            derived_defaults={d.field: d.to_json() for d in decision.derived},
            table_plane=res.table.to_json() if res.table is not None else None,
            points=res.counts,
            model={"vertices": len(model), "triangles": int(len(model.triangles)),
                   "voxel_size_m": cfg.fusion.voxel_size_m, "trunc_voxel_multiplier": cfg.fusion.trunc_voxel_multiplier,
                   "weight_threshold": volume.weight_threshold(), "blocks": volume.block_count,
                   "volume_memory_mb": round(volume.memory_bytes / 1e6, 1)},
            workpiece={"points": len(wp), "bbox_min_m": wp.min(0).tolist(), "bbox_max_m": wp.max(0).tolist()},
            warnings=warnings, planning=planning.info, plausibility=ctx.plaus.to_json(),
            peak_memory_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1), live=live,
            gaps=None if ctx.gaps is None else {"file": "gaps.json", **ctx.gaps.totals})

    def to_json(self) -> dict[str, Any]:
        """The document, keys in the order ``metrics.json`` has always had them."""
        doc: dict[str, Any] = {"format": METRICS_FORMAT, "version": METRICS_VERSION, "cadless": __version__,
                               "scan": self.scan, "frames": self.frames, "pose_source": self.pose_source,
                               "poses": self.poses, "timings_s": self.timings_s, "accuracy": None,
                               "acquisition_time_s": self.acquisition_time_s}
        for f in ("working_area", "extraction", "derived_defaults", "table_plane", "points", "model", "workpiece",
                  "warnings", "planning", "plausibility", "gaps", "peak_memory_mb"):
            doc[f] = getattr(self, f)
        if self.live is not None:
            doc["live"] = self.live
        doc["cycle_time_s"] = program_cycle_time_s(self.planning)
        return doc


def program_cycle_time_s(planning: dict[str, Any]) -> float | None:
    """``metrics.json`` ``cycle_time_s``: the program's estimated time (``planning.cycle_time``), None without one."""
    return ((planning or {}).get("cycle_time") or {}).get("total_s")


def _timings(timer: StageTimer, to_extraction_s: float) -> dict[str, float]:
    """``timings_s``: the stages, the total, the time to the workpiece and the whole process."""
    timings = dict(timer.timings_s)
    timings["total"] = timer.elapsed_s()
    out = {k: round(timings.get(k, 0.0), 4) for k in TIMED_STAGES}
    out["to_extraction"] = round(to_extraction_s, 4)
    # The whole process so far: interpreter start-up and imports (frames decode meanwhile,
    # so `load` overlaps it), then the stages. Interpreter exit is not included.
    age = process_age_s()
    if age is not None:
        out["startup"] = round(max(0.0, age - timings["total"]), 3)
        out["process"] = round(age, 3)
    return out


def pose_warnings(poses: Any) -> list[str]:
    """What the pose stage found that a user must not miss (a calibration that is off,
    frames odometry dropped)."""
    out = []
    cal = poses.info.get("calibration") if isinstance(poses.info, dict) else None
    if isinstance(cal, dict) and cal.get("status") == "recalibrate":
        obs = cal.get("observable_correction") or {}
        out.append(f"the hand-eye calibration is off: the views pin down a correction of "
                   f"{1e3 * obs.get('translation_m', 0):.2f} mm / {math.degrees(obs.get('rotation_rad', 0)):.3f} deg "
                   f"(depth scale {100 * (cal.get('depth_scale_bias') or 0):+.2f} %); this run used the corrected "
                   "one, recalibrate the cell (cadless calibrate)")
    skipped = poses.info.get("skipped_frames") if isinstance(poses.info, dict) else None
    if skipped:
        out.append(f"odometry dropped {len(skipped)} frame(s) it could not track: {skipped[:10]}"
                   f"{' ...' if len(skipped) > 10 else ''} (metrics.json poses.failures says why)")
    return out


def _early_ok(future: Any) -> bool:
    """Whether the background working volume could be inferred (every frame has a robot pose)."""
    try:
        future.result()
    except ScanFormatError:
        return False
    return True


def _integrate(volume: Any, depth: np.ndarray, color: np.ndarray, cam2base: np.ndarray, index: int) -> None:
    """Fuse one frame; a frame whose depth touches no block of the volume adds nothing.

    Open3D raises ``RuntimeError("... No block is touched in TSDF volume ...")`` for such a
    frame (all its depth outside the range or the working volume); that is no bug.
    """
    try:
        volume.integrate(depth, color, cam2base)
    except RuntimeError as exc:
        if "No block is touched" not in str(exc):
            raise
        log.warning("frame %d: no depth inside the working volume; it adds nothing", index)


def _check_odometry(plaus: Plausibility, poses: Any, scan: Scan, depths: list[np.ndarray], cfg: RunConfig) -> None:
    """Image-only poses of a robot scan against the robot's own (``odometry-drift``)."""
    flanges = [scan.frames[f].flange2base for f in poses.frames]
    if poses.used != "odometry" or scan.cam2flange is None or any(f is None for f in flanges):
        return
    robot = np.stack([f @ scan.cam2flange for f in flanges])
    plaus.enforce(check_odometry_drift(poses.cam2base, robot, scan.camera, depths, cfg.plausibility, poses.frames))


def _check_views(plaus: Plausibility, cam2base: np.ndarray, scan: Scan, depths: list[np.ndarray],
                 frames: Any, cfg: RunConfig) -> None:
    """Static-pose and view-agreement checks on the camera poses the fusion will use (on the main
    thread, before the fusion: on a background thread beside Open3D's calls, which appear to
    hold the GIL, they finished 1.3 s late)."""
    plaus.enforce(view_findings(cam2base, scan, depths, frames, cfg))


def view_findings(cam2base: np.ndarray, scan: Scan, depths: list[np.ndarray], frames: Any,
                  cfg: RunConfig, views: Any = None) -> list[Any]:
    """The static-pose and view-agreement findings (not enforced: a live run computes them
    alongside the extraction, its views' pairs measured as they arrived: ``views``,
    :class:`cadless.plausibility.ViewPairs`)."""
    camera = scan.camera
    return [check_static_poses(cam2base, camera, depths, cfg.plausibility, frames),
            check_view_agreement(cam2base, camera, depths, cfg.plausibility, frames, views)]


def _below_table(traj: Any, table: Any, cfg: RunConfig) -> Any:
    pts = traj.positions_m[traj.contact]
    if table is None:
        return check_contacts_above_table(pts, None, None, cfg.plausibility)
    return check_contacts_above_table(pts, table.normal, table.offset_m, cfg.plausibility)


def _keep_previous_program(out: str | os.PathLike, planning: Planning) -> None:
    """Refuse to replace a folder that holds a program with a run whose planning failed."""
    old = Path(out) / "program.script"
    if planning.info.get("ok") is False and old.is_file():
        raise StageError(f"planning failed: {planning.info.get('error')}; {Path(out)} holds a previous program, "
                         "which is kept (this reconstruction is not written: run into a new folder to keep it, or "
                         f"fix the job and run `cadless plan {out} --job JOB.yaml --overwrite`)")


def _working_volume(scan: Scan, cam2base: np.ndarray, depths: Any, cfg: RunConfig, early_volume: Any,
                    rng: np.random.Generator) -> tuple[Any, str, Any]:
    """The working volume, where it came from, and the extraction mode (``--extract auto``).

    Returns
    -------
    area : AxisBox
    area_source : str
    choice : cadless.segment.mode.ModeChoice
        ``table`` or ``scene``, with the reason.
    """
    from cadless.errors import EmptyRegionError  # deferred: start-up time of every command
    from cadless.fuse.defaults import valid_depth_range_m
    from cadless.segment.mode import ModeChoice, mode_from_source, mode_from_volume
    from cadless.segment.workpiece import scene_volume

    requested = cfg.extraction.mode
    choice = ModeChoice(requested, "--extract / extraction.mode") if requested != "auto" else mode_from_source(scan.meta)
    if cfg.job.working_area is not None:
        # The job gives the volume; in auto mode the extraction finds out whether a table is in it.
        return cfg.job.working_area, "job", choice or ModeChoice("auto", "the job's working area (table if one "
                                                                         "is found in it, else scene)")
    if choice is None or choice.mode == "table":
        try:
            inferred = (early_volume.result()[0] if early_volume is not None
                        else converging_volume(cam2base, scan.camera, depths, cfg, rng))
        except EmptyRegionError as exc:
            if choice is not None:  # table mode asked for: the views must converge on a part
                raise EmptyRegionError(f"{exc}; a scene without a part on a table? run with --extract scene "
                                       "(or --extract auto)") from None
            inferred, choice = None, mode_from_volume(None, exc)
        if choice is None:
            choice = mode_from_volume(inferred, None, cfg.extraction.plane.max_tilt_deg, cfg.extraction.plane.up)
        if choice.mode == "table":
            return inferred.box, f"inferred ({inferred.method})", choice
    depth_max = cfg.fusion.depth_max_m
    if depth_max is None:
        depth_max = valid_depth_range_m(depths, scan.camera, scan.meta)[1]
    area = scene_volume(cam2base, scan.camera, depths, max_range_m=depth_max)
    return area, "inferred (scene bounds)", choice


def _config_notes(choice: Any, derived: list[Any]) -> list[str]:
    """Comment lines for ``config.yaml``: what was chosen from the scan, and why."""
    notes = [f"extraction.mode {choice.mode}: {choice.reason}"]
    notes += [f"{d.field} {d.value}: {d.reason}" for d in derived]
    return notes


def converging_volume(cam2base: np.ndarray, camera: Any, depths: Any, cfg: RunConfig,
                      rng: np.random.Generator) -> Any:
    """The working volume from where the views converge, on at most VOLUME_MAX_VIEWS views."""
    from cadless.fuse.volume import infer_working_volume  # deferred: start-up time of every command

    # Where the views converge needs a few views, not all (the check is N^2).
    sub = np.unique(np.linspace(0, len(depths) - 1, min(len(depths), VOLUME_MAX_VIEWS)).round().astype(int))
    return infer_working_volume(cam2base[sub], camera, [depths[i] for i in sub], cfg.volume, rng)


def _robot_working_volume(loader: FrameLoader, cfg: RunConfig, rng: np.random.Generator) -> tuple[Any, float, Any]:
    """Robot camera poses, the working volume and the fusion defaults in it, for a background thread.

    Returns ``(volume, seconds, (fusion_cfg, derived) or the exception)``; the defaults are
    used when table mode keeps this volume (a derivation error is raised then, not here).
    """
    from cadless.fuse.defaults import derive_fusion_config  # deferred: start-up time of every command
    from cadless.poses.robot import robot_camera_poses

    scan = loader.scan
    cam2base = robot_camera_poses(scan)
    depths = loader.depths()    # colours keep decoding; all-empty depth is reported by the pose stage
    t0 = time.perf_counter()    # its own time, not the wait for the frames (that is `load`)
    volume = converging_volume(cam2base, scan.camera, depths, cfg, rng)
    seconds = time.perf_counter() - t0
    try:
        defaults: Any = derive_fusion_config(cfg.fusion, scan.camera, depths, cam2base, volume.box, scan.meta,
                                             str(scan.root / "scan.json"))
    except Exception as exc:  # noqa: BLE001 - re-raised in the main thread if these defaults are used
        defaults = exc
    return volume, seconds, defaults


# ------------------------------------------------------------------------------ planning


@dataclass(frozen=True, eq=False)
class Planning:
    """What the planning stage produced: the trajectory (None if it failed) and a summary."""

    trajectory: Any
    info: dict[str, Any]
    warnings: list[str]
    #: The joints of every waypoint, as the collision check solved them (issue 14).
    joints_rad: Any = None
    #: The checked dry run (:class:`cadless.robot.dryrun.DryRun`; :func:`with_dryrun`), None without one.
    dryrun: Any = None
    #: The collision scene it was checked in (:func:`_cell_scene`; the dry run's too), None without one.
    scene: Any = None


def plan_workpiece(workpiece: Any, plan_job: Any, raise_errors: bool = True, scene: Any = None,
                   cycle: bool = True) -> Planning:
    """Select, plan, and check (safety limits, UR5e reachability) the job on a workpiece.

    Parameters
    ----------
    workpiece : cadless.surface.PointSet
        The extracted workpiece, base frame.
    plan_job : cadless.toolpath.job.PlanJob
    raise_errors : bool
        If False, a planning stage error (empty selection, unreachable, refused by the
        limits) becomes a warning and ``trajectory`` is None, so ``cadless run`` keeps the
        reconstruction (re-plan it with ``cadless plan``).
    scene : cadless.robot.collision.CellScene, optional
        Table, fused scene and camera for the collision check of every move (issue 14).
    cycle : bool
        The cycle time estimate too (``info["cycle_time"]``); a run adds it after the program
        is written (:func:`with_cycle_time`).

    Raises
    ------
    CadlessError
        With ``raise_errors``: EmptyRegionError, UnreachableError, SafetyLimitError.
    """
    from cadless.errors import StageError  # deferred: start-up time of every command
    from cadless.robot.cellmodel import ToolGeometry
    from cadless.robot.collision import repair_trajectory
    from cadless.robot.configuration import resolve_configurations
    from cadless.robot.frames import check_reachable_path
    from cadless.robot.safety import check_trajectory
    from cadless.toolpath.plan import plan_trajectory

    t0 = time.perf_counter()
    try:
        traj = plan_trajectory(workpiece, plan_job)
        check_trajectory(traj, plan_job.limits)
        traj, config_notes = resolve_configurations(traj)  # no arm flip inside a pass (issue 14)
        check_reachable_path(traj, as_executed=True)  # as the controller follows it (issue 14)
        tool = ToolGeometry(plan_job.tool.radius_m, plan_job.tool.length_m, pad_m=plan_job.tool.pad_m)
        traj, motion = repair_trajectory(traj, workpiece.points_m, scene, tool)  # issue 14: collision-checked motion
        check_trajectory(traj, plan_job.limits)
        check_reachable_path(traj, as_executed=True)
    except StageError as exc:
        exc = _with_mount_hint(exc, scene, plan_job)
        if raise_errors:
            raise exc from None
        msg = " ".join(str(exc).split())
        return Planning(None, {"ok": False, "error": msg}, [f"no trajectory planned: {msg} "
                                                            "(fix the job and run `cadless plan`)"])
    info = {"ok": True, "segments": traj.n_segments, "waypoints": len(traj),
            "contact_waypoints": int(traj.contact.sum()),
            "contact_length_m": round(sum(traj.contact_length_m()), 4),
            "time_s": round(time.perf_counter() - t0, 4), "motion": motion.report.to_json()}
    planning = Planning(traj, info, config_notes + list(motion.notes), motion.joints_rad)
    return with_cycle_time(planning, plan_job) if cycle else planning


def with_cycle_time(planning: Planning, plan_job: Any) -> Planning:
    """``planning`` with the program's estimated cycle time in ``info["cycle_time"]`` (issue 14),
    as it is when it has one or there is no program."""
    if planning.trajectory is None or "cycle_time" in planning.info:
        return planning
    cycle = _cycle_time(planning.trajectory, planning.joints_rad, plan_job)
    return dataclasses.replace(planning, info={**planning.info, "cycle_time": cycle.to_json()})


def _with_mount_hint(exc: Exception, scene: Any, plan_job: Any) -> Exception:
    """``exc`` with why, when the camera collides because its mount reaches the tool's tip."""
    from cadless.robot.collision import CollisionError  # deferred: start-up time of every command
    from cadless.robot.mount import mount_hint

    if not isinstance(exc, CollisionError) or exc.body != "camera" or scene is None:
        return exc
    hint = mount_hint(scene.cam2flange, plan_job.tool.tcp2flange, clearance_m=MOUNT_HINT_CLEARANCE_M)
    return CollisionError(f"{exc}; {hint}", exc.body) if hint else exc


#: A camera housing that ends closer than this behind the TCP's plane explains a camera
#: collision in a contact pass (the default clearance of non-contact moves).
MOUNT_HINT_CLEARANCE_M = 0.010


def _cycle_time(traj: Any, joints_rad: Any, plan_job: Any) -> Any:
    """The program's estimated cycle time (:mod:`cadless.robot.cycletime`; issue 14)."""
    from cadless.robot.cycletime import cycle_time, program_params  # deferred: start-up time of every command
    from cadless.robot.urscript import URScriptConfig

    return cycle_time(traj, joints_rad, program_params(URScriptConfig(), plan_job.limits))


def with_dryrun(planning: Planning, workpiece: Any, scene: Any, plan_job: Any, cfg: Any = None) -> Planning:
    """``planning`` with its checked dry run (``program-dryrun.script``; issue 14), in ``info["dryrun"]``
    too, and a warning when it is not written; as it is when there is no program or
    ``cfg.dryrun`` is off.

    Parameters
    ----------
    planning : Planning
        From :func:`plan_workpiece`.
    workpiece : cadless.surface.PointSet
    scene : cadless.robot.collision.CellScene or None
        The scene the program was checked in.
    plan_job : cadless.toolpath.job.PlanJob
    cfg : cadless.robot.dryrun.DryRunConfig, optional
        ``config.yaml`` ``export`` (default: its defaults).
    """
    from cadless.robot.cellmodel import ToolGeometry  # deferred: start-up time of every command
    from cadless.robot.cycletime import program_params
    from cadless.robot.dryrun import DryRunConfig, dryrun_in_scene
    from cadless.robot.urscript import URScriptConfig

    cfg = (cfg or DryRunConfig()).check()
    if planning.trajectory is None:
        return planning
    if not cfg.dryrun:
        return dataclasses.replace(planning, info={**planning.info, "dryrun": None})
    t0 = time.perf_counter()
    tool = ToolGeometry(plan_job.tool.radius_m, plan_job.tool.length_m, pad_m=plan_job.tool.pad_m)
    dry = dryrun_in_scene(planning.trajectory, workpiece.points_m, scene, tool,
                          program_params(URScriptConfig(), plan_job.limits), plan_job.limits, cfg,
                          program_joints_rad=planning.joints_rad)
    info = {**planning.info, "dryrun": {**dry.to_json(), "time_s": round(time.perf_counter() - t0, 4)}}
    warnings = planning.warnings + ([] if dry.problem is None else [f"no dry run written: {dry.problem}"])
    return dataclasses.replace(planning, info=info, warnings=warnings, dryrun=dry)


def planning_files(planning: Planning) -> tuple[str, ...]:
    """The files of a plan: ``trajectory.json``, ``program.script`` and, when its check passed,
    ``program-dryrun.script`` (none if planning failed)."""
    if planning.trajectory is None:
        return ()
    from cadless.robot.exporters import DRYRUN_FILE, RUN_EXPORTS  # deferred: start-up time of every command

    dry = planning.dryrun
    return RUN_EXPORTS + ((DRYRUN_FILE,) if dry is not None and dry.trajectory is not None else ())


def export_planning(folder: Path, planning: Planning, plan_job: Any, names: tuple[str, ...] | None = None
                    ) -> list[Path]:
    """Write the files of the plan (:func:`planning_files`, or those of them in ``names``) into ``folder``."""
    names = tuple(n for n in planning_files(planning) if names is None or n in names)
    if not names:
        return []
    from cadless.robot.exporters import ExportContext, export  # deferred: start-up time of every command

    return export(planning.trajectory, folder, names,
                  ctx=ExportContext(limits=plan_job.limits, dryrun=planning.dryrun))


#: What ``cadless plan`` writes into a run folder (the rest of the folder is kept as it is;
#: a dry run of the old program is not).
PLAN_FILES = ("trajectory.json", "program.script", "program-dryrun.script", "config.yaml", "metrics.json",
              "report.html")


def replan(out: str | os.PathLike, job: Any = None, overwrite: bool = False,
           allow: tuple[str, ...] = ()) -> Planning:
    """Re-plan a finished run folder (``cadless plan OUT --job JOB.yaml``) without fusing again.

    Reads ``OUT/workpiece.ply``, plans ``job`` (default: the job in ``OUT/config.yaml``),
    and replaces ``trajectory.json`` and ``program.script``; ``config.yaml`` gets the new
    job, ``metrics.json`` the new planning time and summary (the touch-stop and force
    figures of the old program set aside under ``previous_program``) and ``report.html``
    the new path. The five files change as
    one set: a copy of the folder (hard links to its other files) gets the new ones and is
    swapped in atomically (:mod:`cadless.outdir`), so a killed ``plan`` leaves the old set
    or the new one.

    Parameters
    ----------
    out : path
        A finished run folder.
    job : cadless.config.Job, optional
    overwrite : bool
        Replace an existing program (``--overwrite``); otherwise a folder that has
        ``trajectory.json`` or ``program.script`` is refused.
    allow : tuple of str
        Plausibility checks to override (``--allow-implausible``).

    Raises
    ------
    InputError
        If the folder is not a finished run (no ``workpiece.ply`` / ``config.yaml``), holds
        a program and ``overwrite`` is False, or its ``metrics.json`` is unreadable.
    CadlessError
        Planning errors (empty selection, unreachable, refused by the safety limits or the
        plausibility checks).
    """
    from cadless import o3d_adapter  # deferred: start-up time of every command
    from cadless.config import load_run_config
    from cadless.jsonio import read_json

    folder = Path(out).absolute()
    if folder.parent.is_dir():
        clean_stale(folder)  # what a killed plan or run left beside the folder
    for name in ("workpiece.ply", "config.yaml"):
        if not (folder / name).is_file():
            raise InputError(f"{folder}: not a finished run folder ({name} missing); run `cadless run` first")
    existing = [n for n in ("trajectory.json", "program.script") if (folder / n).exists()]
    if existing and not overwrite:
        raise InputError(f"{folder}: holds {' and '.join(existing)}; pass --overwrite to replace them")
    plaus = Plausibility(allow)
    cfg = load_run_config(folder / "config.yaml")
    if job is not None:
        cfg = dataclasses.replace(cfg, job=job)
    plan_job = cfg.job.plan_job()
    has_metrics = (folder / "metrics.json").exists()
    metrics = read_json(folder / "metrics.json") if has_metrics else None
    if has_metrics and not isinstance(metrics, dict):
        raise InputError(f"{folder / 'metrics.json'}: expected a JSON object")
    workpiece = _check_workpiece(o3d_adapter.read_points(folder / "workpiece.ply"), folder / "workpiece.ply")
    table = _table_from_metrics(metrics, folder)
    scene = _replan_scene(folder, table, metrics, cfg.job.keep_out)
    planning = plan_workpiece(workpiece, plan_job, raise_errors=True, scene=scene)
    plaus.enforce(_below_table(planning.trajectory, table, cfg))
    planning = with_dryrun(planning, workpiece, scene, plan_job, cfg.export)
    from cadless.gaps.stage import gap_warnings, replan_gaps  # deferred: Open3D is imported while frames decode
    from cadless.gaps.store import GAP_FILES, read_gaps_json, write_gaps  # deferred: as above

    gaps = replan_gaps(folder, cfg, table)  # issue 15: holes in the new job's work area
    gap_warn = gap_warnings(gaps)
    with atomic_output_dir(folder, overwrite=True) as tmp:
        link_tree(folder, tmp, skip=set(PLAN_FILES) | (set(GAP_FILES) if gaps else set()))
        export_planning(tmp, planning, plan_job)
        write_gaps(tmp, gaps, {"scan": read_gaps_json(folder).get("scan")} if gaps else None)
        (tmp / "config.yaml").write_text(cfg.to_yaml())
        if metrics is not None:
            m = _replanned_metrics(metrics, planning, plaus, gap_warn, gaps)
            (tmp / "metrics.json").write_text(json.dumps(m, indent=1))
        from cadless.report import refresh_report  # the report shows the new path (issue 16)

        refresh_report(tmp)
    return dataclasses.replace(planning, warnings=planning.warnings + gap_warn + plaus.warnings)


def _replanned_metrics(metrics: dict[str, Any], planning: Any, plaus: Any, gap_warn: list[str],
                       gaps: Any) -> dict[str, Any]:
    """``metrics.json`` after ``cadless plan``: the new planning, plausibility, warnings and gaps."""
    m = dict(metrics)
    timings = m.get("timings_s") if isinstance(m.get("timings_s"), dict) else {}
    m["timings_s"] = {**timings, "planning": planning.info["time_s"],
                      "dryrun": (planning.info.get("dryrun") or {}).get("time_s", 0.0)}
    m["planning"] = planning.info
    m["cycle_time_s"] = program_cycle_time_s(planning.info)
    m["plausibility"] = {**(m.get("plausibility") if isinstance(m.get("plausibility"), dict) else {}),
                         **plaus.to_json()}
    warnings = m.get("warnings") if isinstance(m.get("warnings"), list) else []
    m["warnings"] = [w for w in warnings if not str(w).startswith(("no trajectory planned", "the job's work area"))] \
        + gap_warn + plaus.warnings
    if gaps is not None:
        m["gaps"] = {"file": "gaps.json", **gaps.totals}
    _set_aside_evaluation(m)
    return m


def _cell_scene(table: Any, model: Any, scan: Any, keep_out: tuple = ()) -> Any:
    """The collision scene of planning (issue 14): the table plane, the fused model's vertices
    (``model.vertices_m``; or a (N, 3) array), the camera of the scan (``scan.cam2flange``; or a
    matrix), the job's ``cell.keep_out`` boxes (AxisBox)."""
    from cadless.robot.collision import CellScene  # deferred: start-up time of every command

    plane = None if table is None else np.r_[table.normal, table.offset_m]
    points = getattr(model, "vertices_m", model)
    cam2flange = getattr(scan, "cam2flange", scan)
    boxes = np.array([[b.min_m, b.max_m] for b in keep_out]).reshape(-1, 2, 3) if keep_out else None
    return CellScene(plane, None if points is None else np.asarray(points), cam2flange, boxes)


def _replan_scene(folder: Path, table: Any, metrics: dict[str, Any] | None, keep_out: tuple = ()) -> Any:
    """The collision scene of a finished run: its table, ``model.ply`` and the scan's camera."""
    from cadless import o3d_adapter  # deferred: start-up time of every command
    from cadless.errors import CadlessError
    from cadless.geometry import check_transform
    from cadless.jsonio import read_json

    points = None
    if (folder / "model.ply").is_file():
        points = o3d_adapter.read_points(folder / "model.ply").points_m
    cam2flange = None
    scan_json = Path(str((metrics or {}).get("scan", ""))) / "scan.json"
    if scan_json.is_file():
        try:
            cam2flange = check_transform(read_json(scan_json, "scan.json").get("cam2flange"), "cam2flange")
        except (CadlessError, AttributeError):
            cam2flange = None   # the scan moved or changed: plan without the camera
    return _cell_scene(table, points, cam2flange, keep_out)


def _check_workpiece(workpiece: Any, path: Path) -> Any:
    """The workpiece read back from a run folder, refused if it cannot be one (a damaged file).

    Raises
    ------
    InputError
        Fewer than 3 points, non-finite positions or normals, or points farther than 10 m
        from the base (no robot cell is that large; a truncated PLY reads as garbage).
    """
    p, n = workpiece.points_m, workpiece.normals
    if len(p) < 3 or not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))) or np.abs(p).max() > 10.0:
        raise InputError(f"{path}: not a workpiece point cloud ({len(p)} points, non-finite or far outside "
                         "the cell; a damaged file? run `cadless run` again)")
    return workpiece


def _table_from_metrics(metrics: dict[str, Any] | None, folder: Path) -> Any:
    """The table plane a run recorded in ``metrics.json`` (``table_plane``), or None."""
    from cadless.segment.table import Plane  # deferred: start-up time of every command

    t = (metrics or {}).get("table_plane")
    if not isinstance(t, dict):
        return None
    try:
        normal = np.asarray(t["normal"], dtype=np.float64).reshape(3)
        offset = float(t["offset_m"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{folder / 'metrics.json'} table_plane: expected normal (3 numbers) and offset_m") from None
    if not (np.all(np.isfinite(normal)) and np.isfinite(offset) and np.linalg.norm(normal) > 0):
        raise InputError(f"{folder / 'metrics.json'} table_plane: not finite")
    return Plane(normal / np.linalg.norm(normal), offset, int(t.get("inliers", 0) or 0))


#: metrics.json figures that measured a program; a new plan sets them aside under
#: ``previous_program`` (``cadless evaluate`` measures the new one).
PROGRAM_METRICS = ("trajectory_accuracy", "force")


def _set_aside_evaluation(metrics: dict[str, Any]) -> None:
    old = {k: metrics.pop(k) for k in PROGRAM_METRICS if k in metrics}
    if old:
        metrics["previous_program"] = old
        metrics.setdefault("warnings", []).append(
            "re-planned after evaluation: touch-stop and force figures of the new program are not measured yet "
            "(run `cadless evaluate` again); the old ones are in metrics.json previous_program")
