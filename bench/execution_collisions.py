"""Collisions of the planned programs on the built-in parts x area modes: our checker and MuJoCo.

For each built-in part: simulate a scan (d415 preset), run it, then plan each area mode
(`cadless plan`) and

* our checker: the planning's collision check (``metrics.json`` ``planning.motion``:
  smallest clearance of free and of contact moves, sphere model against the height maps);
* MuJoCo: the whole program executed at its own setpoint against the reconstructed
  scene (``cadless.evaluate.force.evaluate_force_output`` with one setpoint), its
  collisions, and the force (peak, outside +-50 %).

Where the checker refuses the job, the program as planned before the collision check
(``plan_trajectory``: straight travel, no repair) is executed instead, in a copy of the
run folder: does MuJoCo find the collision the checker found?

Prints a Markdown table. Slow (minutes): run it on an idle machine::

    .venv/bin/python bench/execution_collisions.py --work /tmp/mjc [--parts box,curved] [--scale 0.5]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import shutil

from cadless import o3d_adapter
from cadless.cli import main as cli
from cadless.config import load_job
from cadless.errors import CadlessError
from cadless.evaluate.distance import read_truth
from cadless.evaluate.force import evaluate_force_output
from cadless.pipeline import replan
from cadless.scan.workpieces import BUILTIN_WORKPIECES
from cadless.toolpath.plan import plan_trajectory
from cadless.trajectory import write_trajectory

MODES = {
    "center": "area: {mode: center, size_mm: [60, 40]}",
    "top": "area: {mode: face, face: top}",
    "front": "area: {mode: face, face: front}",
    "left": "area: {mode: face, face: left}",
    "right": "area: {mode: face, face: right}",
    "edges": "area: {mode: edges}",
    "multi": "areas:\n  - {mode: center, size_mm: [40, 30]}\n  - {mode: face, face: front}\n"
             "  - {mode: face, face: left}\n  - {mode: edges}",
}


def _case(run: Path, truth: Path, mode: str, work: Path) -> dict:
    job = work / f"job_{mode}.yaml"
    job.write_text(MODES[mode] + "\n")
    row: dict = {"mode": mode}
    try:
        res = replan(run, load_job(job), overwrite=True)
    except CadlessError as exc:
        msg = " ".join(str(exc).split())
        row["plan"] = "refused: " + msg[:110]
        found = re.search(r"brings the (\S+) within .* of the ([\w-]+)", msg)
        row["checker_pair"] = f"{found[1]}-{found[2]}" if found else None
        return _unchecked(run, truth, load_job(job), row, work / f"raw_{run.name}_{mode}")
    mo = res.info.get("motion", {})
    row.update(plan="ok", segments=res.info["segments"], waypoints=res.info["waypoints"],
               free_mm=1e3 * mo.get("min_free_clearance_m", float("nan")),
               contact_mm=1e3 * mo.get("min_contact_clearance_m", float("nan")))
    return _execute(run, truth, row)


def _unchecked(run: Path, truth: Path, job, row: dict, copy: Path) -> dict:
    """The refused job's program before the collision check, executed in a copy of the run."""
    try:
        traj = plan_trajectory(o3d_adapter.read_points(run / "workpiece.ply"), job.plan_job())
    except CadlessError as exc:
        row["mujoco"] = "unplannable: " + " ".join(str(exc).split())[:80]
        return row
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(run, copy)
    write_trajectory(copy / "trajectory.json", traj)
    row.update(segments=traj.n_segments, waypoints=len(traj))
    return _execute(copy, truth, row)


def _execute(run: Path, truth: Path, row: dict) -> dict:
    t0 = time.perf_counter()
    tr = read_truth(truth)
    traj = json.loads((run / "trajectory.json").read_text())
    own = max(w["force_n"] for w in traj["waypoints"])
    try:
        rep, _ = evaluate_force_output(run, tr.stl_path, tr.table.height_m, setpoints_n=[own])
    except CadlessError as exc:
        row["mujoco"] = "failed: " + " ".join(str(exc).split())[:90]
        return row
    ex, k = rep["execution"], rep["runs"][0]
    row.update(mujoco="ok", collisions=len(ex["collisions"]),
               pairs=sorted({f"{c['body']}-{c['object']}" for c in ex["collisions"]}),
               peak_n=k["max_n"], outside=100 * k["outside_band_fraction"], sim_s=ex["sim_time_s"],
               checks=ex["collision_checks"], check_s=ex["collision_time_s"], wall_s=time.perf_counter() - t0)
    return row


def _line(part: str, r: dict) -> str:
    if r.get("plan") != "ok":
        head = (f"| {part} | {r['mode']} | {r.get('segments', '')} / {r.get('waypoints', '')} (unchecked) | "
                f"{r['plan']} |")
    else:
        head = (f"| {part} | {r['mode']} | {r['segments']} / {r['waypoints']} | {r['free_mm']:.1f} / "
                f"{r['contact_mm']:.1f} |")
    if r.get("mujoco") != "ok":
        return head + f" {r.get('mujoco')} | | | |"
    agree = ""
    if r.get("checker_pair"):
        agree = " (the checker's pair found)" if r["checker_pair"] in r["pairs"] else " (not the checker's pair)"
    return head + (f" {r['collisions']}: {', '.join(r['pairs'])}{agree} | {r['peak_n']:.1f} N / {r['outside']:.1f} % | "
                   f"{r['sim_s']:.0f} s, {r['checks']} checks in {r['check_s']:.2f} s | {r['wall_s']:.0f} s |")


def run(parts: list[str], modes: list[str], work: Path, scale: float, views: int) -> list[str]:
    lines = ["| part | mode | segments / waypoints | checker: min clearance free / contact (mm) | MuJoCo "
             "collisions | peak force / outside +-50 % | simulated, collision checks | wall |",
             "|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    for part in parts:
        scan, out = work / f"scan_{part}", work / f"run_{part}"
        cli(["simulate", str(scan), "--workpiece", part, "--preset", "d415", "--views", str(views),
             "--image-scale", str(scale), "--overwrite"])
        if cli(["run", str(scan), "--out", str(out), "--overwrite"]) != 0:
            lines.append(f"| {part} | (run failed) | | | | | | |")
            print(lines[-1], flush=True)
            continue
        for mode in modes:
            row = _case(out, scan / "truth", mode, work)
            with open(work / "rows.jsonl", "a") as f:
                f.write(json.dumps({"part": part, **row}) + "\n")
            lines.append(_line(part, row))
            print(lines[-1], flush=True)
    return lines


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--parts", default=",".join(BUILTIN_WORKPIECES))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--scale", type=float, default=0.5, help="image scale of the simulated scans")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--table", action="store_true", help="only print the table of WORK/rows.jsonl")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    if a.table:
        for r in map(json.loads, (a.work / "rows.jsonl").read_text().splitlines()):
            found = re.search(r"brings the (\S+) within .* of the ([\w-]+)", r.get("plan", ""))
            r["checker_pair"] = f"{found[1]}-{found[2]}" if found else None
            print(_line(r.pop("part"), r))
        sys.exit(0)
    run(a.parts.split(","), a.modes.split(","), a.work, a.scale, a.views)
    sys.exit(0)
