"""Issue 14, items 4-5 on a simulated job on a front face: touch-stop along the tool axis
(ground truth: the face's plane), the dry run and the cycle time in the run folder.

The part is the 173 mm tall plane-topped block (a 40 mm box's side faces cannot be worked:
the wrist or the camera meets the table); the job is a 60 x 60 mm box area on its front face.
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import yaml

from cadless.cli import main
from cadless.robot.urscript_lint import lint_urscript
from cadless.scan.simulate import SimConfig, simulate
from cadless.trajectory import read_trajectory

JOB = "area: {mode: box, min_mm: [-30, -445, 60], max_mm: [30, -400, 120]}\npath: {stepover_mm: 10}\n"


@pytest.fixture(scope="module")
def front_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("issue14-front")
    scan, out, job = root / "scan", root / "run", root / "job.yaml"
    simulate(scan, SimConfig(workpiece="plane_top", views=5, image_scale=0.5, preset="d415", seed=3), progress=False)
    job.write_text(JOB)
    assert main(["run", str(scan), "--out", str(out), "--voxel-mm", "2", "--job", str(job)]) == 0
    return scan, out


def _front_plane_y(scan):
    """The true front face: the plane y = const of the block (truth.json pose and size), checked on the STL."""
    from cadless.evaluate.distance import load_cad

    w = json.loads((scan / "truth" / "truth.json").read_text())["workpiece"]
    y = w["workpiece2base"][1][3] + w["size_m"][1] / 2
    assert load_cad(scan / "truth" / "workpiece.stl").vertices[:, 1].max() == pytest.approx(y, abs=1e-6)
    return y


def test_touch_stop_measures_along_the_tool_axis_on_a_front_face(front_run, capsys):
    scan, out = front_run
    assert main(["evaluate", str(out), "--truth", str(scan / "truth"), "--no-execution"]) == 0
    ta = json.loads((out / "metrics.json").read_text())["trajectory_accuracy"]
    traj = read_trajectory(out / "trajectory.json")
    p, z = traj.positions_m[traj.contact], traj.tool_z[traj.contact]
    assert np.all(z[:, 1] < -0.9)                           # the tool points into the face (-y)
    # Ground truth: the ray p + t z meets the plane y = y_face at t = (y_face - p_y) / z_y.
    t = (_front_plane_y(scan) - p[:, 1]) / z[:, 1]
    angle = np.arccos(np.abs(z[:, 1]))
    assert ta["touched"] == len(p)
    assert ta["tool_axis_error_m"]["mean"] == pytest.approx(np.abs(t).mean(), abs=1e-7)
    assert ta["tool_axis_error_m"]["max"] == pytest.approx(np.abs(t).max(), abs=1e-7)
    assert ta["signed_tool_axis_error_m"]["mean"] == pytest.approx(t.mean(), abs=1e-7)
    assert ta["tool_angle_rad"]["mean"] == pytest.approx(angle.mean(), abs=1e-6)
    assert ta["tool_angle_rad"]["max"] == pytest.approx(angle.max(), abs=1e-6)
    # What base z hid: the height error is a small fraction of the error along the tool axis.
    assert ta["abs_error_m"]["mean"] < 0.1 * ta["tool_axis_error_m"]["mean"]
    assert ta["tool_axis_error_m"]["mean"] > 2e-5 and ta["verdict"]["ok"]
    text = capsys.readouterr().out
    assert "trajectory (along tool z): |error| mean" in text and "tool angle to the true normal" in text
    page = (out / "report.html").read_text()
    assert "Along the tool axis" in page and "trajectory error along tool z" in page


def test_evaluate_fails_a_path_off_the_surface_along_the_tool_axis(front_run, tmp_path, capsys):
    scan, out = front_run
    bad = tmp_path / "run"
    shutil.copytree(out, bad)
    doc = json.loads((bad / "trajectory.json").read_text())
    for w in doc["waypoints"]:   # 4 mm short of the face along the tool axis (+y, toward the robot)
        w["position_m"][1] += 0.004
    (bad / "trajectory.json").write_text(json.dumps(doc))
    assert main(["evaluate", str(bad), "--truth", str(scan / "truth"), "--no-execution"]) == 1
    err = capsys.readouterr().err
    assert "FAILED: touch-stop: the path is off the true surface along the tool axis by up to 4." in err
    assert main(["evaluate", str(bad), "--truth", str(scan / "truth"), "--no-execution", "--warn-only"]) == 0
    assert "WARNING: touch-stop" in capsys.readouterr().err
    ta = json.loads((bad / "metrics.json").read_text())["trajectory_accuracy"]
    assert not ta["verdict"]["ok"] and ta["abs_error_m"]["mean"] < 1e-4   # base z does not see it


def test_run_writes_the_dryrun_and_the_cycle_time(front_run, capsys):
    _, out = front_run
    m = json.loads((out / "metrics.json").read_text())
    c, d = m["planning"]["cycle_time"], m["planning"]["dryrun"]
    assert m["cycle_time_s"] == c["total_s"] > c["contact_s"] > 0
    assert c["total_s"] == pytest.approx(sum(s["total_s"] for s in c["segments"]) + c["home_return_s"], abs=0.01)
    # In contact: the path at the job's 20 mm/s, plus the ramps.
    length = sum(s["contact_length_m"] for s in c["segments"])
    assert length / 0.020 < c["contact_s"] < length / 0.020 + 0.1 * len(c["segments"])
    assert d["written"] and d["file"] == "program-dryrun.script" and d["offset_m"] == 0.02
    assert d["min_clearance_m"] >= 0.002 and d["cycle_time_s"] > 1.8 * c["contact_s"]
    text = (out / "program-dryrun.script").read_text()
    assert lint_urscript(text) == [] and "force_mode(" not in text
    page = (out / "report.html").read_text()
    assert "Program: cycle time and dry run" in page and "program-dryrun.script" in page


def test_plan_without_a_dryrun_leaves_none_behind(front_run, tmp_path, capsys):
    _, out = front_run
    folder = tmp_path / "run"
    shutil.copytree(out, folder)
    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    cfg["export"]["dryrun"] = False
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert main(["plan", str(folder), "--overwrite"]) == 0
    assert not (folder / "program-dryrun.script").exists() and (folder / "program.script").is_file()
    m = json.loads((folder / "metrics.json").read_text())
    assert m["planning"]["dryrun"] is None and m["cycle_time_s"] == m["planning"]["cycle_time"]["total_s"]
    out_text = capsys.readouterr().out
    assert "program: cycle time" in out_text and "program-dryrun.script" not in out_text.splitlines()[0]
    assert math.isfinite(m["cycle_time_s"])
