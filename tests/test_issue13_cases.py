"""The bad-input cases of issue 13 through the CLI: each a clean refusal, never a crash or an
unsafe program. A small simulated scan (quarter resolution, 5 views, 3 mm voxels) keeps each
run under a second or two."""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import zlib

import numpy as np
import pytest

from cadless.cli import main
from cadless.scan.simulate import SimConfig, simulate

VOXEL = ["--voxel-mm", "3"]


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("issue13") / "scan"
    simulate(out, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="d415", seed=3), progress=False)
    return out


@pytest.fixture(scope="module")
def good_run(scan, tmp_path_factory):
    out = tmp_path_factory.mktemp("issue13-run") / "run"
    assert main(["run", str(scan), "--out", str(out), *VOXEL]) == 0
    return out


def _one_line(capsys, code_seen, code, pattern):
    err = capsys.readouterr().err.strip()
    assert code_seen == code, err
    assert len(err.splitlines()) == 1 and err.startswith("cadless: error:"), err
    assert len(err) <= 700, len(err)
    assert pattern in err, err
    return err


def _mutated(scan, tmp_path, edit):
    """A copy of the scan with scan.json edited by ``edit(doc)`` (in place)."""
    dst = tmp_path / "mutated"
    shutil.copytree(scan, dst)
    _mutated_in_place(dst, edit)
    return dst


# ---------------------------------------------------------------- job files


def test_documented_working_area_job_runs(scan, tmp_path, capsys):
    job = tmp_path / "job.yaml"
    job.write_text("cell: {working_area: {min_mm: [-200, -700, -20], max_mm: [200, -250, 250]}}\n")
    out = tmp_path / "run"
    assert main(["run", str(scan), "--out", str(out), "--job", str(job), *VOXEL]) == 0, capsys.readouterr().err
    assert "working_area" in (out / "config.yaml").read_text()
    assert (out / "program.script").is_file()


@pytest.mark.parametrize("text, pattern", [
    ("process: {travel_speed_mm_s: 100000}", "travel_speed_mm_s: 100000 mm/s exceeds the safety limit 250"),
    ("process: {retract_speed_mm_s: 100000}", "retract_speed_mm_s: 100000 mm/s exceeds the safety limit 250"),
    ("path: {approach_mm: 0.001}", "approach_mm: 0.001 mm is below the minimum clearance 5 mm"),
    ("limits: {workspace_mm: {min_mm: [-1e9, -1e9, -1e9], max_mm: [1e9, 1e9, 1e9]}}", "workspace_mm: reaches beyond"),
    ("limits: {max_deviation_mm: 100}", "max_deviation_mm: 100 is above the hard ceiling 25"),
    ("tool: {tcp_mm: [0, 0, 0.1]}", "metres typed as millimetres"),
    ("path: {stepover_mm: 0.001}", "stepover_mm: expected at least 0.5 mm"),
    ("area: {mode: center, size_mm: [1900, 1900]}\npath: {stepover_mm: 0.5, point_spacing_mm: 0.2}",
     "more than the 100000 allowed"),
    ("area: {mode: edges, radius_mm: 1000}", "radius_mm: expected at most 20"),
    ("a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\nc: [*b, *b, *b, *b, *b]",
     "YAML aliases"),
    ("a: " + "[" * 5000 + "]" * 5000, "nested deeper than 32 levels"),
    ("1: a\nfoo: b", "unknown keys"),
])
def test_bad_jobs_are_refused_before_any_work(scan, tmp_path, capsys, text, pattern):
    job = tmp_path / "job.yaml"
    job.write_text(text + "\n")
    out = tmp_path / "run"
    code = main(["run", str(scan), "--out", str(out), "--job", str(job), *VOXEL])
    _one_line(capsys, code, 2, pattern)
    assert not out.exists()


def test_a_fifo_job_file_is_refused_not_waited_for(scan, tmp_path, capsys):
    fifo = tmp_path / "job.yaml"
    os.mkfifo(fifo)
    signal.alarm(20)  # a blocking read would hang the suite
    try:
        code = main(["run", str(scan), "--out", str(tmp_path / "run"), "--job", str(fifo)])
    finally:
        signal.alarm(0)
    _one_line(capsys, code, 2, "not a regular file")


# ---------------------------------------------------------------- implausible scans


def _same_pose(doc):
    for f in doc["frames"]:
        f["flange2base"] = doc["frames"][0]["flange2base"]


def _shifted_by_one(doc):
    poses = [f["flange2base"] for f in doc["frames"]]
    for f, p in zip(doc["frames"], poses[1:] + poses[:1]):
        f["flange2base"] = p


def _fx_tenth(doc):
    doc["camera"]["fx"] *= 0.1
    doc["camera"]["fy"] *= 0.1


@pytest.mark.parametrize("edit, check", [
    (_same_pose, "static-poses"),
    (_shifted_by_one, "view-agreement"),
    (lambda d: d.pop("cam2flange"), "hand-eye"),
    (_fx_tenth, "intrinsics"),
    (lambda d: d["camera"].update(fx=d["camera"]["fx"] * 2), "intrinsics"),
    (lambda d: [f["flange2base"][i].__setitem__(3, f["flange2base"][i][3] * 1000) for f in d["frames"]
                for i in range(3)], "robot-poses"),
])
def test_implausible_scans_give_no_program(scan, tmp_path, capsys, edit, check):
    bad = _mutated(scan, tmp_path, edit)
    out = tmp_path / "run"
    code = main(["run", str(bad), "--out", str(out), *VOXEL])
    _one_line(capsys, code, 1, f"implausible scan ({check})")
    assert not out.exists()


def test_an_implausible_scan_runs_only_with_the_explicit_flag(tmp_path, capsys):
    # A cell whose camera really sits at the flange (identity hand-eye), written without
    # cam2flange: refused, then accepted with the explicit override, which is on record.
    scan = tmp_path / "scan"
    simulate(scan, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="ideal", seed=3,
                             cam2flange=tuple(map(tuple, np.eye(4)))), progress=False)
    _mutated_in_place(scan, lambda d: d.pop("cam2flange"))
    out = tmp_path / "run"
    _one_line(capsys, main(["run", str(scan), "--out", str(out), *VOXEL]), 1, "implausible scan (hand-eye)")
    assert main(["run", str(scan), "--out", str(out), *VOXEL, "--allow-implausible", "hand-eye"]) == 0
    assert "hand-eye overridden" in capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert m["plausibility"]["hand-eye"]["ok"] is False and m["plausibility"]["view-agreement"]["ok"] is True
    assert any("hand-eye overridden" in w for w in m["warnings"])


def _mutated_in_place(scan, edit):
    doc = json.loads((scan / "scan.json").read_text())
    edit(doc)
    (scan / "scan.json").write_text(json.dumps(doc))


# ---------------------------------------------------------------- scan folders


def _png_header_claiming(path, width, height):
    """A valid-looking PNG header (IHDR) of a 16-bit grey image of the given size, no data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + b"\x00" * 64)


def test_bad_scan_folders_give_one_line_errors(scan, tmp_path, capsys):
    out = tmp_path / "run"
    bad = _mutated(scan, tmp_path, lambda d: d["frames"][1].update(depth="depth/000001.png\x00.txt"))
    _one_line(capsys, main(["run", str(bad), "--out", str(out)]), 2, "NUL byte")
    shutil.rmtree(bad)
    bad = _mutated(scan, tmp_path, lambda d: d["camera"].update(width=30000, height=30000))
    _one_line(capsys, main(["run", str(bad), "--out", str(out)]), 2, "larger than the")
    shutil.rmtree(bad)
    bad = _mutated(scan, tmp_path, lambda d: None)
    _png_header_claiming(bad / "depth" / "000002.png", 30000, 30000)
    _one_line(capsys, main(["run", str(bad), "--out", str(out)]), 2, "claims 30000x30000 pixels")
    shutil.rmtree(bad)
    bad = _mutated(scan, tmp_path, lambda d: None)
    (bad / "color" / "000001.png").unlink()
    os.mkfifo(bad / "color" / "000001.png")
    signal.alarm(20)
    try:
        _one_line(capsys, main(["run", str(bad), "--out", str(out)]), 2, "not a regular file")
    finally:
        signal.alarm(0)
    shutil.rmtree(bad)
    bad = _mutated(scan, tmp_path, lambda d: None)
    (bad / "scan.json").write_text("[" * 100000 + "]" * 100000)
    _one_line(capsys, main(["run", str(bad), "--out", str(out)]), 2, "invalid JSON")
    assert not out.exists()


def test_plan_on_a_corrupt_metrics_file(good_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    (run / "metrics.json").write_text('{"format": "cadless-metrics", ')
    _one_line(capsys, main(["plan", str(run), "--overwrite"]), 2, "metrics.json: invalid JSON")
    assert (run / "program.script").read_text() == (good_run / "program.script").read_text()
    (run / "metrics.json").write_text("null")   # the CLI fuzzer's case 81: valid JSON, not an object
    _one_line(capsys, main(["plan", str(run), "--overwrite"]), 2, "metrics.json: expected a JSON object")
    assert (run / "program.script").read_text() == (good_run / "program.script").read_text()


# ---------------------------------------------------------------- programs and output folders


def test_every_program_keeps_the_free_motion_limits(good_run):
    traj = json.loads((good_run / "trajectory.json").read_text())
    w = traj["waypoints"]
    free = [x for x in w if x["kind"] != "contact"]
    assert free and all(0 < x["speed_m_s"] <= 0.25 for x in free)
    by_seg = {}
    for x in w:
        by_seg.setdefault(x["segment"], []).append(x)
    for seg in by_seg.values():
        contact = [x for x in seg if x["kind"] == "contact"]
        for end, ref in ((seg[0], contact[0]), (seg[-1], contact[-1])):
            assert np.linalg.norm(np.subtract(end["position_m"], ref["position_m"])) >= 0.005


def test_a_failed_rerun_keeps_the_previous_program(scan, good_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    job = tmp_path / "job.yaml"
    job.write_text("area: {mode: color, rgb: [0, 0, 255], tolerance: 5}\n")
    code = main(["run", str(scan), "--out", str(run), "--job", str(job), "--overwrite", *VOXEL])
    _one_line(capsys, code, 1, "holds a previous program, which is kept")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_run_refuses_an_existing_folder_without_overwrite(scan, good_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    _one_line(capsys, main(["run", str(scan), "--out", str(run)]), 2, "pass --overwrite")
    _one_line(capsys, main(["plan", str(run)]), 2, "pass --overwrite")
    _one_line(capsys, main(["simulate", str(run)]), 2, "pass --overwrite")
    _one_line(capsys, main(["import", str(scan), str(run), "--format", "tum"]), 2, "pass --overwrite")
    assert main(["plan", str(run), "--overwrite"]) == 0, capsys.readouterr().err


def test_stale_temporary_folders_are_removed_at_the_next_start(scan, good_run, tmp_path, capsys):
    out = tmp_path / "run"
    dead = 2 ** 22 + 12345   # above the default pid_max: no such process
    for name in (f".run.tmp-{dead}-abc", ".run.tmp-legacy"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "model.ply").write_text("partial")
    (tmp_path / f".run.tmp-{os.getpid()}-live").mkdir()   # a live process's: left alone
    assert main(["run", str(scan), "--out", str(out), *VOXEL]) == 0, capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".run.tmp-{os.getpid()}-live", "run"]


def test_a_result_renamed_aside_by_a_killed_command_is_put_back(good_run, tmp_path, capsys):
    # Killed between "rename the old result aside" and "rename the new one in" (the
    # fallback where the atomic exchange is not available): the old result comes back.
    dead = 2 ** 22 + 12345
    shutil.copytree(good_run, tmp_path / f".run.old-{dead}")
    (tmp_path / f".run.tmp-{dead}-x").mkdir()
    _one_line(capsys, main(["plan", str(tmp_path / "run")]), 2, "pass --overwrite")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert (tmp_path / "run" / "program.script").read_text() == (good_run / "program.script").read_text()
