"""The command lines of ``cadless serve`` and ``cadless batch`` (argument parsing only; :mod:`cadless.cli`
adds them to its parser)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import threading
from typing import Any

from cadless.cli_choices import LazyChoices
from cadless.errors import InputError

log = logging.getLogger(__name__)


def _pose_sources() -> list[str]:
    from cadless.poses.source import POSE_SOURCES  # deferred, as in cli.py: start-up time of every command

    return sorted(POSE_SOURCES)


def add_parsers(sub: Any, allow_arg: Any) -> None:
    """Add ``serve`` and ``batch`` to the CLI's sub-parsers (``allow_arg``: the CLI's
    ``--allow-implausible`` option adder)."""
    s = sub.add_parser("serve", help="a warm service for a robot cell: scans in over HTTP, run folders out",
                       description=(
        "Run the cell's service (docs/formats.md, Service API): a local HTTP/JSON API that takes a finished scan "
        "folder or a live scan frame by frame (colour, depth, flange pose) and fuses each frame as it arrives, "
        "so the run folder and program.script are ready right after the last frame. Open3D and the stages load "
        "once; one scan runs at a time, the others queue; a failing scan never stops the service. With --watch, "
        "every scan folder that appears in IN becomes a run folder in --out. Ctrl-C stops it."))
    s.add_argument("--port", type=int, default=8765, help="TCP port (default: 8765)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default: 127.0.0.1, this machine only; 0.0.0.0 opens it to the network)")
    s.add_argument("--poses", choices=LazyChoices(_pose_sources), default=None,
                   help="default pose source of the scans (default: auto, as `cadless run`; robot fuses live "
                        "scans frame by frame, the others run after the last frame)")
    s.add_argument("--job", metavar="JOB.yaml", help="default job of the scans (default: centre of the top face)")
    s.add_argument("--exact", action="store_true",
                   help="live scans give the batch run's files bitwise: the working volume is decided again from "
                        "all frames at the end and the frames re-fused if it changed (default: off)")
    s.add_argument("--watch", metavar="IN", help="folder to watch for new scan folders (default: none)")
    s.add_argument("--out", metavar="DIR", help="with --watch: where the run folders go (required with --watch)")
    allow_arg(s)
    s.set_defaults(func=cmd_serve)

    b = sub.add_parser("batch", help="many scans, one run folder each, on local processes or a Ray cluster",
                       description=(
        "Run `cadless run` on every SCAN into DIR/NAME (NAME: the scan folder's name) on local worker processes, "
        "or on a Ray cluster with --ray (the optional extra: pip install -e '.[ray]'). A worker that dies is "
        "retried; a scan that fails on its input fails once. Prints a summary table and writes DIR/batch.json; "
        "exits 1 if any scan failed."))
    b.add_argument("scans", nargs="+", metavar="SCAN", help="scan folders")
    b.add_argument("--out", required=True, metavar="DIR", help="folder of the run folders (required)")
    b.add_argument("--workers", type=int, default=2, help="scans at a time (default: 2)")
    b.add_argument("--retries", type=int, default=1, help="extra attempts of a scan whose worker died (default: 1)")
    b.add_argument("--ray", metavar="auto|local|ADDRESS",
                   help="run on Ray: auto (the running cluster), local (one started for this batch) or a "
                        "cluster ADDRESS (default: local processes, no Ray)")
    b.add_argument("--poses", choices=LazyChoices(_pose_sources), default=None, help="pose source (default: auto)")
    b.add_argument("--job", metavar="JOB.yaml", help="job of every scan (default: centre of the top face)")
    b.add_argument("--overwrite", action="store_true", help="replace existing run folders (default: off)")
    allow_arg(b)
    b.set_defaults(func=cmd_batch)


def _config(args: argparse.Namespace) -> Any:
    from cadless.config import RunConfig, load_job  # deferred, as in cli.py: start-up time

    cfg = RunConfig()
    if args.poses:
        cfg = dataclasses.replace(cfg, poses=args.poses)
    if args.job:
        cfg = dataclasses.replace(cfg, job=load_job(args.job))
    return cfg.check()


def cmd_serve(args: argparse.Namespace) -> int:
    # Deferred, as in cli.py: only `cadless serve` loads the service (and Open3D).
    from cadless.serve.app import make_server
    from cadless.serve.jobs import ScanService, warm_up
    from cadless.serve.watch import FolderWatch

    if args.watch and not args.out:
        raise InputError("serve --watch: give --out DIR for the run folders")
    if args.out and not args.watch:
        raise InputError("serve --out: only with --watch IN")
    if not 0 <= args.port <= 65535:
        raise InputError(f"serve --port: expected 0-65535, got {args.port}")
    warm_up()  # Open3D and the stages, once
    service = ScanService(_config(args), tuple(args.allow_implausible), exact=args.exact)
    try:
        server = make_server(service, args.host, args.port)
    except OSError as exc:
        raise InputError(f"serve: cannot listen on {args.host}:{args.port} ({exc.strerror or exc})") from None
    watch = FolderWatch(service, args.watch, args.out) if args.watch else None
    if watch is not None:
        watch.start()
    host, port = server.server_address[:2]
    print(f"cadless serve: listening on http://{host}:{port}" + (f", watching {args.watch}" if watch else ""),
          flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown).start())
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        if watch is not None:
            watch.stop()
        server.server_close()
        service.shutdown()
    print("cadless serve: stopped", file=sys.stderr)
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from cadless.batch import BatchOptions, run_batch, summary_table  # deferred: only `cadless batch`

    opts = BatchOptions(workers=args.workers, retries=args.retries, ray=args.ray, overwrite=args.overwrite,
                        allow=tuple(args.allow_implausible))
    outcomes = run_batch(args.scans, args.out, _config(args), opts)
    print(summary_table(outcomes))
    return 0 if all(o.status == "done" for o in outcomes) else 1
