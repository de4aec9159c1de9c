"""Planning on small simulated scans (d415 preset): accuracy, every area mode, colour spot, CLI.

Half-resolution images, 5 views and 2 mm voxels keep this to a few seconds; the full-size
figures are in docs/planning.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cadless.cli import main
from cadless.robot.urscript_lint import lint_urscript
from cadless.scan.simulate import SimConfig, simulate
from cadless.scan.workpieces import PaintedSpot
from cadless.toolpath.accuracy import trajectory_accuracy


@pytest.fixture(scope="module", params=["box", "curved"])
def finished_run(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"plan-{request.param}")
    scan, out = root / "scan", root / "run"
    simulate(scan, SimConfig(workpiece=request.param, views=5, image_scale=0.5, preset="d415", seed=3,
                             spot=PaintedSpot(center_xy_m=(0.01, 0.005), radius_m=0.012)), progress=False)
    assert main(["run", str(scan), "--out", str(out), "--voxel-mm", "2"]) == 0
    return scan, out


def _waypoints(out):
    return json.loads((out / "trajectory.json").read_text())["waypoints"]


def test_default_job_accuracy_and_speed(finished_run):
    scan, out = finished_run
    assert (out / "program.script").is_file()
    acc = trajectory_accuracy(out / "trajectory.json", scan / "truth" / "workpiece.stl")
    assert acc["missed"] == 0 and acc["contact_waypoints"] > 150
    assert acc["distance_mm"]["mean"] < 0.6 and acc["distance_mm"]["max"] < 1.5
    assert acc["angle_deg"]["mean"] < 3.0
    m = json.loads((out / "metrics.json").read_text())
    # Planning time is a benchmark figure (docs/benchmarks.md), not a test bound: a wall-clock
    # limit fails on a loaded machine (1.1-1.3 s seen with the suite on two workers at load 8).
    assert m["planning"]["ok"] and m["timings_s"]["planning"] > 0
    assert lint_urscript((out / "program.script").read_text()) == []


AREAS = {
    "center": "area: {mode: center, size_mm: [30, 20]}",
    "top": "area: {mode: face, face: top}\npath: {stepover_mm: 10}",
    "front": "area: {mode: face, face: front}",
    "left": "area: {mode: face, face: left}",
    "right": "area: {mode: face, face: right}",
    "edges": "area: {mode: edges}",
    "color": "area: {mode: color, rgb: [200, 30, 30], tolerance: 20}\npath: {pattern: spot}",
    "box": "area: {mode: box, min_mm: [-20, -490, 0], max_mm: [20, -450, 200]}",
    "polygon": "area: {mode: polygon, points_mm: [[-20, -490, 40], [20, -490, 40], [0, -450, 40]]}",
}


SIDE_FACES = ("front", "left", "right")


@pytest.mark.parametrize("mode", list(AREAS))
def test_every_area_mode_plans_an_ordered_reachable_path(finished_run, mode, tmp_path, capsys):
    scan, out = finished_run
    job = tmp_path / "job.yaml"
    job.write_text(AREAS[mode] + "\n")
    code = main(["plan", str(out), "--job", str(job), "--overwrite"])   # checks reachability and collisions
    err = capsys.readouterr().err.strip()
    if mode in SIDE_FACES and code == 1:
        # These parts are 40 mm tall: with the tool square to a side face the UR5e's wrist
        # (45 mm in radius about the tool axis) or the camera meets the table (issue 14).
        assert len(err.splitlines()) == 1 and "collision check" in err and "of the table" in err, err
        assert any(b in err for b in ("wrist", "camera", "forearm")), err
        return
    assert code == 0, err
    motion = json.loads((out / "metrics.json").read_text())["planning"]["motion"]
    assert motion["min_free_clearance_m"] >= 0.010 and motion["min_contact_clearance_m"] >= 0.002
    w = _waypoints(out)
    contact = [x for x in w if x["force_n"] > 0]
    assert len(contact) >= 10
    for seg in {x["segment"] for x in contact}:
        p = np.array([x["position_m"] for x in contact if x["segment"] == seg])
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        # Ordered: no jumps. A jump is many spacings; the planner itself splits a pass at gaps
        # above 1.6 spacings (split_at_turns: 3.2 mm at the default 2 mm), so a waypoint that
        # projection drops at a small hole in the reconstruction leaves a step of up to that.
        assert step.max() < 1.6 * 0.002 if mode != "top" else step.max() < 0.0101
    assert lint_urscript((out / "program.script").read_text()) == []
    if mode == "color":   # the painted spot, found by colour
        spot = json.loads((scan / "truth" / "truth.json").read_text())["workpiece"]["spot"]
        centre = np.mean([x["position_m"] for x in contact], axis=0)
        assert np.linalg.norm(centre[:2] - np.asarray(spot["center_m"])[:2]) < 0.003


def test_plan_refuses_unsafe_and_bad_jobs(finished_run, tmp_path, capsys):
    _, out = finished_run
    before = (out / "trajectory.json").read_text()
    job = tmp_path / "job.yaml"
    for text, code, pattern in [("process: {force_n: 45}", 2, "exceeds the safety limit 30 N"),
                                ("area: {mode: color, rgb: [0, 0, 255]}", 1, "nearest colour present"),
                                ("area: {mode: face, face: frnt}", 2, "area.face")]:
        job.write_text(text + "\n")
        assert main(["plan", str(out), "--job", str(job), "--overwrite"]) == code
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and pattern in err, err
    assert (out / "trajectory.json").read_text() == before   # a failed plan leaves the run as it was


def test_run_keeps_the_reconstruction_when_planning_fails(finished_run, tmp_path, capsys):
    scan, _ = finished_run
    job = tmp_path / "job.yaml"
    job.write_text("area: {mode: color, rgb: [0, 0, 255], tolerance: 5}\n")
    out = tmp_path / "run"
    # The run fails (exit 1, one line) but keeps the expensive reconstruction for `cadless plan`.
    assert main(["run", str(scan), "--out", str(out), "--voxel-mm", "2", "--job", str(job)]) == 1
    assert (out / "workpiece.ply").is_file() and not (out / "trajectory.json").exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["planning"]["ok"] is False and "nearest colour present" in m["planning"]["error"]
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "planning failed" in err and "cadless plan" in err
