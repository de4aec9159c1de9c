"""Scans an hour: `cadless batch` of N scans with 1 and 2 local workers (and on a local Ray cluster).

Simulates N randomized scans (`cadless simulate --randomize SEED`), then runs
`cadless batch` on them with `--workers 1`, `--workers 2` and, with `--ray`, `--ray local
--workers 2`, each a whole process, and checks that every engine wrote the same programs.
Prints JSON: the wall times, the speed-up, scans per hour.

    .venv/bin/python bench/batch_scaling.py --scans 16            # the issue's figure
    .venv/bin/python bench/batch_scaling.py --scans 4 --ray       # small, with Ray

Only meaningful on a quiet machine (the speed-up of 2 workers needs 2 free cores).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CADLESS = str(ROOT / ".venv" / "bin" / "cadless")


def _batch(scans: list[Path], out: Path, extra: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([CADLESS, "batch", *map(str, scans), "--out", str(out), "--poses", "robot", "--overwrite", *extra],
                   check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scans", type=int, default=16)
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--image-scale", type=float, default=1.0)
    p.add_argument("--ray", action="store_true")
    p.add_argument("--work", default=None)
    args = p.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="batch-bench-"))
    scans = []
    for k in range(args.scans):
        s = work / "scans" / f"scan{k:02d}"
        if not (s / "scan.json").is_file():
            subprocess.run([CADLESS, "simulate", str(s), "--randomize", str(k), "--views", str(args.views),
                            "--image-scale", str(args.image_scale)], check=True, capture_output=True)
        scans.append(s)
    times = {"workers_1": _batch(scans, work / "w1", ["--workers", "1"]),
             "workers_2": _batch(scans, work / "w2", ["--workers", "2"])}
    if args.ray:
        times["ray_local_2"] = _batch(scans, work / "ray", ["--ray", "local", "--workers", "2"])
    same = {}
    for engine in [k for k in ("w2", "ray") if (work / k).is_dir()]:
        same[engine] = all((work / "w1" / s.name / "program.script").read_bytes()
                           == (work / engine / s.name / "program.script").read_bytes()
                           for s in scans if (work / "w1" / s.name / "program.script").is_file())
    print(json.dumps({"scans": args.scans, "views": args.views, "image_scale": args.image_scale,
                      "cpu_count": os.cpu_count(), "load_avg": os.getloadavg(),
                      "seconds": {k: round(v, 2) for k, v in times.items()},
                      "speedup_2_workers": round(times["workers_1"] / times["workers_2"], 2),
                      "scans_per_hour_2_workers": round(3600 * args.scans / times["workers_2"]),
                      "programs_identical_to_1_worker": same, "work": str(work)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
