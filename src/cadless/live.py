"""A scan fused while it is taken: frames in, frame by frame; the run folder right after the last.

:class:`LiveRun` receives the frames of one scan as the robot takes them (``cadless serve``,
``cadless capture --serve``). Each frame is decoded, stored in the run's temporary folder
under ``scan/`` (so the run folder holds the scan it came from), posed and fused at once in
a worker thread, so that after the last frame only its own fusion, the surface extraction,
planning and the outputs remain (:func:`cadless.pipeline.finish_run`, the same code as
``cadless run``).

The working volume and the fusion defaults (:class:`cadless.pipeline.VolumeDecision`) are
decided from the first views: once ``settle_views`` (3) frames are in and their optical axes
spread by ``SETTLE_ANGLE_DEG`` (or a quarter of the frames the header announces), and again
each time the frames have doubled (not on the last frame announced, nor past the first half
of a long sweep). A decision sees exactly the frames up to its point, never the ones that
arrived meanwhile, so the result depends on the frames alone, not on timing. A new decision
whose voxel blocks the TSDF already holds (same grid) keeps it; otherwise the TSDF is fused
again from the frames so far, during the acquisition. On the 8-view box the model fused
under an early decision is within 0.002 mm mean (99 % of the vertices identical) of the one
fused under all eight (docs/serve.md); ``exact=True`` makes the last decision from all
frames instead and re-fuses if it differs, which gives the batch run's files bitwise.

Only robot poses are incremental: a scan whose pose source needs every frame at once
(``odometry``, ``hybrid``, ``auto`` which picks hybrid on most robot scans) runs the batch
pipeline on the frames in memory after the last frame (:func:`cadless.pipeline.run_stages`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from cadless.config import RunConfig
from cadless.errors import InputError, ScanFormatError
from cadless.geometry import check_transform
from cadless.outdir import atomic_output_dir, check_overwrite
from cadless.camera import CameraIntrinsics
from cadless.pipeline import (VOLUME_MAX_VIEWS, FrameFusion, PosedFrames, RunContext, _fusion_errors, decide_volume,
                              extraction_stage, finish_run, planning_stage, run_stages, view_findings)
from cadless.plausibility import ViewPairs, view_subset
from cadless.poses.source import PoseResult
from cadless.scan.folder import FORMAT, VERSION, Scan, ScanFrame, read_scan

log = logging.getLogger(__name__)

#: Views the first decision of the working volume waits for.
SETTLE_VIEWS = 3
#: ... and the spread of their optical axes: views this far apart converge on the part
#: (stop-and-go views of the papers' path are ~45 deg apart; a continuous sweep gets there
#: after a tenth of its frames).
SETTLE_ANGLE_DEG = 30.0
#: Speculate (extract and plan the model of the first N - 1 frames while frame N comes) only
#: when the frames arrive at least this far apart (s): the speculation costs ~0.6 s of CPU
#: on the 8-view 1280x720 box (mesh 0.09, workpiece 0.19, plan 0.26, dry run 0.21, measured;
#: docs/serve.md), the stop-and-go views of the papers' path are 1.5-2 s apart, and a
#: continuous sweep's next frame (33 ms at 30 fps) would only find it competing for the cores.
SPECULATE_MIN_INTERVAL_S = 1.0


@dataclasses.dataclass(frozen=True)
class LiveFrame:
    """One received frame, decoded: (H, W, 3) uint8 RGB, (H, W) uint16 depth, its flange pose, its
    ``time_s`` (the scan's clock) and when it arrived (``time.perf_counter``, s)."""

    color: np.ndarray
    depth: np.ndarray
    flange2base: np.ndarray | None
    time_s: float | None
    arrived_s: float = 0.0


class MemoryFrames:
    """Frames already decoded, with the interface of :class:`cadless.scan.folder.FrameLoader`."""

    def __init__(self, scan: Scan, colors: list[np.ndarray], depths: list[np.ndarray]):
        self.scan, self._colors, self._depths = scan, colors, depths
        self.elapsed_s = 0.0

    def lazy(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return self._colors, self._depths

    def depths(self) -> list[np.ndarray]:
        return self._depths

    def result(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return self._colors, self._depths


def decode_png(data: bytes, what: str, depth: bool) -> np.ndarray:
    """A PNG image from its bytes: (H, W) uint16 depth or (H, W, 3) uint8 RGB.

    Raises
    ------
    InputError
        If ``data`` is not a PNG of that kind.
    """
    import cv2  # deferred: OpenCV's import is start-up time for every command that loads this module

    if not data.startswith(b"\x89PNG"):
        raise InputError(f"{what}: not a PNG image")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{what}: the PNG does not decode")
    if depth:
        if img.dtype != np.uint16 or img.ndim != 2:
            raise InputError(f"{what}: depth must be a 16-bit single-channel PNG, got {img.dtype} {img.shape}")
        return img
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(f"{what}: colour must be an 8-bit RGB PNG, got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img[..., 2::-1])


class LiveRun:
    """One scan received frame by frame and fused as it comes (see the module docstring).

    Parameters
    ----------
    out : path
        The run folder to write (contracts section 3, plus ``scan/``: the scan received).
    header : dict
        ``scan.json`` without ``frames`` (contracts section 1): ``camera``, ``cam2flange``,
        ``robot``, any other fields (kept in the scan's ``scan.json``).
    cfg : RunConfig
    overwrite : bool
        Replace an existing non-empty ``out``.
    allow : tuple of str
        Plausibility checks to override.
    settle_views : int
        Frames the first decision of the working volume waits for.
    exact : bool
        Decide the volume again from all frames after the last one and re-fuse if it
        changed: the batch run's files, bitwise, at the cost of a full fusion at the end.

    Raises
    ------
    InputError
        If the header is not a scan header or ``out`` exists (and not ``overwrite``).
    """

    def __init__(self, out: str | Any, header: dict[str, Any], cfg: RunConfig = RunConfig(), overwrite: bool = False,
                 allow: tuple[str, ...] = (), settle_views: int = SETTLE_VIEWS, exact: bool = False):
        self.cfg = cfg.check()
        self.out = check_overwrite(Path(out).absolute(), overwrite)
        self.header = _check_header(header)
        self.camera = CameraIntrinsics.from_json(self.header["camera"], "scan camera")
        cam2flange = self.header.get("cam2flange")
        self.cam2flange = np.eye(4) if cam2flange is None else check_transform(cam2flange, "scan cam2flange")
        self.settle_views, self.exact = max(1, int(settle_views)), exact
        self.allow = tuple(allow)
        self.ctx = RunContext(self.cfg, allow)  # validates the job before any frame
        self.incremental = self.cfg.poses == "robot"
        self.expected = _expected_frames(self.header)
        self.frames: list[LiveFrame] = []
        self._entries: list[dict[str, Any]] = []
        self._outdir = atomic_output_dir(self.out, overwrite=overwrite)
        self.tmp = self._outdir.__enter__()
        (self.tmp / "scan" / "color").mkdir(parents=True)
        (self.tmp / "scan" / "depth").mkdir()
        self._fuser = _Fuser(self) if self.incremental else None
        self.finished = False

    # -------------------------------------------------------------------- receiving

    def add_frame(self, color_png: bytes, depth_png: bytes, meta: dict[str, Any]) -> int:
        """Store, pose and (in the worker) fuse one frame; returns its index.

        Parameters
        ----------
        color_png, depth_png : bytes
            PNG files: 8-bit RGB and 16-bit depth in the header's ``depth_scale`` units,
            pixel-aligned, the header's size.
        meta : dict
            ``flange2base`` (4x4, base frame, metres; may be absent on frames after the first
            for an odometry scan), ``time_s``; other keys are kept in ``scan.json``.

        Raises
        ------
        InputError
            A frame that is not a PNG pair of the camera's size, or a bad ``flange2base``.
        """
        if self.finished:
            raise InputError("the scan is finished; it takes no more frames")
        i = len(self.frames)
        where = f"frame {i}"
        color = decode_png(color_png, f"{where} color", depth=False)
        depth = decode_png(depth_png, f"{where} depth", depth=True)
        cam = self.camera
        for name, img in (("color", color), ("depth", depth)):
            if img.shape[:2] != (cam.height, cam.width):
                raise InputError(f"{where} {name}: {img.shape[1]}x{img.shape[0]}, the camera is {cam.width}x{cam.height}")
        entry = _frame_entry(meta, i)
        if self._fuser is not None and entry.get("flange2base") is None:
            raise InputError(f"{where} meta: flange2base missing (pose source robot needs it on every frame)")
        (self.tmp / "scan" / entry["color"]).write_bytes(color_png)
        (self.tmp / "scan" / entry["depth"]).write_bytes(depth_png)
        f2b = None if entry.get("flange2base") is None else np.asarray(entry["flange2base"], np.float64)
        self.frames.append(LiveFrame(color, depth, f2b, entry.get("time_s"), time.perf_counter()))
        self._entries.append(entry)
        if self._fuser is not None:
            self._fuser.submit(i)
        return i

    # -------------------------------------------------------------------- finishing

    def finish(self) -> Any:
        """Fuse what is left, extract, plan and write the run folder; returns the RunResult.

        On an error nothing is left at ``out`` (the temporary folder is removed) and the
        error is raised.
        """
        if self.finished:
            raise InputError("the scan is already finished")
        self.finished = True
        t0 = time.perf_counter()
        try:
            if not self.frames:
                raise ScanFormatError(f"{self.out}: the scan received no frame")
            scan = self._write_scan()
            if self._fuser is not None:
                result = self._fuser.finish(scan, t0)
            else:
                result = self._batch(scan, t0)
        except BaseException as exc:
            if self._fuser is not None:
                self._fuser.stop()
            self._outdir.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._outdir.__exit__(None, None, None)
        return result

    def abort(self) -> None:
        """Drop the scan: nothing is written."""
        if self._fuser is not None:
            self._fuser.stop()
        if not self.finished:
            self.finished = True
            err = InputError("aborted")
            self._outdir.__exit__(InputError, err, None)

    def _write_scan(self) -> Scan:
        """``scan/scan.json`` of the frames received, read back as the batch run reads it."""
        doc = {"format": FORMAT, "version": VERSION, **{k: v for k, v in self.header.items()
                                                         if k not in ("format", "version", "frames")}}
        doc["frames"] = self._entries
        (self.tmp / "scan" / "scan.json").write_text(json.dumps(doc, indent=1))
        scan = read_scan(self.tmp / "scan")
        return dataclasses.replace(scan, root=self.out / "scan")  # where it will be once swapped in

    def _batch(self, scan: Scan, t0: float) -> Any:
        """The batch pipeline on the frames in memory (pose sources that need them all)."""
        loader = MemoryFrames(scan, [f.color for f in self.frames], [f.depth for f in self.frames])
        live = {"incremental": False, "reason": f"pose source {self.cfg.poses} needs every frame: the batch "
                "pipeline ran after the last frame", "frames": len(self.frames), "started_s": t0}
        res = run_stages(self.ctx, loader, self.out, True, into=self.tmp, live=live)
        return res


def _check_header(header: Any) -> dict[str, Any]:
    if not isinstance(header, dict):
        raise InputError("scan: expected the scan.json header (a JSON object)")
    if "camera" not in header:
        raise InputError("scan: the header has no camera")
    if header.get("frames"):
        raise InputError("scan: a live scan's header carries no frames (post them to /scans/{id}/frames)")
    version = header.get("version", VERSION)
    if version != VERSION:
        raise InputError(f"scan version: expected {VERSION}, got {version!r}")
    return dict(header)


def _expected_frames(header: dict[str, Any]) -> int | None:
    """The frames the scan will have, if its header says (``acquisition.views`` / ``frames``)."""
    acq = header.get("acquisition")
    if isinstance(acq, dict):
        for key in ("views", "frames"):
            v = acq.get(key)
            if isinstance(v, int) and not isinstance(v, bool) and v > 0:
                return v
    return None


def _frame_entry(meta: Any, i: int) -> dict[str, Any]:
    """The frame's ``scan.json`` entry from its ``meta`` (paths set here)."""
    if not isinstance(meta, dict):
        raise InputError(f"frame {i} meta: expected a JSON object with flange2base and time_s")
    entry = {k: v for k, v in meta.items() if k not in ("color", "depth")}
    entry["color"], entry["depth"] = f"color/{i:06d}.png", f"depth/{i:06d}.png"
    if entry.get("flange2base") is not None:
        entry["flange2base"] = check_transform(entry["flange2base"], f"frame {i} meta flange2base").tolist()
    t = entry.get("time_s")
    if t is not None and not (isinstance(t, (int, float)) and np.isfinite(t)):
        raise InputError(f"frame {i} meta time_s: expected seconds (a number), got {t!r}")
    return entry


class _Fuser:
    """The worker thread of a robot-pose live run: poses, volume decisions and fusion per frame."""

    def __init__(self, run: LiveRun):
        self.run = run
        self.jobs: queue.Queue[int | None] = queue.Queue()
        self.fusion: Any = None
        self.fused = 0                     # frames integrated into self.fusion
        self.decided_at = 0                # frames the current decision saw
        self.rebuilds = 0
        self.decisions = 0
        self.latest: Any = None            # the last decision (its volume is the extraction's)
        self.speculation: Speculation | None = None
        # The view-agreement check's views (those it picks of the frames announced), their
        # pairs measured as they arrive: after the last frame only its own pairs remain.
        cfg = run.cfg.plausibility
        self.view_sub = set() if run.expected is None else set(view_subset(run.expected, cfg.view_max_views).tolist())
        self.views = ViewPairs(run.camera, cfg.view_samples)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._loop, name="cadless-live-fuse", daemon=True)
        self.thread.start()

    def submit(self, index: int) -> None:
        self.jobs.put(index)

    def stop(self) -> None:
        self.jobs.put(None)

    def _loop(self) -> None:
        while True:
            i = self.jobs.get()
            if i is None:
                return
            if self.error is None:
                try:
                    self._handle(i + 1)
                except BaseException as exc:  # noqa: BLE001 - kept and raised by finish()
                    self.error = exc

    def _handle(self, n: int) -> None:
        """Frame ``n - 1`` is in: decide on the first ``n`` frames if ``n`` is a decision point,
        then fuse up to it. Only ``n`` counts, never how many frames have arrived meanwhile:
        the result depends on the frames alone, not on timing. Then its view is added to the
        view checks' (its pairs measured, except the last frame's: the check measures those on
        the other core while the model is extracted)."""
        self._fuse(n)
        if n - 1 in self.view_sub:
            self.views.add(self.run.frames[n - 1].depth, self._cam2base(n)[n - 1], measure=n != self.run.expected)

    def _fuse(self, n: int) -> None:
        if self.fusion is None:
            if self._settled(n):
                self._decide(n)
                self._integrate_upto(n)
            return
        if self._decision_point(n):
            self._decide(n)
        self._integrate_upto(n)
        if self._speculate_at(n):
            self.speculation = Speculation(self, n)

    def _decision_point(self, n: int) -> bool:
        """Decide again when the frames have doubled since the last decision, unless it is the
        last frame announced (nothing after it could use it), or past the first half of a
        long sweep (a re-fusion there would still run after the last frame)."""
        expected = self.run.expected
        if n != 2 * self.decided_at:
            return False
        if expected is None:
            return True
        return n < expected and (n <= VOLUME_MAX_VIEWS or 2 * n <= expected)

    def _speculate_at(self, n: int) -> bool:
        """Whether to extract and plan the first ``n`` frames while the last one comes: ``n`` is one
        short of the frames announced and the last two arrived ``SPECULATE_MIN_INTERVAL_S`` apart
        (the wall clock's, not ``time_s``: the idle time before the next frame is what the
        speculation uses; a recorded scan replayed at full speed gives it none)."""
        run = self.run
        if run.expected is None or n != run.expected - 1 or n < 2 or self.fusion is None:
            return False
        return run.frames[n - 1].arrived_s - run.frames[n - 2].arrived_s >= SPECULATE_MIN_INTERVAL_S

    def _settled(self, n: int) -> bool:
        """Enough views for a first decision: ``settle_views`` frames whose optical axes spread by
        ``SETTLE_ANGLE_DEG`` (where they converge is then defined), or a quarter of the scan."""
        run = self.run
        if n < run.settle_views:
            return False
        if run.expected is not None and 4 * n >= run.expected:
            return True
        axes = self._cam2base(n)[:, :3, 2]
        return float(np.degrees(np.arccos(np.clip((axes @ axes.T).min(), -1.0, 1.0)))) >= SETTLE_ANGLE_DEG

    def _cam2base(self, n: int) -> np.ndarray:
        return np.stack([f.flange2base for f in self.run.frames[:n]]) @ self.run.cam2flange

    def _posed(self, scan: Scan, n: int) -> Any:
        frames = self.run.frames[:n]
        poses = PoseResult(self._cam2base(n), tuple(range(n)), {}, used="robot")
        return PosedFrames(scan, poses, [f.color for f in frames], [f.depth for f in frames])

    def _partial_scan(self, n: int) -> Scan:
        run = self.run
        frames = tuple(ScanFrame(i, Path(), Path(), f.time_s, f.flange2base) for i, f in enumerate(run.frames[:n]))
        robot = run.header.get("robot")
        return Scan(run.out / "scan", run.camera, run.cam2flange, frames,
                    robot.get("model") if isinstance(robot, dict) else None,
                    {k: v for k, v in run.header.items() if k not in ("format", "version", "camera", "cam2flange",
                                                                      "robot", "frames")})

    def _decide(self, n: int, exact: bool = False) -> None:
        """A volume decision from the first ``n`` frames; a new TSDF if it needs one (``exact``:
        unless it is the same decision)."""
        ctx = RunContext(self.run.cfg)  # a fresh one: the same frames decide as the batch run does
        decision = decide_volume(ctx, self._posed(self._partial_scan(n), n))
        self.decisions += 1
        self.decided_at = n
        self.latest = decision
        if self.fusion is not None:
            keep = _same(self.fusion.decision, decision) if exact else _covers(self.fusion.decision, decision)
            if keep:
                return
            self.rebuilds += 1
            log.info("live: the working volume changed with frame %d; fusing the %d frames again", n - 1, self.fused)
        self.fusion = FrameFusion(self.run.camera, decision, self.run.ctx.observer)
        self.fused = 0

    def _integrate_upto(self, n: int) -> None:
        cam2base = self._cam2base(n)
        while self.fused < n:
            i = self.fused
            f = self.run.frames[i]
            self.fusion.add(i, f.color, f.depth, cam2base[i])
            self.fused += 1

    def _views_of(self, posed: PosedFrames) -> ViewPairs | None:
        """The views measured while receiving, if they are those the check picks of the frames
        received, with the very poses and depths (else the check measures them all now)."""
        sub = view_subset(len(posed.depths), self.run.cfg.plausibility.view_max_views)
        v = self.views
        if len(v.z) != len(sub) or set(sub.tolist()) != self.view_sub:
            return None
        same = all(np.array_equal(v.cam2base[a], posed.cam2base[k]) for a, k in enumerate(sub))
        return v if same else None

    def finish(self, scan: Scan, t0: float) -> Any:
        """After the last frame: wait for the worker, then the stages that remain."""
        run, ctx = self.run, self.run.ctx
        self.stop()
        self.thread.join()
        if self.error is not None:
            raise self.error
        n = len(run.frames)
        waited_s = time.perf_counter() - t0
        spec, self.speculation = self.speculation, None
        with ctx.timer.stage("fusion"), _fusion_errors():
            if self.fusion is None or (run.exact and self.decided_at < n):
                self._decide(n, exact=run.exact)  # fewer frames than settle_views, or exact: from all frames
            if run.exact and not _same(self.fusion.decision, self.latest):
                self.fusion = FrameFusion(run.camera, self.latest, ctx.observer)
                self.fused, self.rebuilds = 0, self.rebuilds + 1
            self._integrate_upto(n)
            model = self.fusion.extract()
        posed = self._posed(scan, n)
        reuse, spec_doc = (None, None) if spec is None else spec.reusable(model, self.latest, posed.cam2base)
        # The view checks run on the other core while the workpiece is extracted and planned
        # (Open3D and numpy release the GIL); they are enforced before anything is written.
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cadless-live-checks")
        checks = pool.submit(view_findings, posed.cam2base, scan, posed.depths, posed.poses.frames, ctx.cfg,
                             self._views_of(posed))
        pool.shutdown(wait=False)
        # The TSDF holds every block of the last decision's volume (_covers); its volume crops the part.
        decision = self.latest
        ctx.cfg = dataclasses.replace(ctx.cfg, fusion=decision.fusion,
                                      extraction=dataclasses.replace(ctx.cfg.extraction, mode=decision.choice.mode))
        ctx.observer.working_volume(decision.area, decision.source)
        live = {"incremental": True, "frames": n, "decided_from_frames": decision.views,
                "fused_under_decision_from_frames": self.fusion.decision.views,
                "decisions": self.decisions, "rebuilds": self.rebuilds, "exact": run.exact,
                "wait_for_fusion_s": round(waited_s, 4), "speculation": spec_doc, "started_s": t0}
        return finish_run(ctx, run.out, True, posed, decision, self.fusion.volume, model, live, into=run.tmp,
                          view_checks=checks, reuse=reuse)


class Speculation:
    """The workpiece and the plan of the model of the first ``n`` frames, made while the last frame comes.

    Started by the worker once frame ``n - 1`` is fused (:meth:`_Fuser._speculate_at`): the
    model is extracted there (before the next frame changes the TSDF), the workpiece,
    the plan and its dry run on a thread of their own, in a run context of their own (the
    same configuration and seed as the run's, so the same model gives the same files).
    :meth:`reusable` says after the last frame whether they are the run's: only when the
    last frame left the model bitwise as it was. A model that moved at all is planned again:
    on the 8-view box the last view moves 68 % of the workpiece's points (the TSDF averages
    every view that sees the surface) and the plan made without it is 0.013 mm mean, 0.043 mm
    max from the one with it (docs/serve.md), beyond the 0.01 mm a reused plan may differ by.
    """

    def __init__(self, fuser: _Fuser, n: int):
        run = fuser.run
        self.n, self.decision, self.fusion = n, fuser.latest, fuser.fusion
        self.cfg = dataclasses.replace(run.cfg, fusion=self.decision.fusion, extraction=dataclasses.replace(
            run.cfg.extraction, mode=self.decision.choice.mode))
        self.posed = fuser._posed(fuser._partial_scan(n), n)
        self.allow = run.allow
        self.extraction: Any = None
        self.planning: Any = None
        self.error: str | None = None
        self.time_s: float | None = None
        self.cancel = threading.Event()
        self.done = threading.Event()
        try:
            self.model = fuser.fusion.extract()
        except Exception as exc:  # noqa: BLE001 - no surface yet, say: the last frame may bring it
            self.model, self.error = None, " ".join(f"{type(exc).__name__}: {exc}".split())
            self.done.set()
            return
        threading.Thread(target=self._run, name="cadless-live-speculate", daemon=True).start()

    def _run(self) -> None:
        t0 = time.perf_counter()
        try:
            ctx = RunContext(self.cfg, self.allow)
            ext = extraction_stage(ctx, self.posed, self.decision, self.model)
            if not self.cancel.is_set():
                self.planning = planning_stage(ctx, self.posed.scan, ext, self.model)
                self.extraction = ext.result
        except Exception as exc:  # noqa: BLE001 - the final run meets the same error and reports it
            self.error = " ".join(f"{type(exc).__name__}: {exc}".split())
        finally:
            self.time_s = round(time.perf_counter() - t0, 4)
            self.done.set()

    def reusable(self, model: Any, decision: Any, cam2base: np.ndarray) -> tuple[Speculation | None, dict[str, Any]]:
        """``(self, doc)`` if the run's final ``model`` is the one speculated on, else ``(None, doc)``;
        ``doc`` is ``metrics.json`` ``live.speculation`` (``frames``, ``reused``, ``reason``).

        Reused only when the speculation is done (never waited for), the volume decision is
        the same (:func:`_same`), the model is bitwise identical (vertices, normals, colours,
        triangles), and the table plane's side towards the cameras is the same with the last
        viewpoint (the one input of the extraction the last frame adds besides its depth).
        """
        why = self._refusal(model, decision, cam2base)
        if why is not None:
            self.cancel.set()
        doc = {"frames": self.n, "reused": why is None, "reason": why or "the last frame left the model bitwise "
               "as it was: its workpiece and plan are the run's", "time_s": self.time_s}
        return (self if why is None else None), doc

    def _refusal(self, model: Any, decision: Any, cam2base: np.ndarray) -> str | None:
        if not self.done.is_set():
            return "the speculation was still running at the last frame"
        if self.error is not None:
            return f"the speculation failed: {self.error}"
        if not _same(decision, self.decision):  # (exact: decided again from every frame)
            return "the working volume decided from every frame is another one"
        changed = _mesh_change(self.model, model)
        if changed is not None:
            return f"the last frame changed the model ({changed})"
        table = self.extraction.table
        if table is not None and not np.median(cam2base[:, :3, 3] @ table.normal + table.offset_m) > 0:
            return "the last viewpoint changes the side of the table plane the cameras are on"
        return None


def _mesh_change(a: Any, b: Any) -> str | None:
    """None if meshes ``a`` and ``b`` are bitwise identical, else what differs."""
    if len(a.vertices_m) != len(b.vertices_m) or len(a.triangles) != len(b.triangles):
        return f"{len(a.vertices_m)} -> {len(b.vertices_m)} vertices"
    moved = int(np.any(a.vertices_m != b.vertices_m, axis=1).sum())
    if moved:
        return f"{moved} of {len(a.vertices_m)} vertices moved"
    same = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("normals", "colors", "triangles"))
    return None if same else "normals, colours or triangles"


def _covers(current: Any, new: Any) -> bool:
    """Whether the TSDF of decision ``current`` serves decision ``new``: the same voxel grid, the
    same extraction mode, and every voxel block of the new volume among the current one's."""
    a, b = current.fusion, new.fusion
    if (a.voxel_size_m, a.block_resolution, a.trunc_voxel_multiplier, current.choice.mode) != \
            (b.voxel_size_m, b.block_resolution, b.trunc_voxel_multiplier, new.choice.mode):
        return False
    block_m = a.voxel_size_m * a.block_resolution
    lo_a, hi_a = np.floor(current.area.min_m / block_m), np.floor(current.area.max_m / block_m)
    lo_b, hi_b = np.floor(new.area.min_m / block_m), np.floor(new.area.max_m / block_m)
    return bool(np.all(lo_a <= lo_b) and np.all(hi_b <= hi_a))


def _same(a: Any, b: Any) -> bool:
    """Whether two decisions fuse identically (the same volume, mode and fusion configuration)."""
    return (np.array_equal(a.area.min_m, b.area.min_m) and np.array_equal(a.area.max_m, b.area.max_m)
            and a.fusion == b.fusion and a.choice.mode == b.choice.mode)
