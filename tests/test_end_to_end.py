"""One small end-to-end run through the CLI, and the CLI's behaviour on bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cadless.cli import main
from cadless.scan.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "scan"
    simulate(out, SimConfig(workpiece="box", views=5, image_scale=0.5, preset="d415", seed=3), progress=False)
    return out


def test_simulate_run_evaluate(small_scan, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(small_scan), "--out", str(out), "--voxel-mm", "2"]) == 0
    for name in ("model.ply", "workpiece.ply", "metrics.json", "config.yaml", "poses.json", "poses.tum"):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    assert m["format"] == "cadless-metrics" and m["version"] == 1 and m["frames"] == 5
    assert m["pose_source"] == "auto" and m["poses"]["used"] in ("hybrid", "robot") and m["accuracy"] is None
    assert set(m["timings_s"]) >= {"load", "poses", "fusion", "extraction", "planning", "export", "total"}
    assert 5 < m["acquisition_time_s"] < 30
    # The workpiece is the 127 x 99 x 40 mm box: its bounding box within a few mm.
    size = np.array(m["workpiece"]["bbox_max_m"]) - np.array(m["workpiece"]["bbox_min_m"])
    np.testing.assert_allclose(size, [0.127, 0.099, 0.038], atol=0.006)
    assert main(["evaluate", str(out), "--truth", str(small_scan / "truth")]) == 0
    acc = json.loads((out / "metrics.json").read_text())["accuracy"]
    assert acc["to_cad"]["mean"] < 0.0008          # half-resolution images, 2 mm voxels
    assert acc["from_cad"]["coverage_within_2mm"] > 0.9
    # Robot poses of the d415 preset: 0.3 mm / 0.05 deg hand-eye error, 0.1 mm robot noise.
    pa = json.loads((out / "metrics.json").read_text())["pose_accuracy"]
    assert pa["frames"] == 5 and 0.0001 < pa["ate_m"]["rmse"] < 0.0015
    # The whole default program (home, approach, pass, retract, home) against the
    # reconstructed scene in MuJoCo: no collision, every force within the limits.
    m = json.loads((out / "metrics.json").read_text())
    ex = m["execution"]
    assert ex["collisions"] == [] and ex["collision_checks"] > 500 and ex["home_moves"]
    assert ex["scene"]["table"] and ex["scene"]["camera"] and ex["scene"]["workpiece"] is not None
    assert m["force"]["verdict"]["ok"] and all(r["max_n"] < 30.0 for r in m["force"]["runs"])
    text = capsys.readouterr().out
    assert "workpiece -> CAD" in text and "camera poses (5 frames): ATE" in text
    assert "0 collision(s) with the reconstructed scene" in text


def test_saved_config_reproduces_the_run(small_scan, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(small_scan), "--out", str(a), "--voxel-mm", "2", "--seed", "7"]) == 0
    assert main(["run", str(small_scan), "--out", str(b), "--config", str(a / "config.yaml")]) == 0
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ma["points"] == mb["points"] and ma["model"]["voxel_size_m"] == 0.002


def _fails(argv, capsys, code, pattern):
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("cadless: error:"), err
    assert pattern in err, err


def test_bad_input_gives_one_line_and_no_output(small_scan, tmp_path, capsys):
    out = tmp_path / "out"
    _fails(["run", str(tmp_path / "nope"), "--out", str(out)], capsys, 2, "scan folder does not exist")
    broken = tmp_path / "broken"
    shutil.copytree(small_scan, broken)
    (broken / "depth" / "000002.png").write_bytes(b"not a png")
    _fails(["run", str(broken), "--out", str(out)], capsys, 2, "000002.png: not a PNG image")
    _fails(["run", str(small_scan), "--out", str(out), "--voxel-mm", "-1"], capsys, 2, "--voxel-mm")
    job = tmp_path / "job.yaml"
    job.write_text("cell: {working_area: {min_mm: [0, 0, 0], max_mm: [0, 10, 10]}}\n")
    _fails(["run", str(small_scan), "--out", str(out), "--job", str(job)], capsys, 2, "cell.working_area")
    # A working area with nothing in it: a stage error (exit 1), named.
    job.write_text("cell: {working_area: {min_mm: [2000, 2000, 0], max_mm: [2100, 2100, 100]}}\n")
    _fails(["run", str(small_scan), "--out", str(out), "--job", str(job)], capsys, 1, "working volume")
    _fails(["evaluate", str(tmp_path / "nothing"), "--truth", str(small_scan / "truth")], capsys, 2, "nothing")
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp folders left


def test_existing_output_is_kept_when_a_run_fails(small_scan, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old result")
    job = tmp_path / "job.yaml"
    job.write_text("cell: {working_area: {min_mm: [2000, 2000, 0], max_mm: [2100, 2100, 100]}}\n")
    # Without --overwrite an existing folder is refused before any work (one rule, every command).
    assert main(["run", str(small_scan), "--out", str(out), "--job", str(job)]) == 2
    assert main(["run", str(small_scan), "--out", str(out), "--job", str(job), "--overwrite"]) == 1
    assert (out / "keep.txt").read_text() == "old result"


def test_workpiece_not_in_any_view(tmp_path, capsys):
    scan = tmp_path / "scan"
    # The cameras look at an empty spot of the table; the box stands 0.57 m to the side.
    simulate(scan, SimConfig(views=5, image_scale=0.25, position_m=(-0.52, -0.47),
                             working_area_center_m=(0.05, -0.47), preset="ideal"), progress=False)
    _fails(["run", str(scan), "--out", str(tmp_path / "out"), "--voxel-mm", "3"], capsys, 1,
           "nothing on the table was seen")
    assert not (tmp_path / "out").exists()


def test_a_part_the_pipeline_was_not_tuned_on(tmp_path):
    """A user's STL (a 90 mm cylinder, 80 mm tall) placed off-centre and rotated."""
    import open3d as o3d

    stl = tmp_path / "cylinder.stl"
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=0.045, height=0.08, resolution=96, split=6)
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(stl), mesh)
    scan = tmp_path / "scan"
    simulate(scan, SimConfig(workpiece=str(stl), position_m=(0.06, -0.5), yaw_rad=0.4, views=5,
                             image_scale=0.5, preset="d415", seed=11), progress=False)
    out = tmp_path / "run"
    assert main(["run", str(scan), "--out", str(out), "--voxel-mm", "2"]) == 0
    assert main(["evaluate", str(out), "--truth", str(scan / "truth")]) == 0
    acc = json.loads((out / "metrics.json").read_text())["accuracy"]
    assert acc["to_cad"]["mean"] < 0.0008 and acc["from_cad"]["coverage_within_2mm"] > 0.9
