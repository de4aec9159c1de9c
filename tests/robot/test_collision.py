"""Collision model and checked motion (issue 14), on synthetic cells with known geometry.

A 200 x 150 x 40 mm slab on the table in front of the UR5e (true surfaces known), two
short passes on its top, a 200 mm tall block between them (the scene, not the workpiece),
and keep-out boxes.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from cadless.geometry import make_transform
from cadless.robot.cellmodel import BODIES, OBJECTS, cell_model
from cadless.robot.collision import (CollisionConfig, CollisionError, check_and_repair, repair_trajectory,
                                     waypoints_of)
from cadless.robot.frames import HOME_JOINTS_RAD, check_reachable_path
from cadless.robot.kinematics import UR5E
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

TCP2FLANGE = make_transform(None, (0.0, 0.0, 0.100))
CAM2FLANGE = make_transform(np.diag([-1.0, -1.0, 1.0]), (0.0, -0.07, 0.04))
TOP_Z = 0.04
DOWN = np.diag([1.0, -1.0, -1.0])        # tool z = base -z


def _slab_points(x=(-0.20, 0.20), y=(-0.55, -0.40), z=TOP_Z, step=0.002):
    gx, gy = np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(y[0], y[1] + 1e-9, step))
    top = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, z)]
    sides = []
    for h in np.arange(0.0, z, step):
        for xx in np.arange(x[0], x[1] + 1e-9, step):
            sides += [(xx, y[0], h), (xx, y[1], h)]
        for yy in np.arange(y[0], y[1] + 1e-9, step):
            sides += [(x[0], yy, h), (x[1], yy, h)]
    return np.vstack([top, np.array(sides)])


def _block_points(x=(-0.015, 0.015), y=(-0.52, -0.42), z=(0.0, 0.15), step=0.004):
    g = np.stack(np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(y[0], y[1] + 1e-9, step),
                             np.arange(z[0], z[1] + 1e-9, step)), -1).reshape(-1, 3)
    lo, hi = np.array([x[0], y[0], z[0]]), np.array([x[1], y[1], z[1]])
    on_surface = np.any((np.abs(g - lo) < 1e-9) | (np.abs(g - hi) < 1e-9), axis=1)
    return g[on_surface]


def _two_passes(x_a=(-0.17, -0.13), x_b=(0.13, 0.17), y=-0.47, approach=0.02):
    rows = []
    for seg, (x0, x1) in enumerate((x_a, x_b)):
        xs = np.arange(x0, x1 + 1e-9, 0.002)
        rows.append(((x0, y, TOP_Z + approach), APPROACH, seg, 0.1, 0.0))
        rows += [((x, y, TOP_Z), CONTACT, seg, 0.005 if k == 0 else 0.02, 10.0) for k, x in enumerate(xs)]
        rows.append(((x1, y, TOP_Z + approach), RETRACT, seg, 0.05, 0.0))
    p = np.array([r[0] for r in rows])
    n = len(rows)
    return Trajectory(p, np.repeat(DOWN[None], n, 0), [r[3] for r in rows], [r[4] for r in rows],
                      [r[1] for r in rows], [r[2] for r in rows], TCP2FLANGE, 0.5, np.zeros(3), ("a", "b"))


def _cell(scene=None, boxes=None):
    return cell_model(_slab_points(), TCP2FLANGE, scene_points_m=scene, table_plane=np.array([0, 0, 1.0, 0.0]),
                      cam2flange=CAM2FLANGE, keepout_boxes_m=boxes)


def _joints_at(p, r=DOWN):
    tcp2base = make_transform(r, p)
    return UR5E.inverse(tcp2base @ np.linalg.inv(TCP2FLANGE), HOME_JOINTS_RAD)[0]


@pytest.mark.parametrize("height", [0.005, 0.012, 0.030])
def test_clearance_of_the_tool_above_the_slab_is_its_true_height(height):
    cell = _cell()
    q = _joints_at((0.0, -0.47, TOP_Z + height))
    c, body, obj = cell.clearance(q[None])
    # The tool's flat end is the closest body; the sphere model lies inside it by at most its error.
    assert BODIES[body[0]] == "tool" and OBJECTS[obj[0]] == "workpiece"
    assert height - 0.0015 <= c[0] <= height + cell.model_error_m + 0.0015
    assert cell.robot_clearance(q[None])[0] <= height + 0.0015
    # In a contact pass the tool may touch the part: then something else is the closest.
    c_contact, body_c, _ = cell.clearance(q[None], np.array([True]))
    assert BODIES[body_c[0]] != "tool" or c_contact[0] > height + 0.005


def test_inside_the_part_is_negative_and_the_table_counts():
    cell = _cell()
    q = _joints_at((0.0, -0.47, TOP_Z - 0.01))      # 10 mm into the slab
    assert cell.clearance(q[None])[0][0] < -0.008
    q_side = _joints_at((0.0, -0.30, 0.01))          # beside the slab, 10 mm above the table
    c, body, obj = cell.clearance(q_side[None])
    assert c[0] < 0.011 and OBJECTS[obj[0]] == "table"


def test_straight_travel_is_clear_without_the_block():
    traj = _two_passes()
    rep = check_and_repair(waypoints_of(traj), TCP2FLANGE, _cell())
    assert len(rep.waypoints.positions_m) == len(traj)             # nothing to repair
    assert rep.report.to_json()["min_free_clearance_m"] >= 0.010
    assert rep.notes == []


def test_travel_through_a_block_is_lifted_over_it():
    traj = _two_passes()
    cell = _cell(scene=_block_points())
    from cadless.robot.collision import Motion, check_motion
    w = waypoints_of(traj)
    q = check_reachable_path(traj)
    straight = check_motion(Motion(w.positions_m, w.rotations, w.kind, w.segment, q), cell, TCP2FLANGE)
    travel = int(np.flatnonzero(w.segment == 1)[0])                # the move into b's approach
    assert straight.clearance_m[travel] < 0 and OBJECTS[straight.obj[travel]] == "scene"
    fixed, rep = repair_trajectory(traj, _slab_points(), _scene_of(cell))
    assert any("re-routed" in n for n in rep.notes)
    assert rep.report.to_json()["min_free_clearance_m"] >= 0.010
    # The travel goes over the block's top (150 mm) with the tool and camera clear of it.
    free = fixed.kind != CONTACT
    assert fixed.positions_m[free, 2].max() > 0.15 + 0.010
    assert np.array_equal(fixed.positions_m[fixed.contact], traj.positions_m[traj.contact])
    check_reachable_path(fixed)


def _scene_of(cell):
    from cadless.robot.collision import CellScene

    h = cell.maps[1].heights_m
    rr, cc = np.nonzero(np.isfinite(h))
    pts = np.c_[cell.maps[1].origin_m[0] + cc * cell.maps[1].cell_m, cell.maps[1].origin_m[1] + rr * cell.maps[1].cell_m,
                h[rr, cc]]
    return CellScene(np.array([0, 0, 1.0, 0.0]), pts, CAM2FLANGE)


def test_a_pass_nothing_can_reach_is_refused_naming_segment_and_body():
    # A keep-out box over pass b, from the table to 1 m: no route, no part of the pass clear.
    boxes = np.array([[[0.12, -0.50, 0.0], [0.18, -0.44, 1.0]]])
    with pytest.raises(CollisionError) as e:
        check_and_repair(waypoints_of(_two_passes()), TCP2FLANGE, _cell(boxes=boxes))
    msg = str(e.value)
    assert "segment 1 (b)" in msg and "keep-out box" in msg and "refused" in msg and "\n" not in msg


def test_a_pad_meeting_the_table_is_trimmed_from_the_pass():
    # Pass a runs off the slab's edge (x = -0.2 m) onto the table: the waypoints there would
    # push the pad into the table (only the workpiece may be touched); they are dropped.
    traj = _two_passes()
    p = traj.positions_m.copy()
    idx = np.flatnonzero((traj.segment == 0) & traj.contact)[:5]
    p[idx, 0] = -0.23 - 0.002 * np.arange(5)[::-1]
    p[idx, 2] = 0.0
    p[np.flatnonzero(traj.segment == 0)[0]] = p[idx[0]] + (0, 0, 0.02)
    traj = Trajectory(p, traj.rotations, traj.speed_m_s, traj.force_n, traj.kind, traj.segment, TCP2FLANGE,
                      0.5, np.zeros(3), traj.labels)
    rep = check_and_repair(waypoints_of(traj), TCP2FLANGE, _cell())
    w = rep.waypoints
    assert ((w.kind == CONTACT) & (w.positions_m[:, 2] < 0.01)).sum() == 0
    assert ((w.kind == CONTACT) & (w.segment == 0)).sum() >= 15      # the rest of pass a is kept
    assert any("dropped" in n for n in rep.notes)
    assert rep.report.to_json()["min_contact_clearance_m"] >= 0.002


def test_checking_a_250_waypoint_program_is_fast():
    rows = []
    for y in np.linspace(-0.53, -0.42, 3):
        t = _two_passes(x_a=(-0.12, -0.04), x_b=(0.04, 0.12), y=y)
        rows.append(t)
    p = np.vstack([t.positions_m for t in rows])
    n = len(p)
    seg = np.concatenate([t.segment + 2 * i for i, t in enumerate(rows)])
    traj = Trajectory(p, np.repeat(DOWN[None], n, 0), np.concatenate([t.speed_m_s for t in rows]),
                      np.concatenate([t.force_n for t in rows]), np.concatenate([t.kind for t in rows]), seg,
                      TCP2FLANGE, 0.5, np.zeros(3), tuple(f"p{i}" for i in range(6)))
    assert 240 <= n <= 270
    cell = _cell()
    check_and_repair(waypoints_of(traj), TCP2FLANGE, cell)   # warm-up
    t0 = time.process_time()
    rep = check_and_repair(waypoints_of(traj), TCP2FLANGE, cell)
    cpu = time.process_time() - t0
    assert rep.report.to_json()["min_free_clearance_m"] >= 0.010
    assert cpu < 1.5, f"{cpu:.2f} s of CPU for {n} waypoints"   # target 0.5 s; CPU time (the machine is shared)


def _riser_points(x=(-0.20, 0.20), y=(-0.46, -0.40), height=0.015, step=0.002):
    """A strip of the workpiece ``height`` above the slab's top (a step in the part), its
    wall at ``y[0]``, with the wall's face."""
    gx, gy = np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(y[0], y[1] + 1e-9, step))
    top = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, TOP_Z + height)]
    xs, zs = np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(TOP_Z, TOP_Z + height, step))
    wall = np.c_[xs.ravel(), np.full(xs.size, y[0]), zs.ravel()]
    return np.vstack([top, wall])


def _riser_cell(**riser):
    return cell_model(np.vstack([_slab_points(), _riser_points(**riser)]), TCP2FLANGE,
                      table_plane=np.array([0, 0, 1.0, 0.0]), cam2flange=CAM2FLANGE)


def test_in_a_contact_pass_only_the_pad_layer_may_touch_the_part():
    cell = cell_model(_slab_points(), TCP2FLANGE)          # no table: the workpiece alone
    on = _joints_at((0.0, -0.47, TOP_Z))                   # the pad on the top face
    c, body, obj = cell.clearance(on[None], np.array([True]))
    # The closest is the tool's body behind the pad layer (5 mm, plus the height map's
    # resolution), over the flat top: at least the contact clearance, at most the layer.
    assert BODIES[body[0]] == "tool" and OBJECTS[obj[0]] == "workpiece"
    assert 0.002 <= c[0] - cell.model_error_m <= 0.005 + 1.5 * cell.maps[0].cell_m
    # Pressed 10 mm into the part, the body is in it: a contact pass does not excuse that.
    deep = _joints_at((0.0, -0.47, TOP_Z - 0.010))
    assert cell.clearance(deep[None], np.array([True]))[0][0] - cell.model_error_m < 0.0


def test_a_riser_beside_a_pass_is_refused_naming_segment_and_tool():
    # Pass a runs 10 mm from the wall of a 15 mm step in the part (within the tool's 20 mm
    # radius): the tool's body would run into the step; the whole tool was exempt before.
    with pytest.raises(CollisionError) as e:
        check_and_repair(waypoints_of(_two_passes()), TCP2FLANGE, _riser_cell())
    msg = str(e.value)
    assert "segment 0 (a)" in msg and "tool" in msg and "workpiece" in msg and "\n" not in msg
    assert e.value.body == "tool"
    # The same step 26 mm from the pass is clear (beyond the tool's radius and the contact
    # clearance, 20 + 2 mm; the body is measured to the part's points there).
    rep = check_and_repair(waypoints_of(_two_passes()), TCP2FLANGE, _riser_cell(y=(-0.444, -0.40)))
    assert ((rep.waypoints.kind == CONTACT) & (rep.waypoints.segment == 0)).sum() == 21


def test_a_pass_running_past_the_end_of_a_riser_is_trimmed_where_the_tool_meets_it():
    # The step ends at x = -0.10; pass a runs from -0.17 to -0.01 along it, 10 mm from its
    # wall: the tool's disc reaches the step for x < -0.10 + sqrt(20^2 - 10^2) mm = -0.0827.
    traj = _two_passes(x_a=(-0.17, -0.01))
    rep = check_and_repair(waypoints_of(traj), TCP2FLANGE, _riser_cell(x=(-0.20, -0.10)))
    w = rep.waypoints
    kept = w.positions_m[(w.kind == CONTACT) & (np.char.startswith(np.array(w.labels)[w.segment], "a"))]
    assert len(kept) and kept[:, 0].min() > -0.0827          # nothing kept where the body meets the step
    assert kept[:, 0].max() > -0.015 and len(kept) >= 10        # the part of the pass clear of it is kept
    assert any("dropped" in n for n in rep.notes)
    assert rep.report.to_json()["min_contact_clearance_m"] >= 0.002


def test_a_side_face_lower_than_the_wrist_is_refused_saying_no_turn_clears_it():
    # A pass across the slab's front face (y = -0.40 m, 40 mm tall) at 20 mm above the table,
    # the tool horizontal into it: wrist 3 is coaxial with the tool, 45 mm in radius, so it
    # is 25 mm in the table whatever the turn about the tool axis (nothing to repair).
    into = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # tool z = base -y
    xs = np.arange(-0.03, 0.03 + 1e-9, 0.002)
    rows = [((xs[0], -0.38, 0.02), APPROACH, 0.0)] + [((x, -0.40, 0.02), CONTACT, 10.0) for x in xs] \
        + [((xs[-1], -0.38, 0.02), RETRACT, 0.0)]
    n = len(rows)
    traj = Trajectory(np.array([r[0] for r in rows]), np.repeat(into[None], n, 0), np.full(n, 0.02),
                      [r[2] for r in rows], [r[1] for r in rows], np.zeros(n, int), TCP2FLANGE, 0.5, np.zeros(3),
                      ("face front",))
    with pytest.raises(CollisionError) as e:
        check_and_repair(waypoints_of(traj), TCP2FLANGE, _cell())
    msg = str(e.value)
    assert "segment 0 (face front)" in msg and "refused" in msg and "\n" not in msg
    assert "no turn of the tool about its axis" in msg and "the TCP is 20 mm above the table" in msg
    # At best the wrist stays about 20 - 45 mm (less the model's error) from the table.
    import re
    best = float(re.search(r"stays within (-?[\d.]+) mm of the table", msg).group(1))
    assert -35.0 < best < -20.0 and re.search(r"the wrist_[23] stays", msg)


def test_a_tall_face_keeps_the_rows_the_wrist_clears_and_drops_the_low_ones():
    # One zigzag pass over the front face of a 160 mm tall block, rows with the TCP at 130, 70,
    # 35 and 20 mm above the table, the tool horizontal into the face: wrist 3 (45 mm about the
    # tool axis, at any turn) needs the TCP 45 + 2 + 5 mm up, so the two low rows go.
    cell = cell_model(_slab_points(z=0.16, step=0.004), TCP2FLANGE, table_plane=np.array([0, 0, 1.0, 0.0]),
                      cam2flange=CAM2FLANGE)
    into = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # tool z = base -y
    xs = np.arange(-0.06, 0.06 + 1e-9, 0.004)
    rows = []
    for k, z in enumerate((0.13, 0.07, 0.035, 0.02)):
        rows += [((x, -0.40, z), CONTACT, 10.0) for x in (xs if k % 2 == 0 else xs[::-1])]
    (x0, _, z0), (x1, _, z1) = rows[0][0], rows[-1][0]
    rows = [((x0, -0.38, z0), APPROACH, 0.0)] + rows + [((x1, -0.38, z1), RETRACT, 0.0)]
    n = len(rows)
    traj = Trajectory(np.array([r[0] for r in rows]), np.repeat(into[None], n, 0), np.full(n, 0.02),
                      [r[2] for r in rows], [r[1] for r in rows], np.zeros(n, int), TCP2FLANGE, 0.5, np.zeros(3),
                      ("face front",))
    rep = check_and_repair(waypoints_of(traj), TCP2FLANGE, cell)
    w = rep.waypoints
    kept = np.round(w.positions_m[w.kind == CONTACT, 2], 3)
    assert set(kept) == {0.13, 0.07} and len(kept) == 2 * len(xs)
    assert rep.report.to_json()["min_contact_clearance_m"] >= 0.002
