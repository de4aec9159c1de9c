"""The scan path: Eq. 1, view geometry, adaptation to the part, UR5e reachability."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cadless.errors import ConfigError, UnreachableError
from cadless.scan.scanpath import (
    ScanPathConfig,
    plan_continuous,
    plan_robot_poses,
    plan_scan_path,
    solve_eq1,
    stop_and_go_times,
)
from cadless.scan.simulate import DEFAULT_CAM2FLANGE, DEFAULT_POSITION_M
from cadless.scan.workpieces import BUILTIN_WORKPIECES, get_workpiece, placement

HD_MIN, VGA_MIN = 0.45, 0.31


def _path(name="box", position=DEFAULT_POSITION_M, min_range=HD_MIN, yaw=0.0, **kw):
    wp = get_workpiece(name)
    v = wp.vertices_in(placement(position, yaw))
    return plan_scan_path(position, wp.height_m, min_range, ScanPathConfig(**kw), v[:, :2]), v


def test_eq1_worked_example_of_the_paper():
    t = solve_eq1(1.0, n_frames=100, time_s=10.0)
    assert t.step_m == pytest.approx(0.010)
    assert t.speed_m_s == pytest.approx(0.100)
    assert t.fps == pytest.approx(10.0)


def test_eq1_every_independent_pair_gives_the_same_solution():
    ref = solve_eq1(1.0, n_frames=100, time_s=10.0)
    values = {"n_frames": 100.0, "step_m": 0.01, "speed_m_s": 0.1, "time_s": 10.0, "fps": 10.0}
    for a, b in itertools.combinations(values, 2):
        if {a, b} in ({"n_frames", "step_m"}, {"speed_m_s", "time_s"}):
            with pytest.raises(ConfigError, match="under-determined"):
                solve_eq1(1.0, **{a: values[a], b: values[b]})
            continue
        got = solve_eq1(1.0, **{a: values[a], b: values[b]})
        for k in values:
            assert getattr(got, k) == pytest.approx(getattr(ref, k)), (a, b, k)
    assert solve_eq1(1.0, **values) == ref  # all five, consistent: accepted


def test_eq1_rejects_inconsistent_and_bad_values():
    with pytest.raises(ConfigError, match="inconsistent.*step_m"):
        solve_eq1(1.0, n_frames=100, step_m=0.02, time_s=10.0)
    with pytest.raises(ConfigError, match="inconsistent.*fps"):
        solve_eq1(1.0, n_frames=100, time_s=10.0, fps=5.0)
    with pytest.raises(ConfigError, match="under-determined"):
        solve_eq1(1.0, fps=30.0)
    with pytest.raises(ConfigError, match="positive"):
        solve_eq1(1.0, n_frames=-5, fps=10.0)
    with pytest.raises(ConfigError, match="positive"):
        solve_eq1(0.0, n_frames=5, fps=10.0)


def test_top_view_then_half_rectangle():
    path, verts = _path()
    cams = path.view_cam2base()
    assert cams.shape == (8, 4, 4)
    # View 0 looks straight down from the standoff above the top.
    assert cams[0][:3, 2] == pytest.approx([0, 0, -1], abs=1e-12)
    assert cams[0][2, 3] == pytest.approx(0.040 + path.standoff_m)
    assert path.standoff_m == pytest.approx(HD_MIN + 0.07)
    for c in cams:  # every camera looks at the aim point
        to_aim = path.aim_base - c[:3, 3]
        assert c[:3, 2] == pytest.approx(to_aim / np.linalg.norm(to_aim), abs=1e-9)
        assert c[:3, 0][2] == pytest.approx(0.0, abs=1e-9) or c is cams[0]  # horizontal image x
    # Side views: near side and the two lateral sides, never beyond the far side.
    w2b = path.work2base
    eyes_w = (cams[1:, :3, 3] - w2b[:3, 3]) @ w2b[:3, :3]
    assert np.all(eyes_w[:, 1] <= 1e-9)                 # y_w <= 0: never on the far side
    assert eyes_w[0, 0] < 0 and eyes_w[-1, 0] > 0       # starts left, ends right
    assert np.all(np.diff(path.view_s_m) > 0)
    # The near side faces the robot base: near views are closer to the base than the part.
    assert np.linalg.norm(cams[4][:2, 3]) < np.linalg.norm(DEFAULT_POSITION_M) - 0.2
    # Every surface of the part is beyond the sensor's min range from every view.
    for c in cams:
        assert np.min(np.linalg.norm(verts - c[:3, 3], axis=1)) > HD_MIN + 0.02


def test_the_path_adapts_to_the_part_and_the_mode():
    box, _ = _path("box")
    tall, _ = _path("plane_top")
    vga, _ = _path("box", min_range=VGA_MIN)
    assert tall.view_cam2base()[0][2, 3] - box.view_cam2base()[0][2, 3] == pytest.approx(0.173 - 0.040)
    assert tall.waypoints_base[1:, 2].min() > box.waypoints_base[1:, 2].max()
    assert vga.standoff_m == pytest.approx(VGA_MIN + 0.07) and vga.length_m < box.length_m
    five, _ = _path(n_views=5)
    assert five.view_cam2base().shape == (5, 4, 4)
    assert five.length_m == pytest.approx(box.length_m)
    # A part elsewhere on the table: the path follows it (work frame y points away from the robot).
    moved, _ = _path(position=(0.3, -0.35))
    y_w = moved.work2base[:3, 1]
    assert y_w == pytest.approx(np.array([0.3, -0.35, 0.0]) / np.hypot(0.3, -0.35))
    assert moved.view_cam2base()[0][:2, 3] == pytest.approx([0.3, -0.35])


@pytest.mark.parametrize("name", sorted(BUILTIN_WORKPIECES))
@pytest.mark.parametrize("min_range", [HD_MIN, VGA_MIN])
def test_every_default_view_is_reachable(name, min_range):
    for n in (8, 5):
        path, _ = _path(name, min_range=min_range, n_views=n)
        poses = plan_robot_poses(path.view_cam2base(), DEFAULT_CAM2FLANGE)
        assert poses.joints_rad.shape == (n, 6)
        from cadless.robot.kinematics import UR5E
        np.testing.assert_allclose(UR5E.forward(poses.joints_rad) @ DEFAULT_CAM2FLANGE, path.view_cam2base(),
                                   atol=1e-9)


def test_continuous_path_is_reachable_and_follows_eq1():
    path, _ = _path("box")
    plan = plan_continuous(path, DEFAULT_CAM2FLANGE, n_frames=20, speed_m_s=0.15)
    assert len(plan.s_m) == 20 and plan.cam2base.shape == (20, 4, 4)
    assert plan.timing.path_length_m == pytest.approx(path.length_m)
    assert np.diff(plan.s_m) == pytest.approx(np.full(19, path.length_m / 20))
    assert plan.time_s == pytest.approx(np.arange(20) / plan.timing.fps)
    assert np.abs(np.diff(plan.robot.joints_rad, axis=0)).max() < math.radians(45)


def test_unreachable_view_names_the_view_and_the_reason():
    path, _ = _path("box", position=(0.0, -0.85))
    with pytest.raises(UnreachableError, match=r"^view \d+: .*(reach|workspace|singular|limits)"):
        plan_robot_poses(path.view_cam2base(), DEFAULT_CAM2FLANGE)
    low = path.view_cam2base()
    low[:, 2, 3] = 0.01
    with pytest.raises(UnreachableError, match="view 0: camera 0.010 m above the table"):
        plan_robot_poses(low, DEFAULT_CAM2FLANGE)


def test_stop_and_go_times():
    path, _ = _path("box")
    cfg = ScanPathConfig()
    times = stop_and_go_times(path, cfg)
    assert times[0] == pytest.approx(0.5)
    assert times[-1] == pytest.approx(path.length_m / cfg.speed_m_s + 8 * 0.5)
    assert 12.0 < times[-1] < 16.0  # the papers measured 14.15 s for 8 views


def test_config_validation():
    with pytest.raises(ConfigError, match="n_views"):
        ScanPathConfig(n_views=0)
    with pytest.raises(ConfigError, match="elevation"):
        ScanPathConfig(elevation_rad=math.radians(89))
    with pytest.raises(ConfigError, match="robot base axis"):
        plan_scan_path((0.0, 0.0), 0.04, HD_MIN)
