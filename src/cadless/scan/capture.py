"""Live capture from an Intel RealSense D415 (``pyrealsense2``, an optional extra).

Three modes, all writing a scan folder (contracts section 1) atomically:

``stop-and-go``
    The robot (moved by its own program, the pendant or freedrive) stops at each view; a
    view is taken when the flange has been still for ``settle_s`` at a pose at least
    ``min_move_m`` / ``min_move_deg`` from the previous view, with a frame whose timestamp
    is after the stop, and the flange pose read after the frame (checked unchanged).
``continuous``
    Frames stream while the robot moves; a thread samples the flange pose at the RTDE rate
    and each frame gets the pose interpolated at its timestamp (linear in position,
    spherical in rotation). Frames more than ``max_pose_gap_s`` from a robot sample are
    dropped (logged).
``free``
    No robot: the first frame is placed at the origin, the others carry no pose
    (``--poses odometry`` reconstructs them).

Depth is aligned to colour by the SDK (``rs.align(rs.stream.color)``), so the scan's
intrinsics are the colour stream's. Timestamps: the SDK's ``global_time`` domain (the
camera clock mapped to the host clock) is used, so that frames and robot samples (host
``time.time()`` when read) share a clock; with another domain the host arrival time is
used (logged). ``pyrealsense2`` is imported inside :func:`open_realsense`; the camera and
robot objects are plain arguments, so tests pass fakes.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError, StageError
from cadless.geometry import matrix_to_rotvec, rotation_angle_rad, rotvec_to_matrix
from cadless.camera import CameraIntrinsics
from cadless.scan.folder import ScanWriter

log = logging.getLogger(__name__)

INSTALL_HINT = "install the camera extra: .venv/bin/pip install pyrealsense2"
MODES = ("stop-and-go", "continuous", "free")
#: ``--preset`` names -> ``rs.rs400_visual_preset`` members.
PRESETS = {"high-accuracy": "high_accuracy", "high-density": "high_density", "medium-density": "medium_density",
           "default": "default", "hand": "hand", "none": None}


class CameraError(StageError):
    """No camera answers, or it stopped delivering frames."""


class CaptureTimeoutError(StageError):
    """The robot did not reach a capturable state in time (stop-and-go)."""


@dataclass(frozen=True)
class CaptureConfig:
    """Capture settings (SI units).

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    width, height, fps : int
        Colour and depth stream size and rate (D415: 1280x720 at 6/15/30, 848x480 up to 90).
    preset : str
        D415 visual preset, a key of :data:`PRESETS` (``high-accuracy``: fewer, surer depth
        points, Intel's choice for measurement).
    serial : str or None
        Camera serial number; None: the first camera.
    views : int
        Stop-and-go: number of views.
    frames : int
        Continuous / free: number of frames.
    warmup_frames : int
        Frames dropped after start while auto-exposure settles.
    frame_timeout_s : float
        Longest wait for one frame.
    settle_s : float
        Stop-and-go: the flange must be still this long before a view.
    still_speed_m_s, still_speed_rad_s : float
        Below these TCP speeds the robot counts as still.
    min_move_m, min_move_deg : float
        A new view needs the flange this far from the previous view's pose.
    view_timeout_s : float
        Stop-and-go: longest wait for the robot to stop at the next view.
    poll_s : float
        Robot polling period (stop-and-go waiting; continuous sampling).
    max_pose_gap_s : float
        Continuous: a frame needs robot samples within this of its timestamp.
    """

    mode: str = "stop-and-go"
    width: int = 1280
    height: int = 720
    fps: int = 30
    preset: str = "high-accuracy"
    serial: str | None = None
    views: int = 8
    frames: int = 60
    warmup_frames: int = 30
    frame_timeout_s: float = 5.0
    settle_s: float = 0.3
    still_speed_m_s: float = 0.0005
    still_speed_rad_s: float = 0.002
    min_move_m: float = 0.005
    min_move_deg: float = 2.0
    view_timeout_s: float = 120.0
    poll_s: float = 0.008
    max_pose_gap_s: float = 0.02

    def check(self) -> CaptureConfig:
        if self.mode not in MODES:
            raise InputError(f"capture mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        if self.preset not in PRESETS:
            raise InputError(f"capture preset: expected one of {', '.join(PRESETS)}, got {self.preset!r}")
        if min(self.width, self.height, self.fps, self.views, self.frames) < 1:
            raise InputError(f"capture: width, height, fps, views and frames must be >= 1, got {self.width}x"
                             f"{self.height} at {self.fps} fps, {self.views} views, {self.frames} frames")
        return self


def open_realsense(cfg: CaptureConfig, rs: Any = None) -> RealSenseCamera:
    """Start the camera (imports ``pyrealsense2`` unless a module is passed)."""
    if rs is None:
        try:
            import pyrealsense2 as rs  # optional extra: realsense
        except ImportError:
            raise InputError(f"pyrealsense2 is not installed; {INSTALL_HINT}") from None
    return RealSenseCamera(cfg, rs)


class RealSenseCamera:
    """A started RealSense pipeline with depth aligned to colour (holds the device).

    Attributes
    ----------
    camera : CameraIntrinsics
        Of the colour stream, with ``depth_scale`` (units per metre) from the depth sensor.
    serial : str

    Raises
    ------
    CameraError
        No camera is connected, the requested one is absent, or the stream does not start.
    """

    def __init__(self, cfg: CaptureConfig, rs: Any):
        self.cfg, self.rs = cfg.check(), rs
        devices = list(rs.context().query_devices())
        if not devices:
            raise CameraError("no RealSense camera found (is it connected to a USB 3 port? try realsense-viewer)")
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if cfg.serial and cfg.serial not in serials:
            raise CameraError(f"RealSense {cfg.serial} not found; connected: {', '.join(serials)}")
        self.serial = cfg.serial or serials[0]
        conf = rs.config()
        conf.enable_device(self.serial)
        conf.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        conf.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(conf)
        except RuntimeError as exc:
            raise CameraError(f"RealSense {self.serial}: cannot start {cfg.width}x{cfg.height} at {cfg.fps} fps "
                              f"({' '.join(str(exc).split())})") from None
        sensor = profile.get_device().first_depth_sensor()
        preset = PRESETS[cfg.preset]
        if preset is not None and sensor.supports(rs.option.visual_preset):
            sensor.set_option(rs.option.visual_preset, float(int(getattr(rs.rs400_visual_preset, preset))))
        units_m = float(sensor.get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        name = devices[serials.index(self.serial)].get_info(rs.camera_info.name)
        self.camera = CameraIntrinsics(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy),
                                       float(intr.ppx), float(intr.ppy), round(1.0 / units_m, 6), str(name))
        self.align = rs.align(rs.stream.color)
        self._warned_clock = False
        for _ in range(cfg.warmup_frames):
            self.grab()

    def grab(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The next frame: colour (H, W, 3) uint8 RGB, depth (H, W) uint16 aligned, time (s, host clock).

        Raises
        ------
        CameraError
            No frame within ``frame_timeout_s``.
        """
        rs = self.rs
        try:
            frames = self.pipeline.wait_for_frames(int(self.cfg.frame_timeout_s * 1000))
        except RuntimeError as exc:
            raise CameraError(f"RealSense {self.serial}: no frame within {self.cfg.frame_timeout_s:g} s "
                              f"({' '.join(str(exc).split())})") from None
        arrival = time.time()
        aligned = self.align.process(frames)
        cf, df = aligned.get_color_frame(), aligned.get_depth_frame()
        if not cf or not df:
            raise CameraError(f"RealSense {self.serial}: a frame arrived without colour or depth")
        color = np.asanyarray(cf.get_data()).copy()
        depth = np.asanyarray(df.get_data()).copy()
        if cf.get_frame_timestamp_domain() in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time):
            t = cf.get_timestamp() / 1000.0
        else:
            if not self._warned_clock:
                log.warning("RealSense %s: frame timestamps are not on the host clock; using arrival time",
                            self.serial)
                self._warned_clock = True
            t = arrival
        return color, depth, float(t)

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass


def _motion(a2b: np.ndarray, c2d: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(a2b[:3, 3] - c2d[:3, 3])), math.degrees(rotation_angle_rad(a2b, c2d))


def interpolate_pose(times_s: np.ndarray, poses: np.ndarray, t: float, max_gap_s: float) -> np.ndarray | None:
    """Pose at ``t`` between the bracketing samples (lerp + slerp); None if none within ``max_gap_s``."""
    i = int(np.searchsorted(times_s, t))
    if i == 0 or i == len(times_s):
        j = 0 if i == 0 else len(times_s) - 1
        return poses[j].copy() if abs(times_s[j] - t) <= max_gap_s else None
    t0, t1 = times_s[i - 1], times_s[i]
    if t - t0 > max_gap_s and t1 - t > max_gap_s:
        return None
    a = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    p0, p1 = poses[i - 1], poses[i]
    out = np.eye(4)
    out[:3, 3] = (1 - a) * p0[:3, 3] + a * p1[:3, 3]
    out[:3, :3] = p0[:3, :3] @ rotvec_to_matrix(a * matrix_to_rotvec(p0[:3, :3].T @ p1[:3, :3]))
    return out


def _writer(out: str | os.PathLike, cam: Any, cam2flange: np.ndarray, robot_model: str | None,
            sink: Any = None, expected: dict[str, Any] | None = None) -> ScanWriter:
    if np.allclose(cam2flange, np.eye(4)) and robot_model:
        log.warning("capture: no hand-eye calibration; the scan is written without cam2flange (cadless run "
                    "refuses it): calibrate (cadless calibrate) and pass --cam2flange, or apply it later with "
                    "cadless calibrate --apply-to")
        cam2flange = None
    if sink is not None:
        return _SinkWriter(sink, expected or {}, out, cam.camera, cam2flange, robot_model=robot_model)
    return ScanWriter(out, cam.camera, cam2flange, robot_model=robot_model)


class _SinkWriter(ScanWriter):
    """A ScanWriter that also hands every frame, as written, to a sink (``cadless capture --serve``:
    the service fuses the scan while it is taken).

    The sink has ``start(header)`` (``scan.json`` without frames), ``frame(color_png, depth_png,
    meta)`` (PNG bytes and the frame's entry) and ``finish()``; it is told to finish only
    when the folder is complete.
    """

    def __init__(self, sink: Any, expected: dict[str, Any], *args: Any, **kw: Any):
        super().__init__(*args, **kw)
        self.sink, self.expected, self.started = sink, expected, False

    def add_frame(self, color: np.ndarray, depth: np.ndarray, *args: Any, **kw: Any) -> int:
        i = super().add_frame(color, depth, *args, **kw)
        entry = self._frames[i]
        if not self.started:
            header: dict[str, Any] = {"format": "cadless-scan", "version": 1, "camera": self.camera.to_json(),
                                      "acquisition": dict(self.expected)}
            if self.cam2flange is not None:
                header["cam2flange"] = self.cam2flange.tolist()
            if self.robot_model:
                header["robot"] = {"model": self.robot_model}
            self.sink.start(header)
            self.started = True
        meta = {k: v for k, v in entry.items() if k not in ("color", "depth")}
        self.sink.frame((self.path / entry["color"]).read_bytes(), (self.path / entry["depth"]).read_bytes(), meta)
        return i

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        handled = super().__exit__(exc_type, exc, tb)
        if exc_type is None and self.started:
            self.sink.finish()
        return handled


def _meta(w: ScanWriter, cfg: CaptureConfig, cam: Any, robot: Any, times: list[float], extra: dict) -> None:
    w.meta["acquisition"] = {"mode": cfg.mode, "resolution": [cfg.width, cfg.height], "fps": cfg.fps,
                             "preset": cfg.preset, "estimated_time_s": float(max(times) - min(times)) if times else 0.0,
                             **extra}
    w.meta["capture"] = {"camera": cam.camera.model, "serial": getattr(cam, "serial", None),
                         "depth_aligned_to": "color", "clock": "host (time.time), seconds from the first frame"}
    if robot is not None:
        w.meta["capture"]["robot"] = {"host": robot.cfg.host, "flange_pose": "getActualTCPPose composed with "
                                      "inv(TCP offset)", "tcp_offset": list(robot.tcp_offset),
                                      "tcp_offset_source": robot.tcp_offset_source}


def capture_stop_and_go(out: str | os.PathLike, cam: Any, robot: Any, cfg: CaptureConfig,
                        cam2flange: np.ndarray = np.eye(4), robot_model: str = "UR5e",
                        sleep: Callable[[float], None] = time.sleep, sink: Any = None) -> Path:
    """Take ``cfg.views`` views, one at each robot stop. See the module docstring.

    Parameters
    ----------
    out : path
    cam : RealSenseCamera or an object with ``camera`` and ``grab()``
    robot : UrFlangeReader or an object with ``read()`` -> FlangeSample
    cfg : CaptureConfig
    cam2flange : (4, 4) float64
        Hand-eye calibration recorded in the scan.
    robot_model : str
    sleep : callable
        Waits between robot polls.
    sink : optional
        Also gets every frame as it is written (``--serve``; see ``_SinkWriter``).

    Raises
    ------
    CaptureTimeoutError
        The robot did not stop at a new pose within ``view_timeout_s`` (names the view).
    CameraError, RobotConnectionError
        A device stopped answering.
    """
    cfg = cfg.check()
    times: list[float] = []
    with _writer(out, cam, cam2flange, robot_model, sink, {"mode": cfg.mode, "views": cfg.views}) as w:
        last = None
        t_first = None
        while len(times) < cfg.views:
            v = len(times)
            start = time.monotonic()
            still_since = None
            while True:
                s = robot.read()
                far = last is None or any(m > lim for m, lim in zip(_motion(last, s.flange2base),
                                                                       (cfg.min_move_m, cfg.min_move_deg)))
                if far and s.tcp_speed_m_s < cfg.still_speed_m_s and s.tcp_speed_rad_s < cfg.still_speed_rad_s:
                    still_since = s.time_s if still_since is None else still_since
                    if s.time_s - still_since >= cfg.settle_s:
                        break
                else:
                    still_since = None
                if time.monotonic() - start > cfg.view_timeout_s:
                    raise CaptureTimeoutError(f"capture view {v}: the robot did not stop at a new pose (>= "
                                              f"{cfg.min_move_m * 1e3:g} mm or {cfg.min_move_deg:g} deg from the "
                                              f"last view) within {cfg.view_timeout_s:g} s")
                sleep(cfg.poll_s)
            for _ in range(max(3, cfg.fps)):  # frames queued before the stop are stale
                color, depth, t = cam.grab()
                if t >= still_since:
                    break
            after = robot.read()
            dm, dd = _motion(s.flange2base, after.flange2base)
            if dm > cfg.min_move_m / 5 or dd > cfg.min_move_deg / 5:
                log.warning("capture view %d: the robot moved during the frame (%.1f mm, %.2f deg); waiting again",
                            v, dm * 1e3, dd)
                continue
            t_first = t if t_first is None else t_first
            w.add_frame(color, depth, time_s=t - t_first, flange2base=after.flange2base,
                        robot_time_s=after.robot_time_s)
            times.append(t - t_first)
            last = after.flange2base
            log.info("capture view %d/%d at %.1f s", v + 1, cfg.views, t - t_first)
        _meta(w, cfg, cam, robot, times, {"views": cfg.views, "stop_s": cfg.settle_s})
    return Path(out)


class _RobotSampler(threading.Thread):
    """Reads the robot every ``poll_s`` into lists until stopped (continuous capture)."""

    def __init__(self, robot: Any, poll_s: float):
        super().__init__(daemon=True, name="cadless-robot-sampler")
        self.robot, self.poll_s = robot, poll_s
        self.times: list[float] = []
        self.poses: list[np.ndarray] = []
        self.error: BaseException | None = None
        self._stop_event = threading.Event()

    def run(self) -> None:
        try:
            while not self._stop_event.is_set():
                s = self.robot.read()
                self.times.append(s.time_s)
                self.poses.append(s.flange2base)
                self._stop_event.wait(self.poll_s)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the capturing thread
            self.error = exc

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5.0)


def capture_continuous(out: str | os.PathLike, cam: Any, robot: Any, cfg: CaptureConfig,
                       cam2flange: np.ndarray = np.eye(4), robot_model: str = "UR5e", sink: Any = None) -> Path:
    """Stream ``cfg.frames`` frames while the robot moves; poses matched by timestamp.

    Raises
    ------
    CaptureTimeoutError
        No frame could be matched to a robot pose.
    CameraError, RobotConnectionError
        A device stopped answering.
    """
    cfg = cfg.check()
    sampler = _RobotSampler(robot, cfg.poll_s)
    sampler.start()
    grabbed = []
    try:
        while len(grabbed) < cfg.frames:
            if sampler.error is not None:
                raise sampler.error
            grabbed.append(cam.grab())
        time.sleep(2 * cfg.poll_s)  # one robot sample after the last frame
    finally:
        sampler.stop()
    if sampler.error is not None:
        raise sampler.error
    ts, ps = np.array(sampler.times), np.array(sampler.poses)
    times: list[float] = []
    dropped = []
    with _writer(out, cam, cam2flange, robot_model, sink, {"mode": cfg.mode, "frames": cfg.frames}) as w:
        t_first = None
        for k, (color, depth, t) in enumerate(grabbed):
            pose = interpolate_pose(ts, ps, t, cfg.max_pose_gap_s) if len(ts) else None
            if pose is None:
                dropped.append(k)
                continue
            t_first = t if t_first is None else t_first
            w.add_frame(color, depth, time_s=t - t_first, flange2base=pose)
            times.append(t - t_first)
        if not times:
            raise CaptureTimeoutError(f"capture: none of the {len(grabbed)} frames has a robot pose within "
                                      f"{cfg.max_pose_gap_s:g} s of its timestamp ({len(ts)} robot samples); "
                                      "are the clocks of camera and host in step?")
        if dropped:
            log.warning("capture: dropped frames %s without a robot pose within %g s", dropped, cfg.max_pose_gap_s)
        path = sum(np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(ps, ps[1:])) if len(ps) > 1 else 0.0
        _meta(w, cfg, cam, robot, times, {"frames": len(times), "dropped_frames": dropped,
                                          "robot_samples": int(len(ts)), "path_length_m": float(path)})
    return Path(out)


def capture_free(out: str | os.PathLike, cam: Any, cfg: CaptureConfig) -> Path:
    """Frames without a robot: frame 0 at the origin, the rest without pose (odometry)."""
    cfg = cfg.check()
    times: list[float] = []
    with ScanWriter(out, cam.camera, np.eye(4), robot_model=None) as w:
        t_first = None
        for k in range(cfg.frames):
            color, depth, t = cam.grab()
            t_first = t if t_first is None else t_first
            w.add_frame(color, depth, time_s=t - t_first, flange2base=np.eye(4) if k == 0 else None)
            times.append(t - t_first)
        _meta(w, cfg, cam, None, times, {"frames": cfg.frames, "world": "the first camera frame"})
    return Path(out)


def parse_tcp_offset(text: str | None) -> tuple[float, ...] | None:
    """``"x,y,z,rx,ry,rz"`` (m, rad, as UR's set_tcp) -> 6 floats; None stays None."""
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.replace(" ", ",").split(",") if v)
    except ValueError:
        raise InputError(f"--tcp-offset: expected 6 numbers x,y,z,rx,ry,rz (m, rad), got {text!r}") from None
    if len(vals) != 6:
        raise InputError(f"--tcp-offset: expected 6 numbers x,y,z,rx,ry,rz (m, rad), got {len(vals)}")
    return vals


def parse_resolution(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (width, height) in pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--resolution: expected WxH such as 1280x720, got {text!r}") from None
    return w, h


@dataclass(frozen=True, eq=False)
class CaptureOptions:
    """What ``cadless capture`` asks for.

    Attributes
    ----------
    out : path
        The scan folder to write.
    cfg : CaptureConfig
    robot : str or None
        UR controller address (RTDE); needed unless ``cfg.mode`` is ``free``.
    tcp_offset : (6,) float or None
        The controller's TCP offset (m, rad) to undo; None: read it from the controller.
    cam2flange : (4, 4) float64
        The hand-eye calibration to record.
    """

    out: str | os.PathLike
    cfg: CaptureConfig = field(default_factory=CaptureConfig)
    robot: str | None = None
    tcp_offset: tuple[float, ...] | None = None
    cam2flange: np.ndarray = field(default_factory=lambda: np.eye(4))
    #: Also hand every frame to this sink as it is written (``--serve``: a service client's
    #: live feed, :class:`cadless.serve.client.LiveFeed`); None: the folder only.
    sink: Any = None


def capture(opts: CaptureOptions, rs: Any = None, rtde_receive: Any = None, rtde_control: Any = None) -> Path:
    """Capture a scan folder (``cadless capture``); devices opened here, closed on every path.

    ``rs``, ``rtde_receive``, ``rtde_control``: the ``pyrealsense2`` and ``ur_rtde`` modules
    (None: imported; tests pass fakes).
    """
    from cadless.robot.ur_client import UrClientConfig, UrFlangeReader  # optional extra: ur_rtde

    cfg = opts.cfg.check()
    if cfg.mode != "free" and not opts.robot:
        raise InputError(f"capture --mode {cfg.mode}: needs --robot HOST (or use --mode free)")
    robot = None
    if cfg.mode != "free":  # connect the robot first: it is quick to fail, the camera is slow to start
        robot = UrFlangeReader(UrClientConfig(opts.robot, tcp_offset=opts.tcp_offset), rtde_receive, rtde_control)
    try:
        cam = open_realsense(cfg, rs)
        try:
            if cfg.mode == "stop-and-go":
                return capture_stop_and_go(opts.out, cam, robot, cfg, opts.cam2flange, sink=opts.sink)
            if cfg.mode == "continuous":
                return capture_continuous(opts.out, cam, robot, cfg, opts.cam2flange, sink=opts.sink)
            return capture_free(opts.out, cam, cfg)
        finally:
            cam.close()
    finally:
        if robot is not None:
            robot.close()


__all__ = ["CaptureConfig", "CameraError", "CaptureTimeoutError", "RealSenseCamera", "open_realsense",
           "capture_stop_and_go", "capture_continuous", "capture_free", "interpolate_pose", "parse_tcp_offset",
           "CaptureOptions", "capture", "parse_resolution"]
