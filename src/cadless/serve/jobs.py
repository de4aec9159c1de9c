"""The scans of a cell's service: one at a time, queued, each one's failure its own.

:class:`ScanService` keeps every scan it was given (``receiving``, ``running``, ``done``,
``failed``). A live scan fuses its frames as they arrive (:class:`cadless.live.LiveRun`);
finishing it, and every finished scan folder, is work for the one runner thread, in the
order they were asked for: one scan at a time per cell, the others wait (``queued``). A
scan that fails (bad input, a stage error, even a bug) is marked ``failed`` with its one-line
error, leaves no run folder behind (the outputs are written to a temporary folder and
swapped in only when complete, :mod:`cadless.outdir`), and the service goes on.
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import logging
import os
import queue
import resource
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadless import __version__
from cadless.config import RunConfig, job_from_dict
from cadless.errors import CadlessError, InputError
from cadless.live import LiveRun
from cadless.outdir import check_overwrite
from cadless.pipeline import import_stages, run

log = logging.getLogger(__name__)

STATUSES = ("receiving", "running", "done", "failed")


class UnknownScanError(InputError):
    """No scan has this id (HTTP 404)."""


class ScanStateError(InputError):
    """The scan cannot do that now (frames after finish, ...; HTTP 409)."""


@dataclass
class ScanJob:
    """One scan of the service and what became of it (the ``GET /scans/{id}`` document)."""

    id: str
    out: Path
    kind: str                       # "folder" or "live"
    status: str = "receiving"
    queued: bool = False
    error: str | None = None
    frames: int = 0
    created_s: float = field(default_factory=time.time)
    timings_s: dict[str, float] = field(default_factory=dict)
    live: Any = None                # the LiveRun while receiving
    scan_dir: Path | None = None
    finish_requested_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"id": self.id, "status": self.status, "out": str(self.out), "error": self.error,
                               "timings_s": dict(self.timings_s), "kind": self.kind, "frames": self.frames,
                               "queued": self.queued}
        if self.status == "done":
            doc["program"] = str(self.out / "program.script") if (self.out / "program.script").is_file() else None
            doc["report"] = str(self.out / "report.html")
        return doc


def warm_up() -> None:
    """Import every stage a run needs (Open3D, planning, exporters, the report) once, at the
    service's start, so that no scan pays for it after its last frame."""
    import_stages()
    # Imported here, not at the top, only to load them now rather than at the first scan's end.
    from cadless import plausibility, report  # noqa: F401
    from cadless.report import html  # noqa: F401
    from cadless.robot import exporters, frames, safety  # noqa: F401
    from cadless.toolpath import plan  # noqa: F401


def release_memory() -> None:
    """Give the memory of a finished scan back to the system.

    A scan's frames are decoded in the HTTP threads, fused in its worker and freed in the
    runner: glibc keeps such memory in per-thread arenas, and a service fed over HTTP grew
    by ~15 MB a scan (382 -> 1207 MB over 50 scans of 8 views at 1280x720) while the same
    scans in one thread stayed flat. ``malloc_trim(0)`` returns the free pages of every
    arena; elsewhere than glibc it is skipped.
    """
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _rss_mb() -> float:
    """Resident memory of this process now (Linux /proc), else the peak."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return round(pages * os.sysconf("SC_PAGE_SIZE") / 1e6, 1)
    except (OSError, ValueError, IndexError):
        return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


class ScanService:
    """The scans of one cell (see the module docstring).

    Parameters
    ----------
    cfg : RunConfig
        The defaults of every scan (a request may set ``poses``, ``job``, ``overwrite``).
    allow : tuple of str
        Plausibility checks overridden for every scan.
    exact : bool
        Live scans give the batch run's files bitwise (:class:`cadless.live.LiveRun`).
    """

    def __init__(self, cfg: RunConfig = RunConfig(), allow: tuple[str, ...] = (), exact: bool = False):
        self.cfg, self.allow, self.exact = cfg.check(), tuple(allow), exact
        self.jobs: dict[str, ScanJob] = {}
        self.lock = threading.Lock()
        self.started_s = time.time()
        self._work: queue.Queue[tuple[ScanJob, Callable[[], Any]] | None] = queue.Queue()
        self._runner = threading.Thread(target=self._run_queue, name="cadless-serve-runner", daemon=True)
        self._runner.start()

    # ---------------------------------------------------------------- requests

    def create(self, request: Any) -> ScanJob:
        """``POST /scans``: a finished scan folder (queued now) or a live scan (receiving).

        Raises
        ------
        InputError
            A request without ``out``, with both or neither of ``scan_dir`` and ``scan``, a
            scan folder that does not exist, a bad job or an ``out`` that exists.
        """
        if not isinstance(request, dict):
            raise InputError("POST /scans: expected a JSON object with out and scan_dir or scan")
        if not isinstance(request.get("out"), str) or not request["out"]:
            raise InputError("POST /scans out: expected the run folder to write (a path)")
        if ("scan_dir" in request) == ("scan" in request):
            raise InputError("POST /scans: give either scan_dir (a finished scan folder) or scan (a live scan's header)")
        cfg = self._config(request)
        out = Path(request["out"]).absolute()
        overwrite = request.get("overwrite", False) is True
        with self.lock:
            busy = [j for j in self.jobs.values() if j.out == out and j.status in ("receiving", "running")]
        if busy:
            raise ScanStateError(f"POST /scans out: {out} is being written by scan {busy[0].id}")
        job_id = uuid.uuid4().hex[:12]
        if "scan_dir" in request:
            scan_dir = Path(str(request["scan_dir"])).absolute()
            if not (scan_dir / "scan.json").is_file():
                raise InputError(f"POST /scans scan_dir: {scan_dir} is not a scan folder (no scan.json)")
            check_overwrite(out, overwrite)
            job = ScanJob(job_id, out, "folder", status="running", scan_dir=scan_dir)
            self._add(job)
            self._enqueue(job, lambda: self._run_folder(job, cfg, overwrite))
            return job
        live = LiveRun(out, request["scan"], cfg, overwrite=overwrite, allow=self.allow, exact=self.exact)
        job = ScanJob(job_id, out, "live", live=live)
        self._add(job)
        return job

    def add_frame(self, job_id: str, color_png: bytes, depth_png: bytes, meta: Any) -> int:
        """``POST /scans/{id}/frames``: one frame of a live scan; returns its index."""
        job = self.get(job_id)
        if job.kind != "live" or job.status != "receiving" or job.live is None:
            raise ScanStateError(f"scan {job_id}: not receiving frames (status {job.status}, {job.kind} scan)")
        t0 = time.perf_counter()
        index = job.live.add_frame(color_png, depth_png, meta)
        job.frames = index + 1
        job.timings_s["receive"] = round(job.timings_s.get("receive", 0.0) + time.perf_counter() - t0, 4)
        return index

    def finish(self, job_id: str) -> ScanJob:
        """``POST /scans/{id}/finish``: the last frame is in; the rest of the run is queued."""
        job = self.get(job_id)
        if job.kind != "live" or job.status != "receiving":
            raise ScanStateError(f"scan {job_id}: cannot finish (status {job.status}, {job.kind} scan)")
        job.status = "running"
        job.finish_requested_s = time.perf_counter()
        self._enqueue(job, lambda: self._finish_live(job))
        return job

    def get(self, job_id: str) -> ScanJob:
        with self.lock:
            job = self.jobs.get(job_id)
        if job is None:
            raise UnknownScanError(f"no scan {job_id!r} in this service")
        return job

    def health(self) -> dict[str, Any]:
        """``GET /health``."""
        counts = {s: 0 for s in STATUSES}
        with self.lock:
            for j in self.jobs.values():
                counts[j.status] += 1
        return {"status": "ok", "cadless": __version__, "uptime_s": round(time.time() - self.started_s, 1),
                "scans": counts, "queue": self._work.qsize(), "memory_mb": _rss_mb()}

    def metrics(self) -> dict[str, Any]:
        """``GET /metrics``: counts, memory, and the timings of the scans done."""
        with self.lock:
            done = [j for j in self.jobs.values() if j.status == "done"]
        ready = [j.timings_s["after_finish"] for j in done if "after_finish" in j.timings_s]
        return {**self.health(), "scans_done": len(done),
                "after_finish_s": {"last": ready[-1] if ready else None,
                                   "median": sorted(ready)[len(ready) // 2] if ready else None}}

    def shutdown(self) -> None:
        """Stop the runner after the current scan; live scans still receiving are dropped."""
        with self.lock:
            jobs = list(self.jobs.values())
        for j in jobs:
            if j.status == "receiving" and j.live is not None:
                j.live.abort()
                j.status, j.error = "failed", "the service stopped before the scan was finished"
        self._work.put(None)
        self._runner.join(timeout=60)

    # ---------------------------------------------------------------- the runner

    def _config(self, request: dict[str, Any]) -> RunConfig:
        cfg = self.cfg
        if "poses" in request:
            cfg = dataclasses.replace(cfg, poses=str(request["poses"]))
        if request.get("job") is not None:
            cfg = dataclasses.replace(cfg, job=job_from_dict(request["job"], "POST /scans job"))
        return cfg.check()

    def _add(self, job: ScanJob) -> None:
        with self.lock:
            self.jobs[job.id] = job

    def _enqueue(self, job: ScanJob, work: Callable[[], Any]) -> None:
        job.queued = True
        self._work.put((job, work))

    def _run_queue(self) -> None:
        while True:
            item = self._work.get()
            if item is None:
                return
            job, work = item
            job.queued = False
            t0 = time.perf_counter()
            try:
                work()
                job.status = "done"
            except CadlessError as exc:
                job.status, job.error = "failed", " ".join(str(exc).split())
            except Exception as exc:  # noqa: BLE001 - a bug in one scan must not stop the cell's service
                log.exception("scan %s failed with an internal error", job.id)
                job.status, job.error = "failed", f"internal error: {type(exc).__name__}: {exc}"
            job.timings_s["run"] = round(time.perf_counter() - t0, 4)
            if job.finish_requested_s is not None:
                job.timings_s["after_finish"] = round(time.perf_counter() - job.finish_requested_s, 4)
            job.live = None  # its frames are freed
            release_memory()
            log.info("scan %s %s: %s", job.id, job.status, job.error or job.out)

    def _run_folder(self, job: ScanJob, cfg: RunConfig, overwrite: bool) -> None:
        res = run(job.scan_dir, job.out, cfg, overwrite=overwrite, allow=self.allow)
        job.frames = int(res.metrics.get("frames", 0))
        job.timings_s.update({f"pipeline_{k}": v for k, v in res.metrics["timings_s"].items()
                              if k in ("total", "fusion", "extraction", "planning", "export")})

    def _finish_live(self, job: ScanJob) -> None:
        res = job.live.finish()
        live = res.metrics.get("live") or {}
        if "program_after_last_frame_s" in live:
            job.timings_s["program_written"] = live["program_after_last_frame_s"]
