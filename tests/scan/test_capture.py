"""Capture and the UR flange reader against fakes of pyrealsense2 and ur_rtde (no devices here)."""

from __future__ import annotations

import dataclasses
import enum
import time
from types import SimpleNamespace

import numpy as np
import pytest

from cadless.errors import InputError
from cadless.geometry import look_at, make_transform, matrix_to_rotvec, rotation_angle_rad, rotvec_to_matrix
from cadless.robot.frames import flange2base_from_tcp as flange_from_tcp, ur_to_matrix as ur_pose_to_matrix
from cadless.robot.ur_client import RobotConnectionError, UrClientConfig, UrFlangeReader
from cadless.scan.capture import (
    CameraError,
    CaptureConfig,
    CaptureTimeoutError,
    capture_continuous,
    CaptureOptions,
    capture,
    capture_stop_and_go,
    interpolate_pose,
    open_realsense,
)
from cadless.scan.folder import read_scan

W, H = 32, 24
TCP_OFFSET = [0.0, 0.0, 0.15, 0.0, 0.0, 0.3]


# -- fake pyrealsense2 ------------------------------------------------------------------------


class _Domain(enum.IntEnum):
    hardware_clock = 0
    system_time = 1
    global_time = 2


class _Frame:
    def __init__(self, data, t_ms):
        self._d, self._t = data, t_ms

    def get_data(self):
        return self._d

    def get_timestamp(self):
        return self._t

    def get_frame_timestamp_domain(self):
        return _Domain.global_time

    def __bool__(self):
        return True


class _FrameSet:
    def __init__(self, k):
        t = time.time() * 1000.0
        self.c = _Frame(np.full((H, W, 3), k % 256, np.uint8), t)
        self.d = _Frame(np.full((H, W), 500 + k, np.uint16), t)

    def get_color_frame(self):
        return self.c

    def get_depth_frame(self):
        return self.d


def fake_rs(devices=1, stall=False):
    state = SimpleNamespace(preset=None, started=False, stopped=False, frames=0)

    class Sensor:
        def supports(self, opt):
            return True

        def set_option(self, opt, value):
            state.preset = value

        def get_depth_scale(self):
            return 0.001

    class Profile:
        def get_device(self):
            return SimpleNamespace(first_depth_sensor=lambda: Sensor())

        def get_stream(self, s):
            intr = SimpleNamespace(width=W, height=H, fx=30.0, fy=30.0, ppx=15.5, ppy=11.5)
            return SimpleNamespace(as_video_stream_profile=lambda: SimpleNamespace(get_intrinsics=lambda: intr))

    class Pipeline:
        def start(self, conf):
            state.started = True
            state.conf = conf
            return Profile()

        def wait_for_frames(self, timeout_ms):
            if stall:
                raise RuntimeError("Frame didn't arrive within 5000")
            state.frames += 1
            return _FrameSet(state.frames)

        def stop(self):
            state.stopped = True

    class Config:
        def __init__(self):
            self.streams = []

        def enable_device(self, serial):
            self.serial = serial

        def enable_stream(self, *a):
            self.streams.append(a)

    dev = SimpleNamespace(get_info=lambda what: {"serial": "123", "name": "Intel RealSense D415"}[what])
    rs = SimpleNamespace(
        context=lambda: SimpleNamespace(query_devices=lambda: [dev] * devices),
        camera_info=SimpleNamespace(serial_number="serial", name="name"),
        stream=SimpleNamespace(depth="depth", color="color"), format=SimpleNamespace(z16="z16", rgb8="rgb8"),
        option=SimpleNamespace(visual_preset="visual_preset"),
        rs400_visual_preset=SimpleNamespace(high_accuracy=3, default=1),
        timestamp_domain=_Domain, pipeline=Pipeline, config=Config,
        align=lambda to: SimpleNamespace(process=lambda f: f))
    return rs, state


# -- fake rtde_receive / rtde_control -----------------------------------------------------------


def stops():
    """Flange poses of 3 stops, looking down at the table."""
    return [look_at([0.4 + 0.05 * i, -0.1 * i, 0.5], [0.5, 0.0, 0.0]) for i in range(3)]


def fake_rtde(flange_poses, reads_moving=3, reads_still=6, down=False, moving_tcp=None):
    """A robot that moves (speed > 0) for some reads, then stands still at each pose."""
    tcp2flange = ur_pose_to_matrix(TCP_OFFSET)
    script = []
    for p in flange_poses:
        script += [(p, 0.05)] * reads_moving + [(p, 0.0)] * reads_still
    state = SimpleNamespace(i=0, connected=True, control_used=False)

    def current():
        p, v = script[min(state.i, len(script) - 1)]
        if moving_tcp is not None:
            p, v = moving_tcp(state.i), 0.1
        return p @ tcp2flange, v

    class Recv:
        def __init__(self, host, freq=-1.0):
            if down:
                raise RuntimeError(f"Error: Could not connect to: {host} at 30004, verify the IP")

        def isConnected(self):
            return state.connected

        def getActualTCPPose(self):
            tcp2base, _ = current()
            state.i += 1
            return [*tcp2base[:3, 3], *matrix_to_rotvec(tcp2base[:3, :3])]

        def getActualTCPSpeed(self):
            _, v = current()
            return [v, 0, 0, 0, 0, 0]

        def getTimestamp(self):
            return 1000.0 + state.i * 0.008

        def getActualQ(self):
            return [0.0] * 6

        def disconnect(self):
            state.connected = False

    class Ctrl:
        def __init__(self, host):
            state.control_used = True

        def getTCPOffset(self):
            return list(TCP_OFFSET)

        def disconnect(self):
            pass

    return (SimpleNamespace(RTDEReceiveInterface=Recv), SimpleNamespace(RTDEControlInterface=Ctrl), state)


# -- tests ----------------------------------------------------------------------------------


def test_flange_from_tcp_round_trip():
    f2b = make_transform(rotvec_to_matrix([0.1, -2.0, 0.4]), [0.3, -0.2, 0.5])
    t2f = ur_pose_to_matrix(TCP_OFFSET)
    assert np.allclose(flange_from_tcp(f2b @ t2f, t2f), f2b)


def test_reader_gives_flange_not_tcp():
    poses = stops()
    recv, ctrl, state = fake_rtde(poses)
    r = UrFlangeReader(UrClientConfig("ur"), recv, ctrl)
    assert state.control_used and r.tcp_offset == tuple(TCP_OFFSET)
    assert np.allclose(r.read().flange2base, poses[0], atol=1e-9)
    recv, ctrl, state = fake_rtde(poses)
    r = UrFlangeReader(UrClientConfig("ur", tcp_offset=tuple(TCP_OFFSET)), recv, ctrl)
    assert not state.control_used and np.allclose(r.read().flange2base, poses[0], atol=1e-9)


def test_robot_down_is_one_line():
    recv, ctrl, _ = fake_rtde(stops(), down=True)
    with pytest.raises(RobotConnectionError, match=r"robot 10\.0\.0\.9: no UR controller answers"):
        UrFlangeReader(UrClientConfig("10.0.0.9"), recv, ctrl)


def test_connection_lost():
    recv, ctrl, state = fake_rtde(stops())
    r = UrFlangeReader(UrClientConfig("ur", tcp_offset=(0,) * 6), recv, ctrl)
    state.connected = False
    with pytest.raises(RobotConnectionError, match="connection lost"):
        r.read()


def test_camera_absent_or_stalled():
    rs, _ = fake_rs(devices=0)
    with pytest.raises(CameraError, match="no RealSense camera found"):
        open_realsense(CaptureConfig(width=W, height=H), rs)
    rs, _ = fake_rs(stall=True)
    with pytest.raises(CameraError, match=r"no frame within 5 s"):
        open_realsense(CaptureConfig(width=W, height=H, warmup_frames=1), rs)


def test_camera_settings():
    rs, state = fake_rs()
    cam = open_realsense(CaptureConfig(width=W, height=H, fps=15, warmup_frames=2), rs)
    assert state.preset == 3.0 and state.conf.serial == "123"
    assert ("depth", W, H, "z16", 15) in state.conf.streams and ("color", W, H, "rgb8", 15) in state.conf.streams
    assert cam.camera.depth_scale == 1000.0 and cam.camera.fx == 30.0 and state.frames == 2


def test_stop_and_go(tmp_path):
    poses = stops()
    rs, _ = fake_rs()
    recv, ctrl, _ = fake_rtde(poses)
    cam = open_realsense(CaptureConfig(width=W, height=H, warmup_frames=0), rs)
    robot = UrFlangeReader(UrClientConfig("ur", tcp_offset=tuple(TCP_OFFSET)), recv, ctrl)
    cfg = CaptureConfig(width=W, height=H, views=3, settle_s=0.0, poll_s=0.0)
    out = capture_stop_and_go(tmp_path / "scan", cam, robot, cfg, robot_model="UR5e", sleep=lambda s: None)
    scan = read_scan(out)
    assert len(scan) == 3 and scan.robot_model == "UR5e"
    for i, p in enumerate(poses):
        assert np.allclose(scan.frames[i].flange2base, p, atol=1e-9)
    assert scan.frames[0].time_s == 0.0 and scan.frames[2].time_s >= scan.frames[1].time_s
    assert scan.meta["capture"]["robot"]["tcp_offset"] == TCP_OFFSET


def test_stop_and_go_timeout(tmp_path):
    rs, _ = fake_rs()
    recv, ctrl, _ = fake_rtde(stops()[:1])  # only one stop: the second view never comes
    cam = open_realsense(CaptureConfig(width=W, height=H, warmup_frames=0), rs)
    robot = UrFlangeReader(UrClientConfig("ur", tcp_offset=(0,) * 6), recv, ctrl)
    cfg = CaptureConfig(width=W, height=H, views=2, settle_s=0.0, poll_s=0.0, view_timeout_s=0.05)
    with pytest.raises(CaptureTimeoutError, match="capture view 1"):
        capture_stop_and_go(tmp_path / "scan", cam, robot, cfg, sleep=lambda s: None)
    assert not (tmp_path / "scan").exists()


def test_interpolate_pose():
    a, b = np.eye(4), make_transform(rotvec_to_matrix([0, 0, 0.2]), [0.1, 0, 0])
    m = interpolate_pose(np.array([0.0, 1.0]), np.array([a, b]), 0.25, 1.0)
    assert np.allclose(m[:3, 3], [0.025, 0, 0]) and np.isclose(rotation_angle_rad(a, m), 0.05)
    assert interpolate_pose(np.array([0.0, 1.0]), np.array([a, b]), 0.5, 0.1) is None


def test_continuous(tmp_path):
    def moving(i):  # the flange slides along x at 1 mm per robot read
        return make_transform(np.eye(3), [0.001 * i, 0.0, 0.5])

    rs, _ = fake_rs()
    recv, ctrl, _ = fake_rtde(stops(), moving_tcp=moving)
    cam = open_realsense(CaptureConfig(width=W, height=H, warmup_frames=0), rs)
    robot = UrFlangeReader(UrClientConfig("ur", tcp_offset=(0,) * 6), recv, ctrl)
    cfg = CaptureConfig(mode="continuous", width=W, height=H, frames=4, poll_s=0.002, max_pose_gap_s=0.05)
    scan = read_scan(capture_continuous(tmp_path / "scan", cam, robot, cfg))
    assert len(scan) >= 1 and scan.meta["acquisition"]["robot_samples"] > 1
    xs = [f.flange2base[0, 3] for f in scan.frames]
    assert all(b >= a for a, b in zip(xs, xs[1:]))


def test_cli_backend_missing_robot_and_extras(tmp_path, monkeypatch):
    cfg = CaptureConfig(mode="stop-and-go", views=2, frames=2, width=W, height=H)
    opts = CaptureOptions(tmp_path / "scan", cfg)
    with pytest.raises(InputError, match="needs --robot HOST"):
        capture(opts)
    import builtins

    real_import = builtins.__import__

    def no_extras(name, *a, **k):
        if name in ("pyrealsense2", "rtde_receive", "rtde_control"):
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_extras)
    with pytest.raises(InputError, match=r"ur_rtde\) is not installed; install the robot extra"):
        capture(dataclasses.replace(opts, robot="ur"))
    with pytest.raises(InputError, match="pyrealsense2 is not installed"):
        capture(dataclasses.replace(opts, cfg=dataclasses.replace(cfg, mode="free")))


def test_stop_and_go_feeds_a_sink_frame_by_frame(tmp_path):
    """``capture --serve``: every frame goes to the service as it is written, then finish once."""
    class Sink:
        def __init__(self):
            self.header, self.frames, self.finished = None, [], 0

        def start(self, header):
            assert not self.frames
            self.header = header

        def frame(self, color_png, depth_png, meta):
            self.frames.append((color_png, depth_png, meta))

        def finish(self):
            self.finished += 1

    poses = stops()
    rs, _ = fake_rs()
    recv, ctrl, _ = fake_rtde(poses)
    cam = open_realsense(CaptureConfig(width=W, height=H, warmup_frames=0), rs)
    robot = UrFlangeReader(UrClientConfig("ur", tcp_offset=tuple(TCP_OFFSET)), recv, ctrl)
    cfg = CaptureConfig(width=W, height=H, views=3, settle_s=0.0, poll_s=0.0)
    sink = Sink()
    out = capture_stop_and_go(tmp_path / "scan", cam, robot, cfg, robot_model="UR5e", sleep=lambda s: None,
                              sink=sink)
    scan = read_scan(out)
    assert sink.finished == 1 and len(sink.frames) == 3
    assert sink.header["camera"]["width"] == W and sink.header["acquisition"]["views"] == 3
    assert sink.header["robot"] == {"model": "UR5e"} and "frames" not in sink.header
    for f, (c, d, meta) in zip(scan.frames, sink.frames):
        assert c == f.color_path.read_bytes() and d == f.depth_path.read_bytes()
        assert np.allclose(meta["flange2base"], f.flange2base) and meta["time_s"] == f.time_s
