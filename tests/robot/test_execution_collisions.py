"""The simulated execution against the reconstructed scene: every contact but the tool on the part is reported.

Ground truth: a plate (the workpiece, 40 mm high) in two halves with a block 80 mm high
standing between them; two passes, one on each half. A straight travel at 10 mm above
the plate goes through the block; lifted over it, it does not.
"""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (pip install mujoco)")

from cadless.evaluate.force import collision_verdicts, force_kpis  # noqa: E402
from cadless.robot.execution import get_backend  # noqa: E402
from cadless.robot.execution.collisions import CollisionMonitor  # noqa: E402
from cadless.robot.execution.heightfield import HeightField  # noqa: E402
from cadless.robot.execution.mujoco_backend import MujocoConfig, trapezoid_fractions  # noqa: E402
from cadless.robot.execution.scene import execution_scene  # noqa: E402
from cadless.robot.frames import HOME_JOINTS_RAD  # noqa: E402
from cadless.robot.kinematics import UR5E  # noqa: E402
from cadless.trajectory import APPROACH, Trajectory  # noqa: E402
from synthetic_scenes import zigzag_trajectory  # noqa: E402

PLATE_Z, BLOCK_TOP, Y0, Y1 = 0.04, 0.08, -0.50, -0.44
BLOCK_X = (-0.01, 0.01)


def _grid(x0, x1, y0, y1, z, step=0.002):
    gx, gy = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])


def _plate_physics():
    xs, ys = np.arange(-0.09, 0.0901, 0.001), np.arange(-0.51, -0.4299, 0.001)
    return HeightField(np.full((len(ys), len(xs)), PLATE_Z), xs, ys, 0.0)


def _scene(tcp2flange, block=True):
    part = np.vstack([_grid(-0.08, -0.02, Y0, Y1, PLATE_Z), _grid(0.02, 0.08, Y0, Y1, PLATE_Z)])
    other = _grid(*BLOCK_X, Y0, Y1, BLOCK_TOP) if block else np.zeros((0, 3))
    return execution_scene(part, tcp2flange, scene_points_m=np.vstack([part, other]),
                           table_plane=np.array([0.0, 0.0, 1.0, 0.0]))


def _two_passes(lift_to_m=None):
    """Pass A at x = -50 mm, pass B at x = +50 mm, the travel between them straight at
    10 mm above the plate (or up to ``lift_to_m``, over, and down)."""
    a = zigzag_trajectory([-0.05, -0.47, PLATE_Z], (0.01, 0.005), force_n=5.0)
    b = zigzag_trajectory([0.05, -0.47, PLATE_Z], (0.01, 0.005), force_n=5.0, segment=1)
    pb, rb = b.positions_m, b.rotations
    extra_p, extra_r = np.zeros((0, 3)), np.zeros((0, 3, 3))
    if lift_to_m is not None:   # up above the retract of A, over, above the approach of B
        extra_p = np.array([[a.positions_m[-1, 0], a.positions_m[-1, 1], lift_to_m],
                            [pb[0, 0], pb[0, 1], lift_to_m]])
        extra_r = rb[:2]
    k = len(extra_p)
    speed_b = b.speed_m_s.copy()
    speed_b[0] = 0.1                          # the travel at 100 mm/s
    return Trajectory(np.vstack([a.positions_m, extra_p, pb]), np.vstack([a.rotations, extra_r, rb]),
                      np.r_[a.speed_m_s, np.full(k, 0.1), speed_b], np.r_[a.force_n, np.zeros(k), b.force_n],
                      np.r_[a.kind, np.full(k, APPROACH), b.kind], np.r_[a.segment, np.ones(k), b.segment],
                      a.tcp2flange, labels=("A", "B")), len(a) + k


def test_straight_travel_through_a_block_is_a_collision_naming_the_bodies():
    traj, approach_b = _two_passes()
    backend = get_backend("mujoco", heightfield=_plate_physics(), scene=_scene(traj.tcp2flange))
    log = backend.execute(traj)
    hits = log.info["collisions"]
    assert hits, "the travel through the block was not reported"
    assert {(h["body"], h["object"]) for h in hits} == {("tool", "scene")}
    h = hits[0]
    assert h["waypoint"] == approach_b and h["segment"] == 1 and h["label"] == "B" and h["phase"] == "free"
    assert h["move"] == "approach/travel"
    # Where: on the block (its footprint, within a height-map cell), below its top.
    cell = backend.scene.other.cell_m
    assert BLOCK_X[0] - cell <= h["position_m"][0] <= BLOCK_X[1] + cell
    assert Y0 - cell <= h["position_m"][1] <= Y1 + cell and h["position_m"][2] <= BLOCK_TOP + cell
    # The tool's 20 mm radius reaches the block's near side 30 mm before its axis does.
    i = int(np.argmin(np.abs(log.time_s - h["time_s"])))
    assert log.tcp_base_m[i, 0] == pytest.approx(BLOCK_X[0] - 0.020, abs=0.004)
    # Depth: up to the 30 mm the tool lies below the block top (a height field gives it per cell).
    assert 0.0005 < h["depth_m"] <= 0.031
    # The passes themselves are clean and the force is held.
    k = force_kpis(log)
    assert abs(k["mean_n"] - 5.0) < 0.3 and k["max_n"] < 30.0
    lines = collision_verdicts(hits)
    assert len(lines) == len(hits) and "tool vs scene" in lines[0] and "segment 1 (B)" in lines[0]


def test_travel_below_the_plate_top_hits_the_workpiece_and_the_true_surface():
    """Travel with the TCP 5 mm into the plate: the tool against the workpiece outside a
    contact phase, and the simulated tip against the true surface."""
    traj, approach_b = _two_passes()
    p = traj.positions_m.copy()
    p[approach_b - 1, 2] = p[approach_b, 2] = PLATE_Z - 0.005   # the retract of A, the approach of B
    low = Trajectory(p, traj.rotations, traj.speed_m_s, traj.force_n, traj.kind, traj.segment, traj.tcp2flange,
                     labels=traj.labels)
    cfg = MujocoConfig(home_joints_rad=None)
    log = get_backend("mujoco", heightfield=_plate_physics(), cfg=cfg,
                      scene=_scene(traj.tcp2flange, block=False)).execute(low)
    pairs = {(h["body"], h["object"]) for h in log.info["collisions"]}
    assert ("tool", "workpiece") in pairs and ("tool tip", "true workpiece") in pairs
    assert all(h["phase"] == "free" for h in log.info["collisions"])


def test_collision_model_matches_the_kinematics_and_sees_the_table():
    """The collision model's flange is DH forward kinematics; the tool pushed 10 mm into the
    table is a tool-table contact 10 mm deep, lifted 10 mm above it none."""
    traj, _ = _two_passes()
    mon = CollisionMonitor(_scene(traj.tcp2flange, block=False), traj.tcp2flange)
    q = np.array(HOME_JOINTS_RAD) + 0.1
    mon.data.qpos[:6] = q
    mujoco.mj_kinematics(mon.model, mon.data)
    flange = mujoco.mj_name2id(mon.model, mujoco.mjtObj.mjOBJ_BODY, "flange")
    np.testing.assert_allclose(mon.data.xpos[flange], UR5E.forward(q)[:3, 3], atol=1e-9)
    for tcp_z, depth in ((-0.010, 0.010), (0.010, None)):
        tcp2base = np.eye(4)
        tcp2base[:3, :3], tcp2base[:3, 3] = np.diag([1.0, -1.0, -1.0]), [0.15, -0.35, tcp_z]
        sols = UR5E.inverse(tcp2base @ np.linalg.inv(traj.tcp2flange), np.array(HOME_JOINTS_RAD))
        found = mon.contacts(sols[0], tool_may_touch_part=False)
        if depth is None:
            assert found == {}
        else:
            assert set(found) == {("tool", "table")}
            assert found[("tool", "table")][0] == pytest.approx(depth, abs=3e-4)   # the prism: 0.17 mm out


def test_movej_profile_is_a_trapezoid():
    f = trapezoid_fractions(1.0, 0.5, 0.8, 0.002)
    assert f[-1] == pytest.approx(1.0) and np.all(np.diff(f) >= -1e-12)
    assert len(f) * 0.002 == pytest.approx(1.0 / 0.5 + 0.5 / 0.8, abs=0.004)   # D/v + v/a
    assert np.diff(f).max() / 0.002 == pytest.approx(0.5, rel=0.01)


def _run_folder(tmp_path, traj):
    """A run folder of the plate-and-block cell: workpiece.ply, model.ply, metrics.json
    (table plane), trajectory.json; and the true plate as an STL."""
    import json

    import open3d as o3d

    from cadless import o3d_adapter
    from cadless.surface import PointSet
    from cadless.trajectory import write_trajectory

    part = np.vstack([_grid(-0.08, -0.02, Y0, Y1, PLATE_Z), _grid(0.02, 0.08, Y0, Y1, PLATE_Z)])
    model = np.vstack([part, _grid(*BLOCK_X, Y0, Y1, BLOCK_TOP), _grid(-0.15, 0.15, -0.6, -0.35, 0.0, 0.005)])
    for name, pts in (("workpiece.ply", part), ("model.ply", model)):
        o3d_adapter.write_points(tmp_path / name, PointSet(pts, np.tile([0, 0, 1.0], (len(pts), 1)),
                                                           np.full((len(pts), 3), 0.5)))
    (tmp_path / "metrics.json").write_text(json.dumps({"format": "cadless-metrics", "version": 1,
                                                       "table_plane": {"normal": [0, 0, 1], "offset_m": 0.0}}))
    write_trajectory(tmp_path / "trajectory.json", traj)
    box = o3d.geometry.TriangleMesh.create_box(0.18, Y1 - Y0 + 0.02, PLATE_Z).translate((-0.09, Y0 - 0.01, 0.0))
    box.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "plate.stl"), box)
    return tmp_path


def test_evaluate_fails_the_verdict_on_a_collision_and_passes_the_lifted_program(tmp_path):
    from cadless.evaluate.force import evaluate_force_output

    for lift, name in ((None, "straight"), (BLOCK_TOP + 0.02, "lifted")):
        out = tmp_path / name
        out.mkdir()
        traj, _ = _two_passes(lift)
        _run_folder(out, traj)
        rep, _ = evaluate_force_output(out, out / "plate.stl", 0.0, setpoints_n=[5.0], max_force_n=30.0)
        ex, verdict = rep["execution"], rep["verdict"]
        assert ex["scene"]["other"] is not None and ex["scene"]["table"] and ex["collision_checks"] > 100
        if lift is None:
            assert not verdict["ok"] and any(p.startswith("collision: tool vs scene") for p in verdict["problems"])
            assert {(c["body"], c["object"]) for c in ex["collisions"]} == {("tool", "scene")}
        else:
            assert verdict["ok"] and ex["collisions"] == [] and rep["runs"][0]["max_n"] < 30.0
            assert ex["configuration_changes"] == [] and ex["home_moves"]


def test_report_lists_the_collisions():
    from cadless.report.html import _collision_section

    hit = {"time_s": 1.5, "end_s": 2.0, "body": "camera", "object": "table", "depth_m": 0.004,
           "position_m": [0.1, -0.4, 0.0], "waypoint": 7, "segment": 1, "label": "face front",
           "move": "approach/travel", "phase": "free"}
    page = "".join(_collision_section({"collisions": [hit], "collision_checks": 10, "sim_time_s": 3.0,
                                       "setpoint_n": 10.0, "definition": "d"}))
    assert "FAILED" in page and "camera" in page and "face front" in page and "4.0" in page
    clean = "".join(_collision_section({"collisions": [], "collision_checks": 10, "sim_time_s": 3.0,
                                        "setpoint_n": 10.0}))
    assert "no collision" in clean and "FAILED" not in clean
    assert _collision_section(None) == []


def test_a_segment_entered_in_another_arm_configuration_is_executed_in_it():
    """``entry_joints_rad`` (robot.configuration): the program reaches segment B's first
    approach by a movej to the solution nearest it; so does the execution, and B's pass
    runs in that configuration (the other wrist), A's in the one nearest home."""
    from dataclasses import replace

    traj, approach_b = _two_passes(lift_to_m=BLOCK_TOP + 0.02)
    approach_b -= 2                            # the lift waypoints belong to segment B: its first approach
    target = np.eye(4)
    target[:3, :3], target[:3, 3] = traj.rotations[approach_b], traj.positions_m[approach_b]
    sols = UR5E.inverse(target @ np.linalg.inv(traj.tcp2flange), np.array(HOME_JOINTS_RAD))
    other = next(q for q in sols if abs(q[4] - sols[0][4]) > 1.0)          # the other wrist
    entered = replace(traj, entry_joints_rad=np.vstack([np.full(6, np.nan), other]))
    log = get_backend("mujoco", heightfield=_plate_physics(), scene=_scene(traj.tcp2flange)).execute(entered)
    fol_a = log.following & (log.waypoint < approach_b)
    fol_b = log.following & (log.waypoint > approach_b)
    assert np.abs(log.joints_rad[fol_b, 4] - other[4]).max() < 0.2
    assert np.abs(log.joints_rad[fol_a, 4] - sols[0][4]).max() < 0.2
    assert abs(force_kpis(log)["mean_n"] - 5.0) < 0.3
    moves = {h["move"] for h in log.info["collisions"]}
    assert "contact pass" not in moves


def test_a_movel_ending_in_another_configuration_is_noted():
    from cadless.robot.execution.mujoco_backend import _Execution

    traj, _ = _two_passes()
    run = _Execution(get_backend("mujoco", heightfield=_plate_physics()), traj, None)
    target = np.eye(4)
    target[:3, :3], target[:3, 3] = traj.rotations[0], traj.positions_m[0]
    sols = UR5E.inverse(target @ np.linalg.inv(traj.tcp2flange), np.array(HOME_JOINTS_RAD))
    other = next(q for q in sols if abs(q[4] - sols[0][4]) > 1.0)
    run.q_ref = other.copy()                       # where the continuous motion ended
    run._note_configuration(sols[0] + 0.01, traj.positions_m[0], traj.rotations[0], 0)
    run.q_ref = sols[0].copy()
    run._note_configuration(sols[0] + 0.01, traj.positions_m[0], traj.rotations[0], 0)
    assert len(run.configuration_notes) == 1
    note = run.configuration_notes[0]
    assert note["max_joint_difference_rad"] > 1.0 and note["waypoint"] == 0
    np.testing.assert_allclose(note["nearest_joints_rad"], sols[0], atol=1e-3)


def test_a_keep_out_box_is_collision_geometry():
    traj, _ = _two_passes()
    part = _grid(-0.08, -0.02, Y0, Y1, PLATE_Z)
    box = np.array([[[0.13, -0.37, 0.0], [0.17, -0.33, 0.3]]])          # around the TCP below
    scene = execution_scene(part, traj.tcp2flange, table_plane=np.array([0.0, 0.0, 1.0, 0.0]), keepout_boxes_m=box)
    mon = CollisionMonitor(scene, traj.tcp2flange)
    tcp2base = np.eye(4)
    tcp2base[:3, :3], tcp2base[:3, 3] = np.diag([1.0, -1.0, -1.0]), [0.15, -0.35, 0.05]
    q = UR5E.inverse(tcp2base @ np.linalg.inv(traj.tcp2flange), np.array(HOME_JOINTS_RAD))[0]
    found = mon.contacts(q, tool_may_touch_part=True)
    assert ("tool", "keep-out box 0") in found and ("tool", "table") not in found


def test_in_a_contact_phase_only_the_pad_layer_may_touch_the_workpiece():
    """The pad on the plate in a contact phase is no collision; the tool pressed 15 mm into it
    (deeper than the pad's contact layer: the tool's body in the part) is one, tool against
    workpiece, by about the depth past the layer."""
    from cadless.robot.cellmodel import contact_layer_m

    traj, _ = _two_passes()
    scene = _scene(traj.tcp2flange, block=False)
    mon = CollisionMonitor(scene, traj.tcp2flange)
    layer = contact_layer_m(scene.tool, scene.part.cell_m)
    assert 0.005 < layer < 0.015
    for into, hit in ((0.0, False), (0.002, False), (0.015, True)):
        tcp2base = np.eye(4)
        tcp2base[:3, :3], tcp2base[:3, 3] = np.diag([1.0, -1.0, -1.0]), [-0.05, -0.47, PLATE_Z - into]
        q = UR5E.inverse(tcp2base @ np.linalg.inv(traj.tcp2flange), np.array(HOME_JOINTS_RAD))[0]
        found = mon.contacts(q, tool_may_touch_part=True)
        assert (("tool", "workpiece") in found) == hit, (into, found)
        if hit:
            assert found[("tool", "workpiece")][0] == pytest.approx(into - layer, abs=1e-3)
