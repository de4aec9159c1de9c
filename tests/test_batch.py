"""``cadless batch``: one run folder per scan on local processes (and on Ray when installed), failures per scan."""

from __future__ import annotations

import json
import shutil

import pytest

from cadless.batch import BatchOptions, ScanOutcome, _retry_or_fail, run_batch, summary_table
from cadless.cli import main
from cadless.config import RunConfig
from cadless.scan.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    out = []
    for seed in (1, 2):
        s = root / f"scan{seed}"
        simulate(s, SimConfig(workpiece="box", views=4, image_scale=0.3, preset="d415", seed=seed), progress=False)
        out.append(s)
    broken = root / "broken"                 # a scan whose images are gone: fails on its input
    shutil.copytree(out[0], broken)
    shutil.rmtree(broken / "depth")
    return out, broken


def test_local_batch_runs_each_scan_and_reports_failures(scans, tmp_path, capsys):
    good, broken = scans
    assert main(["batch", *map(str, good), str(broken), str(good[0]), "--out", str(tmp_path / "runs"),
                 "--poses", "robot", "--workers", "2"]) == 1          # one scan failed
    table = capsys.readouterr().out
    assert "3 of 4 scans done" in table and "broken" in table
    doc = json.loads((tmp_path / "runs" / "batch.json").read_text())
    assert doc["format"] == "cadless-batch" and [s["status"] for s in doc["scans"]] == ["done", "done", "failed",
                                                                                        "done"]
    assert doc["scans"][2]["attempts"] == 1 and "depth" in doc["scans"][2]["error"]
    # The same scan twice: two folders, the same program.
    runs = tmp_path / "runs"
    assert (runs / "scan1" / "program.script").read_text() == (runs / "scan1-2" / "program.script").read_text()
    assert not (runs / "broken").exists()
    # A batch gives what `cadless run` gives.
    from cadless.pipeline import run

    ref = run(good[1], tmp_path / "ref", RunConfig(poses="robot")).out
    assert (ref / "trajectory.json").read_bytes() == (runs / "scan2" / "trajectory.json").read_bytes()


def test_existing_run_folders_are_refused_before_any_work(scans, tmp_path):
    good, _ = scans
    (tmp_path / "runs" / "scan1").mkdir(parents=True)
    (tmp_path / "runs" / "scan1" / "x").write_text("x")
    with pytest.raises(Exception, match="exists and is not empty"):
        run_batch(good, tmp_path / "runs", RunConfig(poses="robot"))


def test_a_dead_worker_is_retried_then_reported():
    pairs = [("/s/a", "/o/a")]
    attempts, retry, done = {0: 1}, [], {}
    _retry_or_fail(0, RuntimeError("killed"), pairs, attempts, BatchOptions(retries=1), retry, done)
    assert retry == [0] and not done
    attempts[0] = 2
    _retry_or_fail(0, RuntimeError("killed"), pairs, attempts, BatchOptions(retries=1), [], done)
    assert done[0].status == "failed" and "killed" in done[0].error and done[0].attempts == 2
    assert "0 of 1 scans done" in summary_table([done[0]])


def test_ray_batch_gives_the_local_results(scans, tmp_path):
    pytest.importorskip("ray")
    good, _ = scans
    local = run_batch(good, tmp_path / "local", RunConfig(poses="robot"), BatchOptions(workers=2))
    on_ray = run_batch(good, tmp_path / "ray", RunConfig(poses="robot"), BatchOptions(workers=2, ray="local"))
    assert [o.status for o in on_ray] == ["done", "done"]
    for a, b in zip(local, on_ray):
        assert isinstance(b, ScanOutcome) and a.figures["waypoints"] == b.figures["waypoints"]
        for name in ("model.ply", "trajectory.json", "program.script"):
            assert (tmp_path / "local" / a.out.rsplit("/", 1)[1] / name).read_bytes() == \
                (tmp_path / "ray" / b.out.rsplit("/", 1)[1] / name).read_bytes(), name
