"""cadless plan-scan and capture --plan: the papers' path as a checked plan, driven through fakes of
pyrealsense2 and ur_rtde (the fake arm goes where moveJ sends it and reports its forward kinematics)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_capture import TCP_OFFSET, H, W, fake_rs

from cadless.errors import InputError, StageError, UnreachableError
from cadless.geometry import make_transform, matrix_to_rotvec
from cadless.robot.kinematics import UR5E
from cadless.robot.frames import ur_to_matrix as ur_pose_to_matrix
from cadless.robot.ur_client import UrClientConfig, UrFlangeReader
from cadless.scan.capture import CaptureConfig, open_realsense
from cadless.scan.capture_plan import PlanMoveConfig, capture_plan
from cadless.scan.folder import read_scan
from cadless.scan.plan import PlanView, ScanPlan, read_scan_plan, write_scan_plan
from cadless.scan.plan_scan import PlanScanRequest, plan_scan
from cadless.scan.sensor import get_mode
from cadless.scan.simulate import DEFAULT_CAM2FLANGE

#: The papers' box (127 x 99 x 40 mm) 0.47 m in front of the robot, in metres.
BOX_LO, BOX_HI = (-0.0635, -0.5195, 0.0), (0.0635, -0.4205, 0.04)


@pytest.fixture(scope="module")
def box_plan():
    return plan_scan(PlanScanRequest(BOX_LO, BOX_HI, DEFAULT_CAM2FLANGE, views=8))


def _box_distance(p, lo, hi):
    return float(np.linalg.norm(np.maximum(np.maximum(np.asarray(lo) - p, p - np.asarray(hi)), 0.0)))


def test_plan_scan_views_reachable_and_in_range(box_plan):
    assert len(box_plan.views) == 8
    min_range = get_mode(None, "d415").min_range_m
    for v in box_plan.views:
        assert np.allclose(UR5E.forward(v.joints_rad), v.flange2base, atol=1e-6)
        cam = v.flange2base @ DEFAULT_CAM2FLANGE
        # every view beyond the D415's minimum range from the part's box, and looking at it
        assert _box_distance(cam[:3, 3], BOX_LO, BOX_HI) >= min_range - 1e-3
        to_box = 0.5 * (np.array(BOX_LO) + np.array(BOX_HI)) - cam[:3, 3]
        assert cam[:3, 2] @ to_box / np.linalg.norm(to_box) > math.cos(math.radians(30))
        assert v.expected_gain_m2 == 0.0 and v.reason.startswith("scan path (half_rectangle)")


def test_plan_scan_refuses_unreachable_part():
    far = (BOX_LO[0], BOX_LO[1] - 1.0, 0.0), (BOX_HI[0], BOX_HI[1] - 1.0, 0.04)
    with pytest.raises(UnreachableError, match="not reachable"):
        plan_scan(PlanScanRequest(*far, DEFAULT_CAM2FLANGE))
    with pytest.raises(InputError, match="workpiece-box"):
        plan_scan(PlanScanRequest(BOX_HI, BOX_LO, DEFAULT_CAM2FLANGE))


def test_plan_scan_cli_round_trip(tmp_path, capsys):
    from cadless.cli import main

    out = tmp_path / "p.json"
    assert main(["plan-scan", str(out), "--workpiece-box=-63.5,-519.5,0,63.5,-420.5,40", "--views", "5"]) == 0
    plan = read_scan_plan(out)
    assert len(plan.views) == 5 and np.allclose(plan.cam2flange, DEFAULT_CAM2FLANGE)
    assert main(["plan-scan", str(out), "--workpiece-box=-63.5,-519.5,0,63.5,-420.5,40"]) == 2  # exists
    assert "exists" in capsys.readouterr().err


def fake_arm(start_q, refuse=False, report_offset_m=0.0):
    """A UR that goes where ``moveJ`` sends it (moving for 3 reads, then still)."""
    tcp2flange = ur_pose_to_matrix(TCP_OFFSET)
    state = SimpleNamespace(q=np.asarray(start_q, float), moving=0, moves=[], connected=True)

    class Recv:
        def __init__(self, host, freq=-1.0):
            pass

        def isConnected(self):
            return state.connected

        def getActualTCPPose(self):
            f = UR5E.forward(state.q) @ make_transform(np.eye(3), (report_offset_m, 0.0, 0.0))
            tcp = f @ tcp2flange
            return [*tcp[:3, 3], *matrix_to_rotvec(tcp[:3, :3])]

        def getActualTCPSpeed(self):
            state.moving = max(0, state.moving - 1)
            return [0.05 if state.moving else 0.0, 0, 0, 0, 0, 0]

        def getTimestamp(self):
            return 1.0

        def getActualQ(self):
            return list(state.q)

        def disconnect(self):
            state.connected = False

    class Ctrl:
        def __init__(self, host):
            pass

        def moveJ(self, q, speed, accel):
            state.moves.append((list(q), speed, accel))
            if refuse:
                return False
            state.q, state.moving = np.asarray(q, float), 3
            return True

        def getTCPOffset(self):
            return list(TCP_OFFSET)

        def stopScript(self):
            pass

        def disconnect(self):
            pass

    return SimpleNamespace(RTDEReceiveInterface=Recv), SimpleNamespace(RTDEControlInterface=Ctrl), state


def _devices(plan, **kw):
    rs, _ = fake_rs()
    recv, ctrl, state = fake_arm(plan.views[0].joints_rad, **kw)
    cam = open_realsense(CaptureConfig(width=W, height=H, warmup_frames=0), rs)
    robot = UrFlangeReader(UrClientConfig("ur", tcp_offset=tuple(TCP_OFFSET)), recv, ctrl)
    from cadless.scan.capture_plan import UrJointMover

    return cam, robot, UrJointMover("ur", ctrl), state


CFG = CaptureConfig(width=W, height=H, settle_s=0.0, poll_s=0.0)


def test_capture_plan_visits_every_view(tmp_path, box_plan):
    cam, robot, mover, state = _devices(box_plan)
    out = capture_plan(tmp_path / "scan", cam, robot, mover, box_plan, CFG, sleep=lambda s: None)
    scan = read_scan(out)
    assert len(scan) == len(box_plan.views) == len(state.moves)
    assert np.allclose(scan.cam2flange, DEFAULT_CAM2FLANGE)
    for f, v in zip(scan.frames, box_plan.views):
        assert np.linalg.norm(f.flange2base[:3, 3] - v.flange2base[:3, 3]) < 1e-6  # the controller's pose
    assert state.moves[0][1] == PlanMoveConfig().joint_speed_rad_s
    assert scan.meta["acquisition"]["plan"] == "plan"


def test_capture_plan_refuses_before_moving(tmp_path, box_plan):
    bad = ScanPlan(box_plan.views[:2] + (PlanView(box_plan.views[2].flange2base @ make_transform(
        np.eye(3), (0.0, 0.0, -1.5))),), box_plan.cam2flange)
    cam, robot, mover, state = _devices(box_plan)
    with pytest.raises(UnreachableError, match="plan view 2"):
        capture_plan(tmp_path / "scan", cam, robot, mover, bad, CFG, sleep=lambda s: None)
    assert state.moves == [] and not (tmp_path / "scan").exists()
    other = DEFAULT_CAM2FLANGE @ make_transform(np.eye(3), (0.01, 0.0, 0.0))
    with pytest.raises(InputError, match="another hand-eye"):
        capture_plan(tmp_path / "scan", cam, robot, mover, box_plan, CFG, cam2flange=other, sleep=lambda s: None)


def test_capture_plan_stops_on_pose_mismatch_or_refused_move(tmp_path, box_plan):
    cam, robot, mover, _ = _devices(box_plan, report_offset_m=0.01)
    with pytest.raises(StageError, match="from the planned pose"):
        capture_plan(tmp_path / "scan", cam, robot, mover, box_plan, CFG, sleep=lambda s: None)
    assert not (tmp_path / "scan").exists()
    cam, robot, mover, _ = _devices(box_plan, refuse=True)
    with pytest.raises(StageError, match="refused the joint move"):
        capture_plan(tmp_path / "scan", cam, robot, mover, box_plan, CFG, sleep=lambda s: None)


def test_capture_backend_with_plan(tmp_path, box_plan):
    from cadless.scan.capture import CaptureOptions, capture

    path = write_scan_plan(tmp_path / "plan.json", box_plan)
    rs, _ = fake_rs()
    recv, ctrl, state = fake_arm(box_plan.views[0].joints_rad)
    opts = CaptureOptions(tmp_path / "scan", CaptureConfig(width=W, height=H, warmup_frames=0, settle_s=0.0),
                          "ur", tuple(TCP_OFFSET), plan=str(path))
    out = capture(opts, rs, recv, ctrl)
    assert len(read_scan(out)) == len(box_plan.views) == len(state.moves)
    with pytest.raises(InputError, match="needs --robot"):
        capture(CaptureOptions(tmp_path / "scan2", plan=str(path)), rs, recv, ctrl)
