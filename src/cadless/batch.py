"""``cadless batch SCAN... --out DIR``: many scans, one run folder each, on local processes or Ray.

Each scan runs the whole pipeline (:func:`cadless.pipeline.run`) in a worker of its own
into ``DIR/NAME`` (``NAME``: the scan folder's name, made unique). Local workers are
processes started with ``spawn`` (a fresh interpreter each: no Open3D state or thread
pool is inherited across ``fork``); ``--ray auto|ADDRESS`` sends the same function to a Ray
cluster instead (Ray is an optional extra: ``pip install -e '.[ray]'``), ``--ray local``
starts a private one on this machine.

A scan that fails on its input or in a stage (a :class:`~cadless.errors.CadlessError`)
fails once: running it again gives the same error. A worker that dies (killed, out of
memory, a crash in a native library) is retried up to ``retries`` times; Ray does that
itself (``max_retries``), locally a broken pool is replaced and its scans resubmitted.
The results are a list of :class:`ScanOutcome` and ``DIR/batch.json``; the CLI prints the
summary table.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cadless.config import RunConfig
from cadless.errors import CadlessError, InputError
from cadless.outdir import check_overwrite, write_atomic
from cadless.pipeline import run

log = logging.getLogger(__name__)

BATCH_FORMAT = "cadless-batch"


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs.

    Attributes
    ----------
    workers : int
        Scans at a time (local processes, or Ray tasks' CPUs).
    retries : int
        Extra attempts of a scan whose worker died.
    ray : str or None
        None: local processes; ``auto`` or ``ADDRESS``: that Ray cluster; ``local``: a Ray
        cluster started here for the batch.
    overwrite : bool
        Replace existing run folders.
    allow : tuple of str
        Plausibility checks to override (``--allow-implausible``).
    threads_per_worker : int
        Frame-decoding threads of each run (``RunConfig.load_threads``); 1 keeps two
        workers from fighting over two cores.
    """

    workers: int = 2
    retries: int = 1
    ray: str | None = None
    overwrite: bool = False
    allow: tuple[str, ...] = ()
    threads_per_worker: int = 1

    def check(self) -> BatchOptions:
        if self.workers < 1:
            raise InputError(f"batch --workers: expected at least 1, got {self.workers}")
        if self.retries < 0:
            raise InputError(f"batch --retries: expected 0 or more, got {self.retries}")
        return self


@dataclass(frozen=True)
class ScanOutcome:
    """What became of one scan of a batch (a row of the summary, an entry of ``batch.json``)."""

    scan: str
    out: str
    status: str                     # "done" or "failed"
    error: str | None
    attempts: int
    seconds: float
    figures: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def run_one(scan: str, out: str, cfg: RunConfig, overwrite: bool, allow: tuple[str, ...]) -> dict[str, Any]:
    """One scan's run, in a worker; returns the figures of its ``metrics.json`` (JSON-ready).

    A :class:`~cadless.errors.CadlessError` is returned as ``{"error": message}`` rather than
    raised: it is the scan's result, not a worker failure to retry.
    """
    t0 = time.perf_counter()
    try:
        res = run(scan, out, cfg, overwrite=overwrite, allow=allow)
    except CadlessError as exc:
        return {"error": " ".join(str(exc).split()), "seconds": round(time.perf_counter() - t0, 3)}
    m = res.metrics
    planning = m.get("planning") or {}
    return {"error": None, "seconds": round(time.perf_counter() - t0, 3), "frames": m["frames"],
            "pose_source": m["poses"].get("used"), "workpiece_points": m["workpiece"]["points"],
            "waypoints": planning.get("waypoints"), "planning_ok": planning.get("ok"),
            "timings_s": m["timings_s"], "warnings": len(m.get("warnings", []))}


def _outputs(scans: Sequence[str | Path], out_dir: Path) -> list[tuple[str, str]]:
    """(scan folder, run folder) pairs: ``out_dir/NAME``, ``NAME-2``... where names repeat."""
    pairs, used = [], set()
    for s in scans:
        p = Path(s).absolute()
        if not (p / "scan.json").is_file():
            raise InputError(f"{p}: not a scan folder (no scan.json)")
        name, k = p.name, 2
        while name in used:
            name, k = f"{p.name}-{k}", k + 1
        used.add(name)
        pairs.append((str(p), str(out_dir / name)))
    return pairs


def run_batch(scans: Sequence[str | Path], out_dir: str | Path, cfg: RunConfig = RunConfig(),
              options: BatchOptions = BatchOptions()) -> list[ScanOutcome]:
    """Run every scan into ``out_dir/NAME``; returns their outcomes in the order given.

    Writes ``out_dir/batch.json`` (``{"format": "cadless-batch", "version": 1, "scans": [...]}``).

    Raises
    ------
    InputError
        A path that is not a scan folder, bad options, or ``--ray`` without Ray installed.
    """
    options = options.check()
    cfg = dataclasses.replace(cfg.check(), load_threads=options.threads_per_worker)
    out = Path(out_dir).absolute()
    pairs = _outputs(scans, out)
    if not options.overwrite:
        for _, o in pairs:
            check_overwrite(o, False, "run folder")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runner = _run_ray if options.ray else _run_local
    outcomes = runner(pairs, cfg, options)
    doc = {"format": BATCH_FORMAT, "version": 1, "workers": options.workers, "engine": options.ray or "local",
           "seconds": round(time.perf_counter() - t0, 3), "scans": [o.to_json() for o in outcomes]}
    write_atomic(out / "batch.json", json.dumps(doc, indent=1))
    return outcomes


def _outcome(scan: str, out: str, result: dict[str, Any] | None, attempts: int, error: str | None = None
             ) -> ScanOutcome:
    if result is None:
        return ScanOutcome(scan, out, "failed", error, attempts, 0.0, {})
    figures = {k: v for k, v in result.items() if k not in ("error", "seconds")}
    status = "failed" if result["error"] else "done"
    return ScanOutcome(scan, out, status, result["error"], attempts, result["seconds"], figures)


def _run_local(pairs: list[tuple[str, str]], cfg: RunConfig, options: BatchOptions) -> list[ScanOutcome]:
    """Spawned worker processes; a broken pool (a worker died) is replaced and its scans retried."""
    done: dict[int, ScanOutcome] = {}
    attempts = {i: 0 for i in range(len(pairs))}
    pending = list(range(len(pairs)))
    ctx = multiprocessing.get_context("spawn")
    while pending:
        retry = []
        with ProcessPoolExecutor(max_workers=min(options.workers, len(pending)), mp_context=ctx) as pool:
            futures = {}
            for i in pending:
                attempts[i] += 1
                futures[i] = pool.submit(run_one, *pairs[i], cfg, options.overwrite, options.allow)
            for i, f in futures.items():
                try:
                    done[i] = _outcome(*pairs[i], f.result(), attempts[i])
                except BrokenProcessPool as exc:
                    _retry_or_fail(i, exc, pairs, attempts, options, retry, done)
                except Exception as exc:  # noqa: BLE001 - a bug in one scan's worker: retried, then reported
                    _retry_or_fail(i, exc, pairs, attempts, options, retry, done)
        pending = retry
    return [done[i] for i in range(len(pairs))]


def _retry_or_fail(i: int, exc: BaseException, pairs: list[tuple[str, str]], attempts: dict[int, int],
                   options: BatchOptions, retry: list[int], done: dict[int, ScanOutcome]) -> None:
    msg = f"the worker failed: {type(exc).__name__}: {' '.join(str(exc).split())}"
    if attempts[i] <= options.retries:
        log.warning("batch: %s: %s; retrying (attempt %d)", pairs[i][0], msg, attempts[i] + 1)
        retry.append(i)
    else:
        done[i] = _outcome(*pairs[i], None, attempts[i], msg)


def _run_ray(pairs: list[tuple[str, str]], cfg: RunConfig, options: BatchOptions) -> list[ScanOutcome]:
    """The same function as Ray tasks (``max_retries``: Ray resubmits a task whose worker died)."""
    try:
        import ray  # an optional extra: imported only for --ray
    except ImportError:
        raise InputError("--ray: Ray is not installed (pip install -e '.[ray]')") from None
    started = not ray.is_initialized()
    if started:
        if options.ray == "local":
            ray.init(num_cpus=options.workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=options.ray, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=options.retries)(run_one)
        refs = [task.remote(s, o, cfg, options.overwrite, options.allow) for s, o in pairs]
        out = []
        for (s, o), ref in zip(pairs, refs):
            try:
                out.append(_outcome(s, o, ray.get(ref), 1))
            except Exception as exc:  # noqa: BLE001 - Ray's errors (a worker that died past its retries)
                out.append(_outcome(s, o, None, 1 + options.retries,
                                    f"the Ray task failed: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"))
        return out
    finally:
        if started:
            ray.shutdown()


def summary_table(outcomes: Sequence[ScanOutcome]) -> str:
    """The batch as a plain-text table: scan, status, seconds, frames, workpiece points, waypoints."""
    rows = [("scan", "status", "s", "frames", "points", "waypoints", "attempts", "error")]
    for o in outcomes:
        f = o.figures
        rows.append((Path(o.scan).name, o.status, f"{o.seconds:.2f}", str(f.get("frames", "")),
                     str(f.get("workpiece_points", "")), str(f.get("waypoints", "") or ""), str(o.attempts),
                     (o.error or "")[:80]))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    ok = sum(o.status == "done" for o in outcomes)
    lines.append(f"{ok} of {len(outcomes)} scans done")
    return "\n".join(lines)
