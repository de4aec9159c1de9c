"""The dry run (issue 14): program-dryrun.script is program.script 20 mm off the surface, slower, checked.

A box 120 mm tall on the table in front of the UR5e, one pass on its top (tool down) and one
on its front face (tool z horizontal, into the face), both as program.script writes them;
the dry run's poses are read back from the two scripts and compared.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from cadless.errors import ConfigError
from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.robot.cellmodel import cell_model
from cadless.robot.collision import CellScene, CollisionError, repair_trajectory
from cadless.robot.cycletime import MotionParams, cycle_time
from cadless.robot.dryrun import DryRunConfig, dryrun_trajectory, plan_dryrun
from cadless.robot.exporters import DRYRUN_FILE, EXPORTERS, ExportContext, export
from cadless.robot.safety import SafetyLimitError, SafetyLimits
from cadless.robot.urscript_lint import lint_program
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

TCP2FLANGE = make_transform(None, (0.0, 0.0, 0.100))
TOP_Z = 0.12
FRONT_Y = -0.40
DOWN = np.diag([1.0, -1.0, -1.0])                                        # tool z = base -z
INTO_FRONT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # tool z = base -y
_POSE = re.compile(r"p\[([^\]]+)\]")


def _box_points(x=(-0.15, 0.15), y=(-0.55, FRONT_Y), z=TOP_Z, step=0.003, riser=None):
    """Surface points of a box (its top and sides), with an optional riser ((x0, x1), (y0, y1), height) on the top."""
    gx, gy = np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(y[0], y[1] + 1e-9, step))
    top = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, z)]
    if riser is not None:
        (x0, x1), (y0, y1), h = riser
        top[(top[:, 0] >= x0) & (top[:, 0] <= x1) & (top[:, 1] >= y0) & (top[:, 1] <= y1), 2] = h
    sides = [(xx, yy, hh) for hh in np.arange(0.0, z, step) for xx in np.arange(x[0], x[1] + 1e-9, step)
             for yy in y] + [(xx, yy, hh) for hh in np.arange(0.0, z, step) for yy in np.arange(y[0], y[1] + 1e-9, step)
                             for xx in x]
    return np.vstack([top, np.array(sides)])


def _passes(top_x=(-0.06, -0.02), front_x=(0.02, 0.06), top_y=-0.47, front_z=0.09, approach=0.02):
    rows = []
    for seg, (x0, x1), rot, at in ((0, top_x, DOWN, lambda x: (x, top_y, TOP_Z)),
                                   (1, front_x, INTO_FRONT, lambda x: (x, FRONT_Y, front_z))):
        z = rot[:, 2]
        xs = np.arange(x0, x1 + 1e-9, 0.002)
        rows.append((np.array(at(x0)) - approach * z, rot, APPROACH, seg, 0.1, 0.0))
        rows += [(np.array(at(x)), rot, CONTACT, seg, 0.005 if k == 0 else 0.02, 10.0) for k, x in enumerate(xs)]
        rows.append((np.array(at(x1)) - approach * z, rot, RETRACT, seg, 0.05, 0.0))
    return Trajectory(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), [r[4] for r in rows],
                      [r[5] for r in rows], [r[2] for r in rows], [r[3] for r in rows], TCP2FLANGE, 0.5,
                      np.zeros(3), ("center", "face front"))


def _cell(**kw):
    return cell_model(_box_points(**kw), TCP2FLANGE, table_plane=np.array([0, 0, 1.0, 0.0]))


def _checked(traj, **kw):
    """The program as planning leaves it: collision-checked and repaired (travel lifted)."""
    out, _ = repair_trajectory(traj, _box_points(**kw), CellScene(np.array([0, 0, 1.0, 0.0])))
    return out


def _program_params():
    return MotionParams()


def _poses(lines):
    return np.array([[float(v) for v in _POSE.search(line).group(1).split(",")] for line in lines])


def _contacts_by_segment(text, first_of_segment):
    """Per segment: the contact poses of a script (``first_of_segment(lines, i)``: the first one's line)."""
    out, lines = [], text.splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.strip().startswith("# segment ")] + [len(lines)]
    for a, b in zip(starts[:-1], starts[1:]):
        seg = [ln.strip() for ln in lines[a:b]]
        moves = [ln for ln in seg if ln.startswith("movep(")]
        out.append(_poses([first_of_segment(seg)] + moves))
    return out


def _program_first(seg):
    return next(ln for ln in seg if ln.startswith("force_mode(p["))


def _dry_first(seg):
    i = next(k for k, ln in enumerate(seg) if ln.startswith("movep("))
    return seg[i - 1]


def test_dryrun_poses_are_the_program_poses_offset_20_mm_along_tool_z():
    traj, rep = repair_trajectory(_passes(), _box_points(), CellScene(np.array([0, 0, 1.0, 0.0])))
    # Solved in the program's arm configuration, segment by segment (as the pipeline does).
    dry = plan_dryrun(traj, _cell(), _program_params(), program_joints_rad=rep.joints_rad)
    assert dry.problem is None, dry.problem
    assert np.abs(dry.joints_rad - rep.joints_rad).max() < 0.3   # 20 mm away: the same configuration
    assert dry.problem is None, dry.problem
    ctx = ExportContext(dryrun=dry)
    program, dry_text = EXPORTERS["program.script"](traj, ctx), EXPORTERS[DRYRUN_FILE](traj, ctx)
    prog = _contacts_by_segment(program, _program_first)
    dryp = _contacts_by_segment(dry_text, _dry_first)
    assert [len(p) for p in prog] == [len(p) for p in dryp] == [21, 21]
    for seg, (pp, dd) in enumerate(zip(prog, dryp)):
        z = np.array([rotvec_to_matrix(rv)[:, 2] for rv in pp[:, 3:]])
        np.testing.assert_allclose(dd[:, :3], pp[:, :3] - 0.020 * z, atol=2e-6)   # 6 decimals in the files
        np.testing.assert_allclose(dd[:, 3:], pp[:, 3:], atol=2e-6)              # same orientations
        offset = dd[:, :3] - pp[:, :3]
        if seg == 1:   # the front face: the offset is horizontal, towards the robot (+y), not up
            np.testing.assert_allclose(offset, np.tile([0.0, 0.020, 0.0], (len(offset), 1)), atol=2e-6)
        else:
            np.testing.assert_allclose(offset, np.tile([0.0, 0.0, 0.020], (len(offset), 1)), atol=2e-6)


def test_dryrun_has_no_force_mode_reduced_speeds_and_the_same_home():
    traj = _checked(_passes())
    dry = plan_dryrun(traj, _cell(), _program_params())
    ctx = ExportContext(dryrun=dry)
    text, program = EXPORTERS[DRYRUN_FILE](traj, ctx), EXPORTERS["program.script"](traj, ctx)
    code = "\n".join(ln.split("#")[0] for ln in text.splitlines())
    for call in ("force_mode(", "end_force_mode(", "zero_ftsensor(", "tool_contact(", "cadless_touch_stop("):
        assert call not in code, call
    assert lint_program(text, SafetyLimits()) == []
    v = [float(m) for m in re.findall(r"\bmove[lp]\(.*v=([0-9.]+)", code)]
    assert v and max(v) <= DryRunConfig().dryrun_max_speed_m_s + 1e-12
    prog_v = [float(m) for m in re.findall(r"\bmove[lp]\(.*v=([0-9.]+)", program)]
    assert max(v) <= 0.5 * max(prog_v) + 1e-12 and len(v) == len(prog_v) + 2   # + the moves down to the passes
    jv = [float(m) for m in re.findall(r"movej\(.*v=([0-9.]+)\)", code)]
    assert jv and max(jv) <= 0.5 * 0.5 + 1e-12
    homes = [ln.strip() for ln in program.splitlines() if ln.strip().startswith("movej(")]
    dry_homes = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("movej(")]
    assert [h.split(", a=")[0] for h in (homes[0], homes[-1])] == [h.split(", a=")[0] for h in (dry_homes[0],
                                                                                               dry_homes[-1])]
    # Half speed: the passes take twice as long (plus the ramps).
    slow = cycle_time(dry.trajectory, dry.joints_rad, DryRunConfig().motion(_program_params()))
    fast = cycle_time(traj, dry.joints_rad, _program_params())
    for s, f in zip(slow.segments, fast.segments):
        assert s.contact_s == pytest.approx(2 * (f.contact_s - 0.02 / 0.5) + 0.01 / 0.5, rel=1e-6)
    assert dry.to_json()["cycle_time_s"] == pytest.approx(slow.total_s, abs=1e-3)


def test_dryrun_is_refused_when_the_offset_pass_meets_the_part():
    """A pass on the top beside a 40 mm riser of the same part, 15 mm from it: the 20 mm radius
    tool meets the riser half way along the pass. The force program's own check refuses it
    (only the pad may touch the part, tests/robot/test_collision.py); a program checked
    without the riser (planned on a scan that did not see it) is refused by the dry run's."""
    riser = ((-0.01, 0.01), (-0.455, -0.43), TOP_Z + 0.04)
    top = _passes(top_x=(-0.06, 0.06))
    center = top.subset(np.flatnonzero(top.segment == 0), ("center",))
    with pytest.raises(CollisionError, match="tool"):
        _checked(center, riser=riser)
    traj = _checked(center)
    cell = _cell(riser=riser)
    dry = plan_dryrun(traj, cell, _program_params())
    assert dry.trajectory is None and dry.problem is not None
    assert "segment 0 (center)" in dry.problem and "tool" in dry.problem and "workpiece" in dry.problem
    with pytest.raises(SafetyLimitError, match="program-dryrun.script not written"):
        EXPORTERS[DRYRUN_FILE](traj, ExportContext(dryrun=dry))
    assert dry.to_json()["written"] is False and dry.to_json()["file"] is None
    # 40 mm from the riser the same pass is fine.
    far = _passes(top_x=(-0.06, 0.06), top_y=-0.495)
    far = _checked(far.subset(np.flatnonzero(far.segment == 0), ("center",)), riser=riser)
    assert plan_dryrun(far, cell, _program_params()).problem is None


def test_dryrun_is_refused_outside_the_workspace(tmp_path):
    from cadless.geometry import AxisBox

    traj = _checked(_passes())
    # The box's face on the side where the dry run (20 mm off each pose) reaches farthest past
    # the program goes half-way between the two.
    from cadless.robot.dryrun import dryrun_trajectory

    off = dryrun_trajectory(traj).positions_m
    lo, hi = np.array([-0.85, -0.85, -0.05]), np.array([0.85, 0.85, 0.9])
    past = np.r_[off.max(axis=0) - traj.positions_m.max(axis=0), traj.positions_m.min(axis=0) - off.min(axis=0)]
    k = int(np.argmax(past))
    assert past[k] > 0.01
    if k < 3:
        hi[k] = traj.positions_m[:, k].max() + past[k] / 2
    else:
        lo[k - 3] = traj.positions_m[:, k - 3].min() - past[k] / 2
    limits = SafetyLimits(workspace=AxisBox(tuple(lo), tuple(hi)))
    dry = plan_dryrun(traj, _cell(), _program_params(), limits)
    assert dry.problem is not None and "workspace" in dry.problem
    # The program itself is written; asking for the dry run writes nothing at all.
    with pytest.raises(SafetyLimitError):
        export(traj, tmp_path, ("trajectory.json", "program.script", DRYRUN_FILE),
               ExportContext(limits=limits, dryrun=dry))
    assert list(tmp_path.iterdir()) == []
    export(traj, tmp_path, ctx=ExportContext(limits=limits, dryrun=dry))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["program.script", "trajectory.json"]


def test_dryrun_of_another_trajectory_is_refused():
    traj = _checked(_passes())
    dry = plan_dryrun(traj, _cell(), _program_params())
    other = dryrun_trajectory(traj, DryRunConfig(dryrun_offset_m=0.03))
    with pytest.raises(SafetyLimitError, match="not this trajectory"):
        EXPORTERS[DRYRUN_FILE](other, ExportContext(dryrun=dry))
    with pytest.raises(SafetyLimitError, match="not collision-checked"):
        EXPORTERS[DRYRUN_FILE](traj, ExportContext())


@pytest.mark.parametrize("kw, field", [({"dryrun_offset_m": 0.001}, "dryrun_offset_m"),
                                       ({"dryrun_speed_factor": 1.5}, "dryrun_speed_factor"),
                                       ({"dryrun_max_speed_m_s": 0.5}, "dryrun_max_speed_m_s")])
def test_dryrun_config_is_checked(kw, field):
    with pytest.raises(ConfigError, match=f"export.{field}"):
        DryRunConfig(**kw).check()


def test_dryrun_enters_a_segment_in_the_programs_configuration():
    """A segment the program enters by a joint move in another arm configuration
    (robot.configuration) is entered so in the dry run too, with the same qnear."""
    from dataclasses import replace

    from cadless.robot.urscript import trajectory_to_dryrun_urscript, trajectory_to_urscript

    entry = np.array([0.1, -1.2, 1.3, -1.4, -1.5, 0.6])
    traj = replace(_passes(), entry_joints_rad=np.vstack([np.full(6, np.nan), entry]))
    qnear = "qnear=[0.1, -1.2, 1.3, -1.4, -1.5, 0.6])"
    for text in (trajectory_to_urscript(traj), trajectory_to_dryrun_urscript(dryrun_trajectory(traj))):
        seg0, seg1 = text.split("# segment 1")[0].split("# segment 0")[1], text.split("# segment 1")[1]
        first_move = next(ln.strip() for ln in seg1.splitlines() if ln.strip().startswith(("movej", "movel")))
        assert first_move.startswith("movej(get_inverse_kin(") and qnear in first_move, first_move
        assert qnear not in seg0
