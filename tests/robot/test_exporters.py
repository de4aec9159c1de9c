"""Exporters (trajectory.json, program.script, CSV): units, conventions, golden files.

Golden files live in ``tests/golden/``. After an intended change of an exporter's output,
regenerate them and review the diff::

    CADLESS_REGEN_GOLDEN=1 .venv/bin/pytest tests/robot/test_exporters.py
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from cadless.geometry import make_transform, rotation_angle_rad, rotations_from_tool_z, rotvec_to_matrix
from cadless.robot.exporters import EXPORTERS, ExportContext, export
from cadless.robot.safety import SafetyLimits
from cadless.robot.urscript import blend_radii
from cadless.robot.urscript_lint import lint_urscript
from cadless.toolpath.modifiers import ApproachRetract, AttachProcess, Orient
from cadless.toolpath.job import ProcessSpec
from cadless.toolpath.types import ToolPath
from cadless.trajectory import Trajectory, read_trajectory, trajectory_to_json

GOLDEN = Path(__file__).resolve().parents[1] / "golden"


def small_trajectory() -> Trajectory:
    """Two passes: 5 points on a flat top (tool down) and 4 on a 30-degree slope."""
    x = np.linspace(0.0, 0.008, 5)
    flat = ToolPath.contact_only(np.column_stack([x, np.full(5, -0.47), np.full(5, 0.04)]),
                                 np.tile([0.0, 0.0, 1.0], (5, 1)), "center")
    s = np.linspace(0.0, 0.006, 4)
    n = np.array([0.0, math.sin(math.radians(30)), math.cos(math.radians(30))])
    d = np.array([0.0, math.cos(math.radians(30)), -math.sin(math.radians(30))])
    slope = ToolPath.contact_only(np.array([0.02, -0.45, 0.03]) + s[:, None] * d, np.tile(n, (4, 1)), "face front")
    segs = []
    for path in (flat, slope):
        for mod in (AttachProcess(ProcessSpec(speed_m_s=0.02, force_n=10.0)), Orient(), ApproachRetract(0.02, 0.1, 0.05)):
            path = mod(path)
        segs.append(path)
    return Trajectory.from_passes(segs, make_transform(None, (0.0, 0.0, 0.1)), 0.5, np.array([0.0, 0.0, 0.05]))


def _golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("CADLESS_REGEN_GOLDEN"):
        path.write_text(text)
    assert path.is_file(), f"{path} missing: regenerate with CADLESS_REGEN_GOLDEN=1"
    assert text == path.read_text(), f"{name} differs from the golden file (regenerate if intended)"


@pytest.mark.parametrize("name, golden", [("trajectory.json", "small_trajectory.json"),
                                          ("program.script", "small_program.script"),
                                          ("trajectory.csv", "small_trajectory.csv")])
def test_golden_files(name, golden):
    text = EXPORTERS[name](small_trajectory(), ExportContext())
    text = text.replace(f'"generator": "cadless {__import__("cadless").__version__}"', '"generator": "cadless"')
    text = text.replace(f"# cadless {__import__('cadless').__version__}:", "# cadless:")
    _golden(golden, text)


def test_trajectory_json_follows_the_contract():
    traj = small_trajectory()
    doc = json.loads(trajectory_to_json(traj))
    assert doc["format"] == "cadless-trajectory" and doc["version"] == 1 and doc["frame"] == "base"
    assert np.allclose(doc["tcp2flange"], traj.tcp2flange)
    w = doc["waypoints"]
    assert len(w) == len(traj) == 7 + 6
    for k in ("position_m", "rotvec_rad", "speed_m_s", "force_n", "segment"):
        assert all(k in x for x in w)
    assert [x["segment"] for x in w] == [0] * 7 + [1] * 6
    # Units: metres, m/s, newtons; approach/retract carry force 0.
    assert w[1]["position_m"] == pytest.approx([0.0, -0.47, 0.04])
    assert w[2]["speed_m_s"] == pytest.approx(0.02) and w[2]["force_n"] == 10.0
    assert w[0]["force_n"] == 0 and w[6]["force_n"] == 0 and w[0]["position_m"][2] == pytest.approx(0.06)
    # Rotation vectors are the UR convention: compare as rotations (geodesic angle), not numbers.
    for x, r in zip(w, traj.rotations):
        assert rotation_angle_rad(rotvec_to_matrix(x["rotvec_rad"]), r) < 1e-6
        assert rotvec_to_matrix(x["rotvec_rad"])[:, 2] @ -r[:, 2] < -0.999999   # tool z into the surface
    tool_down = rotvec_to_matrix(w[1]["rotvec_rad"])
    assert rotation_angle_rad(tool_down, rotvec_to_matrix([math.pi, 0.0, 0.0])) < 1e-6  # tool down, x = base x


def test_rotvecs_stay_continuous_near_pi():
    z = np.tile([0.0, 0.0, -1.0], (6, 1)) + np.array([[0.0, 1e-3 * (-1) ** i, 0.0] for i in range(6)])
    rots = rotations_from_tool_z(z, [1.0, 0.0, 0.0])
    p = ToolPath(np.zeros((6, 3)), -z, np.full(6, 0.02), np.full(6, 10.0), np.zeros(6, np.int8), rots)
    doc = json.loads(trajectory_to_json(Trajectory.from_passes([p], np.eye(4))))
    rv = np.array([x["rotvec_rad"] for x in doc["waypoints"]])
    assert np.all(np.linalg.norm(np.diff(rv, axis=0), axis=1) < 0.01)
    for v, r in zip(rv, rots):
        assert rotation_angle_rad(rotvec_to_matrix(v), r) < 1e-6


def test_round_trip_and_csv(tmp_path):
    traj = small_trajectory()
    written = export(traj, tmp_path, names=("trajectory.json", "trajectory.csv"))
    assert [p.name for p in written] == ["trajectory.json", "trajectory.csv"]
    back = read_trajectory(tmp_path / "trajectory.json")
    assert back.n_segments == 2
    np.testing.assert_allclose(back.positions_m, traj.positions_m, atol=1e-9)
    np.testing.assert_array_equal(back.kind, traj.kind)
    assert max(rotation_angle_rad(x, y) for x, y in zip(traj.rotations, back.rotations)) < 1e-6
    rows = list(csv.DictReader(io.StringIO((tmp_path / "trajectory.csv").read_text())))
    assert len(rows) == len(traj) and float(rows[1]["z_m"]) == pytest.approx(0.04)
    assert rows[0]["kind"] == "approach" and float(rows[2]["force_n"]) == 10.0


def test_program_is_lint_clean_and_force_controlled():
    text = EXPORTERS["program.script"](small_trajectory(), ExportContext())
    assert lint_urscript(text) == []
    for call in ("set_tcp(p[0, 0, 0.1, 0, 0, 0])", "set_payload(0.5, [0, 0, 0.05])", "force_mode_set_damping(",
                 "force_mode_set_gain_scaling(", "zero_ftsensor()", "tool_contact(", "end_force_mode()"):
        assert call in text
    lines = text.splitlines()
    first_zero = next(i for i, x in enumerate(lines) if "zero_ftsensor()" in x)
    first_force = next(i for i, x in enumerate(lines) if x.strip().startswith("force_mode("))
    touch = next(i for i, x in enumerate(lines) if x.strip().startswith("cadless_touch_stop(["))
    assert first_zero < touch < first_force               # zeroed unloaded, then touch, then force
    assert "[0, 0, 1, 0, 0, 0], [0, 0, 10, 0, 0, 0], 2," in lines[first_force]   # compliant along tool z
    assert text.count("movep(") == 4 + 3 and text.count("end_force_mode()") == 2


def test_blend_radii_below_half_a_segment():
    p = np.array([[0, 0, 0], [0.002, 0, 0], [0.0025, 0, 0], [0.006, 0, 0.0]])
    r = blend_radii(p, 0.4, 0.002)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert r[0] == 0 and r[-1] == 0
    assert np.all(r[1:-1] < 0.5 * np.minimum(step[:-1], step[1:]))


def test_limits_in_the_program_come_from_the_job():
    limits = SafetyLimits(max_force_n=30.0, max_approach_speed_m_s=0.008, max_deviation_m=0.005)
    text = EXPORTERS["program.script"](small_trajectory(), ExportContext(limits=limits))
    assert "[0.005, 0.005, 0.008, 0.17, 0.17, 0.17]" in text
    assert lint_urscript(text, max_approach_speed_m_s=0.008, max_deviation_m=0.005) == []


def test_export_command_reaches_every_format(tmp_path, capsys):
    """`cadless export RUN --format csv|urscript|json`: the golden trajectory in each format."""
    import shutil

    from cadless.cli import main
    from cadless.robot.urscript_lint import lint_urscript

    golden = Path(__file__).resolve().parents[1] / "golden"
    shutil.copy(golden / "small_trajectory.json", tmp_path / "trajectory.json")
    assert main(["export", str(tmp_path), "--format", "csv"]) == 0
    rows = (tmp_path / "trajectory.csv").read_text().splitlines()
    want = (golden / "small_trajectory.csv").read_text().splitlines()
    assert rows[0] == want[0] and len(rows) == len(want)
    got = np.array([[float(v) for v in r.split(",")[2:]] for r in rows[1:]])
    ref = np.array([[float(v) for v in r.split(",")[2:]] for r in want[1:]])
    np.testing.assert_allclose(got, ref, atol=2e-6)           # read back from JSON: 1e-6 rad rounding
    assert [r.split(",")[:2] for r in rows] == [r.split(",")[:2] for r in want]
    assert main(["export", str(tmp_path), "--format", "urscript", "--to", str(tmp_path / "p.script")]) == 0
    assert lint_urscript((tmp_path / "p.script").read_text()) == []
    capsys.readouterr()
    assert main(["export", str(tmp_path), "--format", "json"]) == 0
    assert capsys.readouterr().out == (golden / "small_trajectory.json").read_text()
    assert main(["export", str(tmp_path / "nowhere"), "--format", "csv"]) == 2
