"""How long the robot waits after its last view: scans streamed into `cadless serve` at the robot's pace.

For each scan: start `cadless serve` (a separate process, as in a cell), post the frames at
the pace of their `time_s` (the robot's: stop-and-go views 1.5-2 s apart, or a continuous
sweep at its frame rate), post `finish`, and poll until the run folder is there. Measured:

- `ready_s`: from the answer to the last frame's POST to the scan's status `done` (the
  run folder with program.script swapped in), polled every 5 ms;
- `program_s`: the service's own figure, last frame -> program.script written
  (metrics.json `live.program_after_last_frame_s`);
- `timeline_s`: when each stage after the last frame ended (metrics.json
  `live.after_last_frame_s`: fusion, extraction, planning, program, dryrun, export, metrics,
  report), and `speculation` (whether the plan of the first N - 1 frames was reused);
- the same scan by `cadless run OUT/scan --poses robot` (the batch run of the very frames the
  service stored), its wall time as a whole process, and the difference of the two models:
  mean distance of each one's vertices (inside the working volume) to the other's, and of
  the workpieces and trajectories.

Usage (timings are only meaningful on a quiet machine; the figures go to stdout as JSON):

    .venv/bin/python bench/serve_latency.py --views 8                  # 8 stop-and-go views, 1280x720
    .venv/bin/python bench/serve_latency.py --continuous 100 --fps 30  # a 100-frame sweep
    .venv/bin/python bench/serve_latency.py --repeat 50 --views 8 --pace 0   # memory over 50 scans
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CADLESS = str(ROOT / ".venv" / "bin" / "cadless")


def _simulate(out: Path, args: argparse.Namespace) -> Path:
    cmd = [CADLESS, "simulate", str(out), "--workpiece", "box", "--preset", "d415", "--seed", str(args.seed)]
    if args.randomize is not None:
        cmd += ["--randomize", str(args.randomize)]
    cmd += ["--continuous", "--frames", str(args.continuous), "--fps", str(args.fps)] if args.continuous \
        else ["--views", str(args.views)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def _start_service(port: int, poses: str, extra: list[str]) -> subprocess.Popen:
    proc = subprocess.Popen([CADLESS, "serve", "--port", str(port), "--poses", poses, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "listening" not in line:
        raise SystemExit(f"cadless serve did not start: {line} {proc.stderr.read()}")
    return proc


def _stream(client, scan_dir: Path, out: Path, pace: float) -> dict:
    doc = json.loads((scan_dir / "scan.json").read_text())
    frames = doc.pop("frames")
    payload = [((scan_dir / f["color"]).read_bytes(), (scan_dir / f["depth"]).read_bytes(),
                {k: v for k, v in f.items() if k not in ("color", "depth")}) for f in frames]
    scan_id = client.start_live(str(out), doc)
    t_first = time.perf_counter()
    times = [f.get("time_s") or 0.0 for f in frames]
    for (c, d, meta), t in zip(payload, times):
        wait = t_first + pace * (t - times[0]) - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        client.post_frame(scan_id, c, d, meta)
    t_last = time.perf_counter()
    client.finish(scan_id)
    status = client.wait(scan_id, poll_s=0.005)
    ready = time.perf_counter() - t_last
    return {"id": scan_id, "status": status["status"], "error": status["error"], "ready_s": round(ready, 4),
            "streamed_s": round(t_last - t_first, 3), "service_timings_s": status["timings_s"]}


def _compare(live: Path, batch: Path) -> dict:
    from scipy.spatial import cKDTree

    from cadless import o3d_adapter
    from cadless.geometry import AxisBox

    m = json.loads((batch / "metrics.json").read_text())
    area = AxisBox(m["working_area"]["min_m"], m["working_area"]["max_m"])
    out = {}
    for name, read in (("model", lambda p: o3d_adapter.read_mesh(p).vertices_m),
                       ("workpiece", lambda p: o3d_adapter.read_points(p).points_m)):
        a, b = read(live / f"{name}.ply"), read(batch / f"{name}.ply")
        a, b = a[area.contains(a)], b[area.contains(b)]
        d_ab, d_ba = cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]
        out[name] = {"mean_mm": round(1e3 * max(d_ab.mean(), d_ba.mean()), 5),
                     "max_mm": round(1e3 * max(d_ab.max(), d_ba.max()), 3),
                     "identical_share": round(float((d_ab < 1e-7).mean()), 4)}
    ta, tb = (np.array([w["position_m"] for w in json.loads((d / "trajectory.json").read_text())["waypoints"]])
              for d in (live, batch))
    out["trajectory"] = {"waypoints": [len(ta), len(tb)],
                         "mean_mm": round(1e3 * float(cKDTree(tb).query(ta)[0].mean()), 4)}
    out["program_identical"] = (live / "program.script").read_bytes() == (batch / "program.script").read_bytes()
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--continuous", type=int, default=0, help="frames of a continuous sweep (0: stop-and-go)")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", type=int, default=None, help="an unseen scene (cadless simulate --randomize)")
    p.add_argument("--pace", type=float, default=1.0, help="1: the robot's pace; 0: as fast as possible")
    p.add_argument("--repeat", type=int, default=1, help="scans streamed one after the other (memory check)")
    p.add_argument("--exact", action="store_true")
    p.add_argument("--poses", default="robot", help="the service's pose source (robot: fused frame by frame)")
    p.add_argument("--port", type=int, default=8799)
    p.add_argument("--work", default=None)
    args = p.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from cadless.serve.client import ServeClient

    work = Path(args.work or tempfile.mkdtemp(prefix="serve-bench-"))
    scan = _simulate(work / "scan", args)
    proc = _start_service(args.port, args.poses, ["--exact"] if args.exact else [])
    client = ServeClient(f"http://127.0.0.1:{args.port}", timeout_s=600)
    results, memory = [], []
    try:
        for k in range(args.repeat):
            out = work / f"live{k}"
            results.append(_stream(client, scan, out, args.pace))
            memory.append(client.health()["memory_mb"])
            if k and args.repeat > 2:
                import shutil

                shutil.rmtree(out, ignore_errors=True)
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    t0 = time.perf_counter()
    subprocess.run([CADLESS, "run", str(work / "live0" / "scan"), "--out", str(work / "batch"), "--poses", args.poses],
                   check=True, capture_output=True)
    batch_s = time.perf_counter() - t0
    live_metrics = json.loads((work / "live0" / "metrics.json").read_text())
    report = {"scan": {"views": args.views, "continuous": args.continuous, "fps": args.fps, "pace": args.pace,
                       "randomize": args.randomize},
              "cpu_count": os.cpu_count(), "load_avg": os.getloadavg(),
              "ready_s": [r["ready_s"] for r in results],
              "program_s": live_metrics["live"].get("program_after_last_frame_s"),
              "timeline_s": live_metrics["live"].get("after_last_frame_s"),
              "speculation": live_metrics["live"].get("speculation"),
              "live": live_metrics["live"], "live_timings_s": live_metrics["timings_s"],
              "batch_process_s": round(batch_s, 3), "vs_batch": _compare(work / "live0", work / "batch"),
              "memory_mb": memory, "failed": [r for r in results if r["status"] != "done"], "work": str(work)}
    if len(memory) > 10:
        report["memory_growth"] = round(memory[-1] / memory[min(5, len(memory) - 1)] - 1, 4)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
