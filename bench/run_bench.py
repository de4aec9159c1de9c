"""Benchmarks of `cadless run` against the straightforward Open3D pipeline (`make bench`).

For each case: simulate the scan once (cached under bench/out/), then time the whole
`cadless run` process (interpreter start to exit) several times, read its stage timings,
run the tutorial-style baseline (bench/baseline_o3d019.py, Open3D 0.19) on the same scan,
evaluate both against the true workpiece, and write docs/benchmarks.md.

Usage: .venv/bin/python bench/run_bench.py [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out"
CADLESS = ROOT / ".venv" / "bin" / "cadless"
BASELINE_PY = ROOT / ".venv-o3d019" / "bin" / "python"

CASES = [
    # name, simulate args, run args, targets
    ("box-8-1280-d415", ["--workpiece", "box", "--views", "8", "--preset", "d415"], []),
    ("box-8-1280-ideal", ["--workpiece", "box", "--views", "8", "--preset", "ideal"], []),
    ("box-5-1280-d415", ["--workpiece", "box", "--views", "5", "--preset", "d415"], []),
    ("curved-8-1280-d415", ["--workpiece", "curved", "--views", "8", "--preset", "d415"], []),
    ("plane_top-8-1280-d415", ["--workpiece", "plane_top", "--views", "8", "--preset", "d415"], []),
    ("box-8-1280-harsh", ["--workpiece", "box", "--views", "8", "--preset", "harsh"], []),
]


def sh(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one child process (its own rusage via wait4)."""
    import tempfile

    with tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode:
            err.seek(0)
            raise RuntimeError(f"{' '.join(cmd)} failed: {err.read().strip()}")
    return wall, ru.ru_maxrss / 1024


def evaluate(run_dir: Path, scan: Path) -> dict:
    sh([str(CADLESS), "evaluate", str(run_dir), "--truth", str(scan / "truth")])
    return json.loads((run_dir / "metrics.json").read_text())["accuracy"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="only the headline case, one repeat")
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    cases = CASES[:1] if args.quick else CASES
    repeats = 1 if args.quick else args.repeats
    rows = []
    for name, sim_args, run_args in cases:
        scan = OUT / f"scan-{name}"
        if not (scan / "scan.json").is_file():
            print(f"simulating {name} ...", flush=True)
            sh([str(CADLESS), "simulate", str(scan), "--overwrite"] + sim_args)
        run_dir = OUT / f"run-{name}"
        walls, peaks, stage = [], [], []
        for _ in range(repeats):
            wall, peak = timed([str(CADLESS), "run", str(scan), "--out", str(run_dir)] + run_args)
            m = json.loads((run_dir / "metrics.json").read_text())
            walls.append(wall)
            peaks.append(peak)
            stage.append(m["timings_s"])
        peak = max(peaks)
        acc = evaluate(run_dir, scan)
        med = statistics.median(walls)
        best = min(range(repeats), key=lambda i: abs(walls[i] - med))
        t = stage[best]
        row = {"case": name, "process_s": med, "load_fusion_extraction_s": t["load"] + t["poses"]
               + t["working_volume"] + t["fusion"] + t["extraction"], "timings_s": t, "peak_mb": peak,
               "accuracy": acc}
        if not args.no_baseline and BASELINE_PY.exists():
            bdir = OUT / f"baseline-{name}"
            bwall, _ = timed([str(BASELINE_PY), str(ROOT / "bench" / "baseline_o3d019.py"), str(scan),
                              "--out", str(bdir)])
            bj = json.loads((bdir / "baseline.json").read_text())
            # Evaluate the baseline's workpiece with cadless's evaluator (needs a metrics.json).
            (bdir / "metrics.json").write_text(json.dumps({"format": "cadless-metrics", "version": 1}))
            row["baseline"] = {"process_s": bwall, "timings_s": bj["timings_s"], "peak_mb": bj.get("peak_rss_mb"),
                               "accuracy": evaluate(bdir, scan)}
            row["speedup"] = bwall / med
        rows.append(row)
        print(_line(row), flush=True)
    write_markdown(rows, repeats)
    return 0


def _line(r: dict) -> str:
    a = r["accuracy"]
    s = (f"{r['case']:24s} process {r['process_s']:.2f} s, load+fusion+extraction "
         f"{r['load_fusion_extraction_s']:.2f} s, peak {r['peak_mb']:.0f} MB, mean {a['to_cad']['mean'] * 1e3:.3f} mm, "
         f"coverage {100 * a['from_cad']['coverage_within_2mm']:.1f} %")
    if "baseline" in r:
        b = r["baseline"]
        s += (f" | baseline {b['process_s']:.2f} s, mean {b['accuracy']['to_cad']['mean'] * 1e3:.3f} mm"
              f" | speed-up {r['speedup']:.1f}x")
    return s


def write_markdown(rows: list[dict], repeats: int) -> None:
    cpu = platform.processor() or platform.machine()
    try:
        model = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        model = cpu
    lines = [
        "# Benchmarks", "",
        f"Machine: {os.cpu_count()} cores ({model}), {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}. Command: `make bench` "
        f"(`.venv/bin/python bench/run_bench.py`), {repeats} repeats, median wall time of the whole "
        "`cadless run` process (interpreter start to exit). Measured "
        f"{time.strftime('%Y-%m-%d')}.", "",
        "Scans: `cadless simulate` (UR5e + D415 at 1280x720, stop-and-go views, 1.3 mm voxels). "
        "Accuracy: `cadless evaluate --truth` (no alignment; workpiece points to the true "
        "surface; coverage = share of the CAD surface the cameras could see that has a workpiece "
        "point within 2 mm).", "",
        "| case | process [s] | load+fusion+extraction [s] | peak [MB] | mean [mm] | max [mm] | coverage 2 mm | baseline [s] | baseline mean [mm] | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        a = r["accuracy"]
        b = r.get("baseline")
        lines.append(
            f"| {r['case']} | {r['process_s']:.2f} | {r['load_fusion_extraction_s']:.2f} | {r['peak_mb']:.0f} | "
            f"{a['to_cad']['mean'] * 1e3:.3f} | {a['to_cad']['max'] * 1e3:.2f} | "
            f"{100 * a['from_cad']['coverage_within_2mm']:.1f} % | "
            + (f"{b['process_s']:.2f} | {b['accuracy']['to_cad']['mean'] * 1e3:.3f} | {r['speedup']:.1f}x |"
               if b else "- | - | - |"))
    lines += ["", "Stage timings of `cadless run` (seconds, from metrics.json):", "",
              "| case | load | poses | working volume | fusion | extraction | export | total in-process |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["timings_s"]
        lines.append(f"| {r['case']} | {t['load']:.3f} | {t['poses']:.3f} | {t['working_volume']:.3f} | "
                     f"{t['fusion']:.3f} | {t['extraction']:.3f} | {t['export']:.3f} | {t['total']:.3f} |")
    lines += ["", "The baseline is `bench/baseline_o3d019.py` (see bench/README.md): Open3D 0.19 legacy "
              "RGBD images, one ScalableTSDFVolume over the whole view (depth up to 3 m), plane "
              "removal and statistical outlier removal, as Open3D's tutorials show. Its time is the "
              "whole process too.", ""]
    (ROOT / "docs" / "benchmarks.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
