"""The camera mount against the tool: how far the housing reaches past the TCP, and the
simulator's workable mounts (cadless.robot.mount)."""

from __future__ import annotations

import numpy as np
import pytest

from cadless.geometry import make_transform, rotvec_to_matrix
from cadless.jobspec import ToolSpec
from cadless.robot.mount import (CAMERA_HALF_SIZE_M, MOUNT_MARGIN_M, camera_housing_spheres, mount_geometry,
                                 mount_hint, workable_mount)
from cadless.scan.randomize import draw_config

TCP = ToolSpec().tcp2flange  # 100 mm along flange z


def _cam(offset_mm, rotvec_deg=(0.0, 0.0, 0.0)):
    return make_transform(rotvec_to_matrix(np.radians(rotvec_deg)), np.asarray(offset_mm, float) / 1e3)


def test_a_camera_looking_along_the_tool_reaches_its_front_glass_plus_nothing():
    # Optical axis along flange z, glass 113 mm out: the housing (20 mm deep, behind the glass)
    # covered by spheres of radius hypot(11.5, 10) around its middle depth.
    g = mount_geometry(_cam((40.0, 0.0, 113.0)), TCP)
    hx, hy, hz = CAMERA_HALF_SIZE_M
    assert g.past_tcp_m == pytest.approx(0.113 - hz + np.hypot(hy, hz) - 0.100, abs=1e-9)
    assert g.off_axis_m == pytest.approx(0.040, abs=0.040)   # some sphere along the long side


def test_tilt_lowers_one_end_of_the_housing():
    flat = mount_geometry(_cam((60.0, 0.0, 60.0)), TCP).past_tcp_m
    tilted = mount_geometry(_cam((60.0, 0.0, 60.0), (0.0, 30.0, 0.0)), TCP).past_tcp_m
    # The long side (x, half 49.5 mm less a sphere) tilted by 30 deg: one end 19 mm lower.
    c, _ = camera_housing_spheres(_cam((60.0, 0.0, 60.0), (0.0, 30.0, 0.0)))
    assert tilted - flat == pytest.approx(c[:, 2].max() - 0.060 + CAMERA_HALF_SIZE_M[2], abs=1e-9)
    assert tilted > flat + 0.015


def test_workable_mount_moves_back_along_the_tool_only_when_needed():
    ok = _cam((50.0, 10.0, 40.0), (0.0, 20.0, 0.0))
    np.testing.assert_array_equal(workable_mount(ok, TCP), ok)
    bad = _cam((50.0, 10.0, 118.0), (10.0, 20.0, 30.0))
    fixed = workable_mount(bad, TCP)
    assert mount_geometry(fixed, TCP).past_tcp_m == pytest.approx(-MOUNT_MARGIN_M, abs=1e-12)
    np.testing.assert_array_equal(fixed[:3, :3], bad[:3, :3])
    np.testing.assert_array_equal(fixed[:2, 3], bad[:2, 3])
    # A TCP turned 90 deg about flange x: "back along the tool" is that tool's z.
    tcp = make_transform(rotvec_to_matrix([np.pi / 2, 0.0, 0.0]), (0.0, -0.15, 0.05))
    beside_tip = tcp @ _cam((50.0, 0.0, 0.0))           # glass at the TCP's plane, 50 mm aside
    assert mount_geometry(beside_tip, tcp).past_tcp_m > 0
    moved = workable_mount(beside_tip, tcp)
    assert mount_geometry(moved, tcp).past_tcp_m == pytest.approx(-MOUNT_MARGIN_M, abs=1e-12)
    np.testing.assert_allclose(np.cross(moved[:3, 3] - beside_tip[:3, 3], tcp[:3, 2]), 0.0, atol=1e-12)


def test_the_hint_explains_only_a_mount_that_reaches_the_tip():
    assert mount_hint(None, TCP) == ""
    assert mount_hint(_cam((50.0, 0.0, 40.0)), TCP, clearance_m=0.01) == ""
    hint = mount_hint(_cam((50.0, 0.0, 113.0)), TCP, clearance_m=0.01)
    assert "18 mm beyond the TCP's plane" in hint and "tool.tcp_mm" in hint
    assert "within" in mount_hint(_cam((50.0, 0.0, 90.0)), TCP, clearance_m=0.01)


def test_randomized_cells_keep_the_camera_behind_the_tool_tip():
    reached = []
    for seed in range(60):
        cfg = draw_config(seed)
        reached.append(mount_geometry(np.asarray(cfg.cam2flange), TCP).past_tcp_m)
    assert max(reached) <= -MOUNT_MARGIN_M + 1e-9
    # ... and the draw still spans close to the tip and far behind it.
    assert np.sum(np.isclose(reached, -MOUNT_MARGIN_M)) >= 2 and min(reached) < -0.06


def test_a_camera_collision_in_planning_names_the_mount():
    from cadless.config import Job
    from cadless.pipeline import _with_mount_hint
    from cadless.robot.collision import CellScene, CollisionError

    job = Job().plan_job()
    err = CollisionError("collision check: segment 0 (center), waypoint 1 brings the camera within -19.3 mm",
                         "camera")
    out = _with_mount_hint(err, CellScene(cam2flange=_cam((50.0, 0.0, 113.0))), job)
    assert isinstance(out, CollisionError) and str(out).startswith(str(err)) and "tool.tcp_mm" in str(out)
    behind = CellScene(cam2flange=_cam((50.0, 0.0, 40.0)))
    assert _with_mount_hint(err, behind, job) is err                     # the mount does not explain it
    wrist = CollisionError("collision check: segment 0 (center), waypoint 1 brings wrist_3 within -2 mm", "wrist_3")
    assert _with_mount_hint(wrist, CellScene(cam2flange=_cam((50.0, 0.0, 113.0))), job) is wrist
