"""Folder-watch mode of ``cadless serve --watch IN --out OUT``: every scan folder that appears in
``IN`` becomes a run folder ``OUT/NAME``.

A scan folder counts once its ``scan.json`` exists: the simulator, capture and importers
write a scan to a temporary folder and rename it when complete (:mod:`cadless.outdir`), so
a folder with ``scan.json`` is whole. Hidden folders (``.NAME``: those temporary ones) are
skipped; a scan whose run folder exists already is not run again. Polling (every
``poll_s``) needs no dependency and works on network shares, where inotify does not.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from cadless.errors import CadlessError
from cadless.serve.jobs import ScanService

log = logging.getLogger(__name__)


class FolderWatch:
    """Submit new scan folders of ``watch_dir`` to ``service`` (call :meth:`poll`, or :meth:`start`)."""

    def __init__(self, service: ScanService, watch_dir: str | Path, out_dir: str | Path, poll_s: float = 1.0):
        self.service, self.poll_s = service, poll_s
        self.watch_dir, self.out_dir = Path(watch_dir).absolute(), Path(out_dir).absolute()
        self.seen: dict[str, str] = {}    # folder name -> scan id (or the reason it was skipped)
        self._stop = threading.Event()

    def poll(self) -> list[str]:
        """Submit the scan folders not seen yet; returns the new scans' ids."""
        ids = []
        for d in sorted(self.watch_dir.iterdir()) if self.watch_dir.is_dir() else []:
            if d.name in self.seen or d.name.startswith(".") or not (d / "scan.json").is_file():
                continue
            out = self.out_dir / d.name
            if out.exists():
                self.seen[d.name] = "run folder exists"
                continue
            try:
                job = self.service.create({"out": str(out), "scan_dir": str(d)})
            except CadlessError as exc:
                log.warning("watch: %s: %s", d, exc)
                self.seen[d.name] = f"refused: {exc}"
                continue
            self.seen[d.name] = job.id
            ids.append(job.id)
            log.info("watch: %s -> scan %s into %s", d.name, job.id, out)
        return ids

    def start(self) -> threading.Thread:
        def loop() -> None:
            while not self._stop.wait(self.poll_s):
                self.poll()

        self.poll()
        t = threading.Thread(target=loop, name="cadless-serve-watch", daemon=True)
        t.start()
        return t

    def stop(self) -> None:
        self._stop.set()
