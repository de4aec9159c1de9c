"""Safety limits: defaults, refusal of a job that asks for more, explicit raise, workspace box."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cadless.config import job_from_dict
from cadless.errors import ConfigError
from cadless.robot.safety import SafetyLimitError, SafetyLimits, check_trajectory, parse_limits
from cadless.toolpath.job import plan_job_from
from cadless.toolpath.types import ToolPath
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory


def test_defaults_are_the_integrators_limits():
    lim = SafetyLimits()
    assert lim.max_force_n == 30 and lim.max_speed_m_s == pytest.approx(0.1)
    assert lim.max_approach_speed_m_s == pytest.approx(0.01) and lim.max_deviation_m > 0


@pytest.mark.parametrize("process, field", [({"force_n": 31}, "force_n: 31 N exceeds the safety limit 30 N"),
                                            ({"speed_mm_s": 150}, "speed_mm_s: 150 mm/s exceeds"),
                                            ({"approach_speed_mm_s": 20}, "approach_speed_mm_s: 20 mm/s exceeds")])
def test_a_job_asking_for_more_is_refused_unless_raised(process, field):
    with pytest.raises(ConfigError, match=field + r".*raise limits\."):
        job_from_dict({"process": process})
    raised = {"max_force_n": 40, "max_speed_mm_s": 200, "max_approach_speed_mm_s": 25}
    job = job_from_dict({"process": process, "limits": raised})
    assert job.plan_job().limits.max_force_n == 40


def test_limits_section_is_validated():
    with pytest.raises(ConfigError, match=r"limits.max_force_n: 500 is above the hard ceiling 150"):
        parse_limits({"max_force_n": 500})
    with pytest.raises(ConfigError, match=r"limits: unknown keys \['max_force'\]"):
        parse_limits({"max_force": 5})
    with pytest.raises(ConfigError, match=r"limits.workspace_mm"):
        parse_limits({"workspace_mm": {"min_mm": [0, 0, 0], "max_mm": [0, 1, 1]}})
    lim = parse_limits({"workspace_mm": {"min_mm": [-100, -600, 0], "max_mm": [100, -300, 200]}})
    np.testing.assert_allclose(lim.workspace.min_m, [-0.1, -0.6, 0.0])


def _traj(force=10.0, speed=0.02, z=0.04):
    p = np.array([[0, -0.47, z + 0.02], [0, -0.47, z], [0.002, -0.47, z], [0.002, -0.47, z + 0.02]])
    kind = np.array([APPROACH, CONTACT, CONTACT, RETRACT], np.int8)
    rot = np.tile(np.diag([1.0, -1.0, -1.0]), (4, 1, 1))
    seg = ToolPath(p, np.tile([0, 0, 1.0], (4, 1)), np.array([0.1, 0.005, speed, 0.05]),
                   np.array([0, force, force, 0]), kind, rot)
    return Trajectory.from_passes([seg], np.eye(4))


def test_check_trajectory():
    lim = plan_job_from().limits
    check_trajectory(_traj(), lim)
    with pytest.raises(SafetyLimitError, match=r"force above 30 N at waypoints \[1, 2\]"):
        check_trajectory(_traj(force=35), lim)
    with pytest.raises(SafetyLimitError, match=r"contact speed above 100 mm/s at waypoints \[2\]"):
        check_trajectory(_traj(speed=0.2), lim)
    with pytest.raises(SafetyLimitError, match=r"outside the workspace box"):
        check_trajectory(_traj(z=-0.2), lim)


def _side_pass(retract_last):
    """A pass on a left face (tool z +x, tilted 5 deg up into the face), approach 20 mm out, then
    a retract 20 mm out and ``retract_last`` (base frame) after it."""
    tz = np.array([np.cos(np.radians(5.0)), 0.0, np.sin(np.radians(5.0))])
    x0 = np.array([-0.09, -0.51, 0.06])
    p = np.array([x0 - 0.02 * tz, x0, x0 + [0, 0.004, 0], x0 + [0, 0.004, 0] - 0.02 * tz, retract_last])
    kind = np.array([APPROACH, CONTACT, CONTACT, RETRACT, RETRACT], np.int8)
    y = np.array([0.0, 1.0, 0.0])
    rot = np.tile(np.column_stack([np.cross(y, tz), y, tz]), (5, 1, 1))
    seg = ToolPath(p, np.tile(-tz, (5, 1)), np.array([0.1, 0.005, 0.02, 0.05, 0.05]),
                   np.array([0, 10.0, 10.0, 0, 0]), kind, rot)
    return Trajectory.from_passes([seg], np.eye(4))


def test_the_clearance_rule_judges_the_poses_next_to_the_contact():
    """A lift 180 mm straight up after the retract pose of a side face whose tool z tilts 5 deg up
    is travel (the collision check's), not a retract pose 3.4 mm "inside" the face's plane
    (cadless simulate --randomize 307, left face: the program was refused); a retract pose
    itself 3 mm out still is refused."""
    lim = plan_job_from().limits
    x_ret = np.array([-0.09, -0.506, 0.06]) - 0.02 * np.array([np.cos(np.radians(5.0)), 0, np.sin(np.radians(5.0))])
    check_trajectory(_side_pass(x_ret + [0.0, 0.0, 0.18]), lim)
    bad = _side_pass(x_ret + [0.0, 0.0, 0.18])
    pos = bad.positions_m.copy()
    pos[3] = pos[2] - 0.003 * np.array([np.cos(np.radians(5.0)), 0, np.sin(np.radians(5.0))])
    with pytest.raises(SafetyLimitError, match=r"approach/retract waypoints \[3\] \(1 in all\) closer than 5 mm"):
        check_trajectory(dataclasses.replace(bad, positions_m=pos), lim)
