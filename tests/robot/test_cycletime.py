"""Cycle time of a program (issue 14): trapezoids by hand, a whole segment by hand, MuJoCo's clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cadless.geometry import make_transform
from cadless.robot.cycletime import (TOUCH_ACCEL_M_S2, ZERO_SETTLE_S, MotionParams, area_of, cycle_time,
                                     movep_chain_time_s, trapezoid_time_s)
from cadless.robot.frames import HOME_JOINTS_RAD, check_reachable_path
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

TCP2FLANGE = make_transform(None, (0.0, 0.0, 0.100))
DOWN = np.diag([1.0, -1.0, -1.0])


def _integrated_time_s(distance, speed, accel, dt=1e-5):
    """Rest-to-rest time by stepping the motion: accelerate, cruise, brake when the rest only just suffices."""
    s, v, t = 0.0, 0.0, 0.0
    while s < distance:
        if distance - s <= v * v / (2 * accel):
            v = max(v - accel * dt, accel * dt)   # braking (never quite 0 before the end)
        else:
            v = min(v + accel * dt, speed)
        s += v * dt
        t += dt
    return t


@pytest.mark.parametrize("distance, speed, accel", [(0.1, 0.05, 0.5), (0.001, 0.1, 0.5), (1.2, 0.5, 0.8)])
def test_trapezoid_against_the_integrated_motion(distance, speed, accel):
    assert trapezoid_time_s(distance, speed, accel) == pytest.approx(_integrated_time_s(distance, speed, accel),
                                                                     abs=2e-3)


def test_trapezoid_by_hand():
    # 100 mm at 50 mm/s, 0.5 m/s^2: 2 s at speed + 0.1 s lost to the two ramps.
    assert trapezoid_time_s(0.1, 0.05, 0.5) == pytest.approx(2.1)
    # 1 mm at 100 mm/s: never reaches the speed, a triangle 2 sqrt(d / a).
    assert trapezoid_time_s(0.001, 0.1, 0.5) == pytest.approx(2 * math.sqrt(0.001 / 0.5))
    assert trapezoid_time_s(0.0, 0.1, 0.5) == 0.0
    with pytest.raises(ValueError):
        trapezoid_time_s(0.1, 0.0, 0.5)


def test_blended_chain_is_one_trapezoid_and_a_zero_radius_stops():
    p = np.c_[np.arange(0, 0.0201, 0.002), np.zeros(11), np.zeros(11)]
    v = np.full(11, 0.02)
    r = np.r_[0.0, np.full(9, 0.0008), 0.0]
    assert movep_chain_time_s(p, v, r, 0.5) == pytest.approx(0.02 / 0.02 + 0.02 / 0.5)
    r[5] = 0.0   # a stop half way: two trapezoids of 10 mm
    assert movep_chain_time_s(p, v, r, 0.5) == pytest.approx(2 * (0.01 / 0.02 + 0.02 / 0.5))


def _one_pass(x0=-0.02, x1=0.02, y=-0.47, z=0.04, approach=0.02, speed=0.02, touch=0.005, retract=0.05, seg=0,
              label="center"):
    xs = np.arange(x0, x1 + 1e-9, 0.002)
    rows = [((x0, y, z + approach), APPROACH, 0.1, 0.0)]
    rows += [((x, y, z), CONTACT, touch if k == 0 else speed, 10.0) for k, x in enumerate(xs)]
    rows.append(((x1, y, z + approach), RETRACT, retract, 0.0))
    n = len(rows)
    return Trajectory(np.array([r[0] for r in rows]), np.repeat(DOWN[None], n, 0), [r[2] for r in rows],
                      [r[3] for r in rows], [r[1] for r in rows], np.full(n, seg), TCP2FLANGE, 0.5, np.zeros(3),
                      (label,))


def test_one_segment_by_hand():
    traj = _one_pass()
    ct = cycle_time(traj, params=MotionParams(home_joints_rad=None))
    (s,) = ct.segments
    assert s.approach_s == 0.0                       # the program starts at its first approach pose
    # sleep(0.2), then the touch-stop: 20 mm at 5 mm/s with the speedl ramp.
    assert s.touch_s == pytest.approx(ZERO_SETTLE_S + 0.02 / 0.005 + 0.005 / (2 * TOUCH_ACCEL_M_S2))
    assert s.contact_s == pytest.approx(0.04 / 0.02 + 0.02 / 0.5)     # 40 mm, 20 mm/s, a = 0.5 m/s^2
    assert s.retract_s == pytest.approx(0.02 / 0.05 + 0.05 / 0.5)     # 20 mm up at 50 mm/s
    assert ct.total_s == pytest.approx(s.total_s) and ct.home_return_s == 0.0
    doc = ct.to_json()
    assert doc["total_s"] == pytest.approx(ct.total_s, abs=1e-3) and doc["areas_s"] == {"center": doc["total_s"]}


def test_home_moves_and_travel_between_segments():
    a, b = _one_pass(seg=0, label="edges[0]"), _one_pass(x0=0.04, x1=0.08, seg=1, label="edges[1]")
    traj = Trajectory(np.vstack([a.positions_m, b.positions_m]), np.vstack([a.rotations, b.rotations]),
                      np.r_[a.speed_m_s, b.speed_m_s], np.r_[a.force_n, b.force_n], np.r_[a.kind, b.kind],
                      np.r_[a.segment, b.segment], TCP2FLANGE, 0.5, np.zeros(3), ("edges[0]", "edges[1]"))
    q = check_reachable_path(traj)
    ct = cycle_time(traj, q)
    home = np.asarray(HOME_JOINTS_RAD)
    lead = float(np.abs(q[0] - home).max())   # movej: the joint that turns most, 0.5 rad/s, 0.8 rad/s^2
    assert ct.segments[0].approach_s == pytest.approx(lead / 0.5 + 0.5 / 0.8 if lead >= 0.5 ** 2 / 0.8
                                                      else 2 * math.sqrt(lead / 0.8))
    # The travel: a movel from the first retract (x = 20 mm) to the second approach (x = 40 mm) at 100 mm/s.
    assert ct.segments[1].approach_s == pytest.approx(2 * math.sqrt(0.02 / 0.5))
    assert ct.home_return_s > 0 and ct.by_area() == {"edges": pytest.approx(ct.total_s - ct.home_return_s)}
    assert area_of("face front/1") == "face front" and area_of("") == "pass"


def test_contact_time_matches_the_mujoco_execution():
    """MuJoCo follows the passes at their speed (no ramps): its clock in the following phase
    agrees with the estimate of the contact time within 2 % (the estimate adds the ramps, v/a = 40 ms)."""
    pytest.importorskip("mujoco", reason="mujoco is not installed")
    from cadless.robot.execution import get_backend
    from cadless.robot.execution.heightfield import HeightField
    from synthetic_scenes import zigzag_trajectory

    xs, ys = np.arange(-0.06, 0.0601, 0.001), np.arange(-0.53, -0.4099, 0.001)
    plate = HeightField(np.full((len(ys), len(xs)), 0.04), xs, ys, 0.0)
    traj = zigzag_trajectory([0.0, -0.47, 0.04], size_m=(0.03, 0.01), force_n=10.0, rng=0)
    log = get_backend("mujoco", heightfield=plate).execute(traj)
    dt = float(np.median(np.diff(log.time_s)))
    sim_contact_s = float(log.following.sum()) * dt
    est = cycle_time(traj, params=MotionParams(home_joints_rad=None)).segments[0].contact_s
    assert est == pytest.approx(sim_contact_s, rel=0.02)
    assert sim_contact_s == pytest.approx(0.1 / 0.02, rel=0.02)   # 100 mm of path at 20 mm/s


def _two_passes():
    """Passes a and b 40 mm apart, their IK chain, and b's first waypoint."""
    a, b = _one_pass(seg=0, label="a"), _one_pass(x0=0.04, x1=0.08, seg=1, label="b")
    traj = Trajectory(np.vstack([a.positions_m, b.positions_m]), np.vstack([a.rotations, b.rotations]),
                      np.r_[a.speed_m_s, b.speed_m_s], np.r_[a.force_n, b.force_n], np.r_[a.kind, b.kind],
                      np.r_[a.segment, b.segment], TCP2FLANGE, 0.5, np.zeros(3), ("a", "b"))
    return traj, check_reachable_path(traj), int(np.flatnonzero(traj.segment == 1)[0])


def test_a_segment_entered_in_another_configuration_is_a_joint_move():
    """A segment with an entry configuration (robot.configuration) is reached by movej from where
    the previous one ended, timed by its leading joint, not as a movel."""
    from dataclasses import replace

    traj, q, first_b = _two_passes()
    entered = replace(traj, entry_joints_rad=np.vstack([np.full(6, np.nan), q[first_b]]))
    ct = cycle_time(entered, q)
    lead = float(np.abs(q[first_b] - q[first_b - 1]).max())
    expected = lead / 0.5 + 0.5 / 0.8 if lead >= 0.5 ** 2 / 0.8 else 2 * math.sqrt(lead / 0.8)
    assert ct.segments[1].approach_s == pytest.approx(expected)
    assert cycle_time(traj, q).segments[1].approach_s == pytest.approx(2 * math.sqrt(0.02 / 0.5))   # movel


def test_a_segment_entered_through_a_via_posture_times_both_joint_moves():
    """An entry with a via posture (robot.collision's joint route) is two movej: to the via,
    then into the entry, each timed by its leading joint."""
    from dataclasses import replace

    traj, q, first_b = _two_passes()
    via = q[first_b - 1] + np.array([0.0, -1.2, 0.0, 0.0, 0.0, 0.0])   # shoulder lifted 1.2 rad
    entered = replace(traj, entry_joints_rad=np.vstack([np.full(6, np.nan), q[first_b]]),
                      via_joints_rad=np.vstack([np.full(6, np.nan), via]))

    def movej(x, y):
        lead = float(np.abs(y - x).max())
        return lead / 0.5 + 0.5 / 0.8 if lead >= 0.5 ** 2 / 0.8 else 2 * math.sqrt(lead / 0.8)

    ct = cycle_time(entered, q)
    assert ct.segments[1].approach_s == pytest.approx(movej(q[first_b - 1], via) + movej(via, q[first_b]))
    assert ct.segments[1].approach_s > cycle_time(replace(entered, via_joints_rad=None), q).segments[1].approach_s + 2.0
