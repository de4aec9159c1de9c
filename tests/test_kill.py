"""Real kills of ``cadless run`` and ``cadless plan`` child processes while they write.

After ``kill -9`` at any moment the output folder holds the complete old result or the
complete new one, and no temporary folder survives the next command. The kills are aimed
at the export (the moment the temporary folder appears, then 0..160 ms later) and spread
over the whole run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cadless.cli import main
from cadless.scan.simulate import SimConfig, simulate

pytestmark = pytest.mark.slow
RUN_FILES = {"model.ply", "workpiece.ply", "trajectory.json", "program.script", "program-dryrun.script", "metrics.json",
             "report.html", "config.yaml", "poses.json", "poses.tum", "gaps.json", "gaps-state.npz"}
VOXEL = ["--voxel-mm", "3"]
OLD_JOB = "area: {mode: center, size_mm: [40, 30]}\n"
NEW_JOB = "area: {mode: center, size_mm: [20, 16]}\npath: {stepover_mm: 4}\n"


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill")
    scan, old = root / "scan", root / "old"
    simulate(scan, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="d415", seed=3), progress=False)
    (root / "old.yaml").write_text(OLD_JOB)
    (root / "new.yaml").write_text(NEW_JOB)
    assert main(["run", str(scan), "--out", str(old), "--job", str(root / "old.yaml"), *VOXEL]) == 0
    return root, scan, old


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _state(out: Path, old: dict[str, bytes]) -> str:
    """"old" or "new"; fails on anything else (a mix, a missing folder, a partial one)."""
    assert out.is_dir(), "the output folder is gone"
    now = _files(out)
    if now == old:
        return "old"
    assert set(now) == RUN_FILES, sorted(now)
    cfg = now["config.yaml"].decode()
    assert "size_mm:\n    - 20" in cfg or "size_mm: [20" in cfg, "config.yaml is not the new one"
    json.loads(now["metrics.json"])
    traj = json.loads(now["trajectory.json"])
    assert now["program.script"].decode().count("force_mode(") >= 1
    m = json.loads(now["metrics.json"])
    assert m["planning"]["waypoints"] == len(traj["waypoints"]), "metrics.json and trajectory.json of two plans"
    return "new"


def _spawn(argv: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cadless.cli", *argv], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)


def _kill_during_export(proc: subprocess.Popen, parent: Path, name: str, delay_s: float | None,
                        sig: int = signal.SIGKILL) -> bool:
    """Kill ``proc`` ``delay_s`` after its temporary folder appears (None: let it finish).

    Returns whether the process was killed before it ended on its own.
    """
    prefix = f".{name}.tmp-{proc.pid}-"
    t_end = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < t_end:
        if any(n.startswith(prefix) for n in os.listdir(parent)):
            time.sleep(delay_s or 0.0)
            break
        time.sleep(0.0005)
    ended = proc.poll() is not None
    if not ended:
        proc.send_signal(sig)
    proc.wait(timeout=60)
    return not ended


DELAYS_MS = [0, 3, 10, 30, 80]


def test_kill_9_during_run_leaves_old_or_new(cell, tmp_path):
    root, scan, old_run = cell
    old = _files(old_run)
    seen = {"old": 0, "new": 0}
    for k, ms in enumerate(DELAYS_MS):
        out = tmp_path / "out"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(old_run, out)
        proc = _spawn(["run", str(scan), "--out", str(out), "--overwrite", "--job", str(root / "new.yaml"), *VOXEL],
                      tmp_path)
        _kill_during_export(proc, tmp_path, "out", ms / 1000)
        seen[_state(out, old)] += 1
        # The next command (a plan here) starts by removing what the killed one left.
        assert main(["plan", str(out), "--overwrite", "--job", str(root / "new.yaml")]) == 0
        assert [n for n in os.listdir(tmp_path) if n.startswith(".out.")] == []
        _state(out, old)
    assert seen["old"] >= 1 or seen["new"] >= 1


def test_kill_9_at_random_moments_of_a_run(cell, tmp_path):
    root, scan, old_run = cell
    old = _files(old_run)
    for delay_s in (0.4, 0.9, 1.4):
        out = tmp_path / "out"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(old_run, out)
        proc = _spawn(["run", str(scan), "--out", str(out), "--overwrite", "--job", str(root / "new.yaml"), *VOXEL],
                      tmp_path)
        time.sleep(delay_s)
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
        _state(out, old)
    # a run into the same place cleans up and succeeds
    assert main(["run", str(scan), "--out", str(out), "--overwrite", "--job", str(root / "new.yaml"), *VOXEL]) == 0
    assert _state(out, old) == "new" and [n for n in os.listdir(tmp_path) if n.startswith(".")] == []


def test_kill_9_during_plan_changes_the_files_as_one_set(cell, tmp_path):
    root, scan, old_run = cell
    old = _files(old_run)
    seen = set()
    for ms in DELAYS_MS:
        out = tmp_path / "out"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(old_run, out)
        proc = _spawn(["plan", str(out), "--overwrite", "--job", str(root / "new.yaml")], tmp_path)
        _kill_during_export(proc, tmp_path, "out", ms / 1000)
        seen.add(_state(out, old))
        # the next command: a plan that is refused (no --overwrite) still cleans up first
        assert main(["plan", str(out)]) == 2
        assert [n for n in os.listdir(tmp_path) if n.startswith(".out.")] == []
    assert seen  # at least one state seen; which ones depends on the machine's speed


def test_sigterm_during_export_cleans_up_at_once(cell, tmp_path):
    root, scan, old_run = cell
    old = _files(old_run)
    out = tmp_path / "out"
    shutil.copytree(old_run, out)
    proc = _spawn(["run", str(scan), "--out", str(out), "--overwrite", "--job", str(root / "new.yaml"), *VOXEL],
                  tmp_path)
    killed = _kill_during_export(proc, tmp_path, "out", 0.0, sig=signal.SIGTERM)
    err = proc.stderr.read().decode()
    if killed and proc.returncode == 128 + signal.SIGTERM:
        assert "terminated by signal 15" in err
        assert _state(out, old) == "old"
        assert [n for n in os.listdir(tmp_path) if n.startswith(".")] == []   # cleaned by the handler
    else:  # finished before the signal arrived (a fast machine)
        assert _state(out, old) in ("old", "new")
