"""No arm flip inside a contact pass (issue 14): tool turns, joint-move entries, splits.

Ground truth is the UR5e's closed-form kinematics: after :func:`resolve_configurations` the
program's joints, chained as the controller chains them, never step more than
``MAX_JOINT_STEP_RAD`` between two contact waypoints, and every pose is still the planned
one up to the tool's free turn about its own axis.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cadless.errors import UnreachableError
from cadless.robot.configuration import resolve_configurations, rz
from cadless.robot.frames import MAX_JOINT_STEP_RAD, check_reachable_path
from cadless.robot.urscript import trajectory_to_urscript as to_urscript
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory, trajectory_from_dict, trajectory_to_json

DOWN = np.diag([1.0, -1.0, -1.0])   # tool z pointing down


def _pass(x0, y, z, turns_deg, n=40, length_m=0.06):
    """Approach, n contact waypoints along +x with the tool turning about its axis, retract."""
    ang = np.radians(np.linspace(*turns_deg, n))
    pos = np.c_[x0 + np.linspace(0, length_m, n), np.full(n, y), np.full(n, z)]
    rot = np.array([DOWN @ rz(a) for a in ang])
    up = np.array([0, 0, 0.02])
    return (np.vstack([pos[:1] + up, pos, pos[-1:] + up]), np.concatenate([rot[:1], rot, rot[-1:]]),
            np.r_[APPROACH, np.full(n, CONTACT), RETRACT])


def _trajectory(passes):
    pos, rot, kind, seg = [], [], [], []
    for s, (p, r, k) in enumerate(passes):
        pos.append(p), rot.append(r), kind.append(k), seg.append(np.full(len(p), s))
    kind = np.concatenate(kind)
    n = len(kind)
    tcp = np.eye(4)
    tcp[2, 3] = 0.1
    return Trajectory(np.vstack(pos), np.concatenate(rot), np.full(n, 0.02), np.where(kind == CONTACT, 10.0, 0.0),
                      kind, np.concatenate(seg), tcp, labels=tuple(f"pass {s}" for s in range(len(passes))))


def _max_contact_step(traj, joints):
    c = traj.kind == CONTACT
    pair = c[1:] & c[:-1] & (traj.segment[1:] == traj.segment[:-1])
    return float(np.abs(np.diff(joints, axis=0)).max(axis=1)[pair].max())


def test_a_pass_that_would_run_the_wrist_past_its_limit_is_turned():
    # The first pass winds the tool 330 deg about its axis; the second winds on by 200 deg: the
    # last wrist joint (+-360 deg) cannot follow, so the chain jumps back by a full turn.
    traj = _trajectory([_pass(-0.05, -0.45, 0.05, (0, 330)), _pass(-0.05, -0.40, 0.05, (330, 530))])
    with pytest.raises(UnreachableError, match="configuration change|not reachable"):
        check_reachable_path(traj)
    fixed, notes = resolve_configurations(traj)
    joints = check_reachable_path(fixed)
    assert _max_contact_step(fixed, joints) <= MAX_JOINT_STEP_RAD
    assert any("turned" in n or "joint move" in n or "split" in n for n in notes)
    # Positions unchanged; tool z unchanged (only the free turn about it).
    assert np.allclose(fixed.positions_m, traj.positions_m)
    assert np.allclose(fixed.rotations[:, :, 2], traj.rotations[:, :, 2], atol=1e-12)


def test_a_feasible_job_is_left_as_it_is():
    traj = _trajectory([_pass(-0.05, -0.45, 0.05, (0, 20)), _pass(-0.05, -0.40, 0.05, (0, -20))])
    fixed, notes = resolve_configurations(traj)
    assert fixed is traj and notes == []


def test_entry_configuration_round_trips_and_becomes_a_joint_move():
    traj = _trajectory([_pass(-0.05, -0.45, 0.05, (0, 20)), _pass(-0.05, -0.40, 0.05, (0, 0))])
    q = check_reachable_path(traj)
    entry = np.full((2, 6), np.nan)
    q0 = q[np.flatnonzero(traj.segment == 1)[0]]
    entry[1] = q0 - np.sign(q0[5]) * np.radians([0, 0, 0, 0, 0, 360])  # the same pose, the wrist one turn round
    t2 = Trajectory(traj.positions_m, traj.rotations, traj.speed_m_s, traj.force_n, traj.kind, traj.segment,
                    traj.tcp2flange, labels=traj.labels, entry_joints_rad=entry)
    back = trajectory_from_dict(json.loads(trajectory_to_json(t2)))
    assert np.isnan(back.entry_joints_rad[0]).all() and np.allclose(back.entry_joints_rad[1], entry[1], atol=1e-9)
    joints = check_reachable_path(back)
    assert abs(joints[np.flatnonzero(traj.segment == 1)[0], 5] - entry[1, 5]) < 1e-6   # chained from the entry
    script = to_urscript(back)
    seg1 = script[script.index("# segment 1"):]
    assert "another arm configuration" in seg1
    assert seg1.split("\n")[3].lstrip().startswith("movej(get_inverse_kin(") and f"{entry[1, 5]:.6f}"[:6] in seg1


def test_malformed_entry_joints_name_the_field():
    doc = json.loads(trajectory_to_json(_trajectory([_pass(-0.05, -0.45, 0.05, (0, 20))])))
    doc["segments"][0]["entry_joints_rad"] = [0, 1, "x"]
    with pytest.raises(Exception, match=r"segments\[0\]\.entry_joints_rad"):
        trajectory_from_dict(doc)


def test_four_area_job_on_the_lying_cylinder_plans_without_a_flip(tmp_path):
    """The four-area job of issue 14 (top centre, front face, left face, edges) on the
    cylinder lying on its side: planned, collision-checked, no configuration change."""
    from cadless.config import RunConfig, job_from_dict
    from cadless.pipeline import run
    from cadless.scan.sim_options import SimOptions, sim_config_from_options
    from cadless.scan.simulate import simulate
    from cadless.trajectory import read_trajectory

    simulate(tmp_path / "scan", sim_config_from_options(SimOptions(workpiece="cylinder_lying", image_scale=0.5, seed=0,
                                                                   preset="d415")), progress=False)
    job = job_from_dict({"path": {"pattern": "zigzag", "stepover_mm": 5, "point_spacing_mm": 2},
                         "process": {"speed_mm_s": 20, "force_n": 10},
                         "areas": [{"mode": "center"}, {"mode": "face", "face": "front"},
                                   {"mode": "face", "face": "left"}, {"mode": "edges"}]})
    res = run(tmp_path / "scan", tmp_path / "run", RunConfig(seed=0, poses="robot", job=job))
    assert res.metrics["planning"]["ok"], res.metrics["planning"]
    traj = read_trajectory(tmp_path / "run" / "trajectory.json")
    assert _max_contact_step(traj, check_reachable_path(traj)) <= MAX_JOINT_STEP_RAD
    assert res.metrics["planning"]["motion"]["min_free_clearance_m"] >= 0.010 - 1e-6
