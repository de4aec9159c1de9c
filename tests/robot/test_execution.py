"""The MuJoCo execution backend: model geometry from the DH table, force mode on a flat plate."""

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (pip install mujoco)")

from cadless.errors import InputError  # noqa: E402
from cadless.evaluate.force import force_kpis  # noqa: E402
from cadless.robot.execution import ExecutionBackend, get_backend  # noqa: E402
from cadless.robot.execution.heightfield import HeightField, heightfield_from_mesh  # noqa: E402
from cadless.robot.execution.mujoco_backend import MujocoConfig, build_mjcf  # noqa: E402
from cadless.robot.kinematics import UR5E  # noqa: E402
from cadless.trajectory import Trajectory, read_trajectory, write_trajectory  # noqa: E402
from synthetic_scenes import zigzag_trajectory  # noqa: E402


def _plate(z=0.04):
    xs = np.arange(-0.08, 0.0801, 0.001)
    ys = np.arange(-0.56, -0.3799, 0.001)
    return HeightField(np.full((len(ys), len(xs)), z), xs, ys, 0.0)


def test_model_flange_matches_dh_forward_kinematics():
    tcp2flange = np.eye(4)
    tcp2flange[2, 3] = 0.15
    model = mujoco.MjModel.from_xml_string(build_mjcf(tcp2flange, _plate()))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    flange = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "flange")
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        f2b = UR5E.forward(q)
        np.testing.assert_allclose(data.xpos[flange], f2b[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.xmat[flange].reshape(3, 3), f2b[:3, :3], atol=1e-9)


def test_heightfield_from_mesh_heights():
    v = np.array([[x, y, z] for x in (0.0, 0.02) for y in (0.0, 0.01) for z in (0.0, 0.03)], float)
    f = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
                  (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])
    hf = heightfield_from_mesh(v, f, cell_m=0.001, margin_m=0.005, table_z_m=0.0)
    assert hf.height_at(np.array([[0.01, 0.005]]))[0] == pytest.approx(0.03, abs=1e-6)
    assert hf.height_at(np.array([[-0.004, 0.005]]))[0] == pytest.approx(0.0)


def test_force_mode_holds_setpoint_on_flat_plate():
    traj = zigzag_trajectory([0.0, -0.47, 0.04], size_m=(0.03, 0.01), force_n=10.0, rng=0)
    backend = get_backend("mujoco", heightfield=_plate())
    assert isinstance(backend, ExecutionBackend)
    log = backend.execute(traj)
    k = force_kpis(log)
    assert abs(k["mean_n"] - 10.0) < 0.3
    assert k["std_n"] < 1.0
    assert k["contact_lost_path_fraction"] < 0.02
    assert log.info["real_time_factor"] > 0
    # The tip stays on the plate (within the contact's compliance).
    assert np.abs(log.tcp_base_m[log.following, 2] - 0.04).max() < 0.001


def test_trajectory_round_trip_and_errors(tmp_path):
    traj = zigzag_trajectory([0.0, -0.47, 0.04], force_n=5.0)
    write_trajectory(tmp_path / "t.json", traj)
    back = read_trajectory(tmp_path / "t.json")
    np.testing.assert_allclose(back.positions_m, traj.positions_m)
    np.testing.assert_allclose(back.tool_z, np.tile([0, 0, -1.0], (len(traj), 1)), atol=1e-9)  # file: 1e-9 rad
    assert back.with_force(2.0).force_n.max() == 2.0 and back.force_n[0] == 0.0
    (tmp_path / "bad.json").write_text('{"format": "cadless-trajectory", "version": 2}')
    with pytest.raises(InputError, match="version"):
        read_trajectory(tmp_path / "bad.json")
    with pytest.raises(KeyError, match="known"):
        get_backend("ur_rtde_missing")
    with pytest.raises(InputError):
        MujocoConfig(timestep_s=0).check()


def test_two_segments_each_touch_down_and_lift_off():
    a = zigzag_trajectory([-0.02, -0.47, 0.04], (0.02, 0.005), force_n=5.0)
    b = zigzag_trajectory([0.03, -0.47, 0.04], (0.02, 0.005), force_n=5.0)
    both = Trajectory(np.vstack([a.positions_m, b.positions_m]), np.vstack([a.rotations, b.rotations]),
                      np.r_[a.speed_m_s, b.speed_m_s], np.r_[a.force_n, b.force_n], np.r_[a.kind, b.kind],
                      np.r_[a.segment, b.segment + 1], a.tcp2flange)
    log = get_backend("mujoco", heightfield=_plate()).execute(both)
    k = force_kpis(log)
    assert abs(k["mean_n"] - 5.0) < 0.3 and k["contact_lost_path_fraction"] < 0.02
    assert k["path_m"] == pytest.approx(0.09, abs=0.002)  # 2 x (2 passes of 20 mm + 5 mm stepover)
    first = log.following & (log.waypoint < len(a))
    second = log.following & (log.waypoint >= len(a))
    assert first.any() and second.any()
    # Between the passes the tool is lifted off (no contact, no force set).
    gap = (~log.following) & (log.time_s > log.time_s[first].max()) & (log.time_s < log.time_s[second].min())
    assert (~log.contact[gap]).any() and np.all(log.setpoint_n[gap] <= 5.0)


def test_heightfield_rows_are_y_in_mujoco():
    # An asymmetric surface: MuJoCo's heightfield must put heights_m[r, c] at (xs[c], ys[r]).
    xs = np.arange(-0.05, 0.0501, 0.002)
    ys = np.arange(-0.50, -0.4399, 0.002)
    gx, gy = np.meshgrid(xs, ys)
    h = 0.02 + 0.1 * (gx - xs[0]) + 0.3 * (gy - ys[0])
    hf = HeightField(h, xs, ys, 0.0)
    backend = get_backend("mujoco", heightfield=hf)
    model, data = backend._model(np.eye(4))
    mujoco.mj_forward(model, data)
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "workpiece")
    for x, y in [(-0.03, -0.49), (0.04, -0.45), (0.0, -0.47)]:
        gid = np.array([-1], dtype=np.int32)
        dist = mujoco.mj_ray(model, data, np.array([x, y, 0.5]), np.array([0, 0, -1.0]), None, 1, -1, gid)
        assert gid[0] == geom
        assert 0.5 - dist == pytest.approx(hf.height_at(np.array([[x, y]]))[0], abs=2e-4)
