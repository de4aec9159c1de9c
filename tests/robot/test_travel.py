"""Travel a controller follows in the configuration it is in (issue 14): checker and execution agree.

Ground truth is the UR5e's kinematics and MuJoCo's execution. A box 120 mm tall, a pass on
its top (tool down) and one on its front face (tool horizontal): followed continuously, the
straight ``movel`` between them ends in another arm configuration than the inverse
kinematics nearest to its start at the front face's approach (what a waypoint-by-waypoint
chain assumed), and in both the wrist is in the table. The collision check must follow the
move as the controller does, refuse it, and route the travel by joint moves it checked.
"""

from __future__ import annotations

import numpy as np
import pytest

from cadless.robot.cellmodel import cell_model
from cadless.robot.collision import CellScene, chained_joints, repair_trajectory, waypoints_of
from cadless.robot.frames import (HOME_JOINTS_RAD, MAX_JOINT_STEP_RAD, chain_moves, check_reachable_path,
                                  executed_chain)
from cadless.robot.kinematics import UR5E
from cadless.robot.urscript import trajectory_to_urscript
from cadless.trajectory import CONTACT, trajectory_from_dict, trajectory_to_json
from test_dryrun import FRONT_Y, TCP2FLANGE, TOP_Z, _box_points, _passes

TABLE = np.array([0.0, 0.0, 1.0, 0.0])


def _entry_index(traj):
    return int(np.flatnonzero(traj.segment == 1)[0])


def test_the_straight_travel_ends_in_another_configuration_inside_the_table():
    traj = _passes()
    sparse = check_reachable_path(traj)                  # waypoint by waypoint, nearest to the one before
    i = _entry_index(traj)
    q, ok, jump = chain_moves(UR5E, traj.positions_m[i - 1:i + 1], traj.rotations[i - 1:i + 1], TCP2FLANGE,
                              np.array([0.0, 0.005]), sparse[i - 1])
    assert ok.all() and jump[1] < MAX_JOINT_STEP_RAD      # a continuous move ...
    assert np.abs(q[1] - sparse[i]).max() > 1.0           # ... into another configuration
    cell = cell_model(_box_points(), TCP2FLANGE, table_plane=TABLE)
    c_sparse, c_cont = cell.clearance(np.vstack([sparse[i], q[1]]))[0]
    assert c_sparse < -0.05 and c_cont < -0.05            # the wrist in the table either way
    # The collision check's joints are the continuous ones.
    qc, okc = chained_joints(cell, waypoints_of(traj), TCP2FLANGE, np.array(HOME_JOINTS_RAD))
    np.testing.assert_allclose(qc[i], q[1], atol=1e-9)


def test_a_travel_that_changes_configuration_gets_a_checked_joint_route():
    traj = _passes()
    out, rep = repair_trajectory(traj, _box_points(), CellScene(TABLE))
    entry = out.entry_joint(1)
    assert np.isfinite(entry).all(), rep.notes                     # segment 1 entered by a joint move
    assert rep.report.to_json()["min_free_clearance_m"] >= 0.010 - 1e-9
    assert not rep.report.flip.any()
    # The executed chain (from the entry) never jumps, and the passes are the planned poses.
    q, ok, jump = executed_chain(UR5E, out.positions_m, out.rotations, out.kind, out.segment, out.entry_joints_rad,
                                 TCP2FLANGE, np.array(HOME_JOINTS_RAD))
    assert ok.all() and jump.max() < MAX_JOINT_STEP_RAD
    np.testing.assert_allclose(q, rep.joints_rad, atol=1e-9)
    c = out.kind == CONTACT
    assert np.allclose(np.sort(out.positions_m[c], axis=0), np.sort(traj.positions_m[traj.kind == CONTACT], axis=0))
    # trajectory.json and program.script carry the route: a movej through the via, if any, then the entry.
    back = trajectory_from_dict(__import__("json").loads(trajectory_to_json(out)))
    np.testing.assert_allclose(back.entry_joint(1), entry, atol=1e-8)
    script = trajectory_to_urscript(out)
    seg1 = script[script.index("# segment 1"):]
    moves = [line.strip() for line in seg1.splitlines() if line.strip().startswith("movej")]
    via = out.via_joint(1)
    if np.isfinite(via).all():
        np.testing.assert_allclose(back.via_joint(1), via, atol=1e-8)
        assert moves[0].startswith("movej([") and moves[1].startswith("movej(get_inverse_kin(")
    else:
        assert moves[0].startswith("movej(get_inverse_kin(")


def test_mujoco_executes_the_routed_travel_without_configuration_change_or_collision():
    pytest.importorskip("mujoco", reason="mujoco is not installed")
    from cadless.robot.execution import get_backend
    from cadless.robot.execution.heightfield import HeightField
    from cadless.robot.execution.scene import execution_scene

    xs, ys = np.arange(-0.25, 0.2501, 0.001), np.arange(-0.65, -0.2999, 0.001)
    gx, gy = np.meshgrid(xs, ys)
    hf = HeightField(np.where((gx >= -0.15) & (gx <= 0.15) & (gy >= -0.55) & (gy <= FRONT_Y), TOP_Z, 0.0), xs, ys, 0.0)
    scene = execution_scene(_box_points(), TCP2FLANGE, table_plane=TABLE)
    traj = _passes()
    # As planned before: the straight travel. The execution follows it continuously and notes
    # that it ends in another configuration, and the arm meets the table.
    straight = get_backend("mujoco", heightfield=hf, scene=scene).execute(traj)
    assert straight.info["configuration_changes"] and straight.info["collisions"]
    out, _ = repair_trajectory(traj, _box_points(), CellScene(TABLE))
    log = get_backend("mujoco", heightfield=hf, scene=scene).execute(out)
    assert log.info["configuration_changes"] == [] and log.info["collisions"] == []
