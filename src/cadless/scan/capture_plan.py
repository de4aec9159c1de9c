"""``cadless capture OUT_SCAN --robot HOST --plan PLAN``: drive a UR through a scan plan and capture.

The plan (contracts section 6: ``cadless plan-scan`` or ``cadless rescan``) is checked
before the arm moves (:func:`check_plan`): every view reachable by the UR5e (IK, joint
limits, singularities, joint frames above the table) on one IK branch from the arm's
current joints, and clear of the table plane and the robot's own base along every joint
move (:class:`~cadless.robot.clearance.ClearanceSpheres`, the stand-in for the cell
model of the collision-checking work: the part itself was checked when the plan was
made). A plan that fails is refused with the view and the reason; nothing moves.

Then, per view: a joint move (``RTDEControlInterface.moveJ``, blocking, at
``joint_speed_rad_s`` / ``joint_accel_rad_s2``), a wait until the flange has been still
for ``settle_s`` (the stop-and-go rule of :mod:`cadless.scan.capture`), a frame whose
timestamp is after the stop, and the flange pose the controller reports after the frame
(recorded; a pose more than ``pose_tolerance_m`` from the planned one stops the capture:
the plan was made for another TCP offset or base). The scan folder is written atomically
with ``acquisition.plan`` naming the plan.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError, UnreachableError
from cadless.geometry import rotation_angle_rad
from cadless.errors import StageError
from cadless.robot.clearance import ClearanceSpheres
from cadless.robot.ur_client import RobotConnectionError, _import
from cadless.robot.ur_client import UrClientConfig, UrFlangeReader
from cadless.scan.capture import CaptureTimeoutError
from cadless.scan.capture import _meta, _writer
from cadless.scan.capture import open_realsense
from cadless.scan.plan import read_scan_plan
from cadless.scan.scanpath import plan_robot_poses

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanMoveConfig:
    """Joint moves of a plan (SI units).

    Attributes
    ----------
    joint_speed_rad_s, joint_accel_rad_s2 : float
        ``moveJ`` speed and acceleration (UR defaults 1.05 rad/s, 1.4 rad/s^2; half of them
        here: a camera on the flange and a part nearby).
    pose_tolerance_m, pose_tolerance_deg : float
        The reported flange pose must be this close to the planned one.
    hand_eye_tolerance_m, hand_eye_tolerance_deg : float
        A ``--cam2flange`` given with the plan must agree with the plan's own this well.
    table_z_m : float
        The table top's height in the base frame (the clearance check's plane).
    table_clearance_m : float
    """

    joint_speed_rad_s: float = 0.5
    joint_accel_rad_s2: float = 0.7
    pose_tolerance_m: float = 0.002
    pose_tolerance_deg: float = 0.5
    hand_eye_tolerance_m: float = 0.001
    hand_eye_tolerance_deg: float = 0.1
    table_z_m: float = 0.0
    table_clearance_m: float = 0.05

    def check(self) -> PlanMoveConfig:
        if not (0.0 < self.joint_speed_rad_s <= 3.14 and 0.0 < self.joint_accel_rad_s2 <= 40.0):
            raise InputError(f"plan moves: joint speed 0-3.14 rad/s and acceleration 0-40 rad/s^2, got "
                             f"{self.joint_speed_rad_s!r} / {self.joint_accel_rad_s2!r}")
        if not (math.isfinite(self.table_z_m) and abs(self.table_z_m) <= 1.0):
            raise InputError(f"--table-z-mm: expected within +-1000 mm, got {self.table_z_m * 1e3!r}")
        return self


def plan_hand_eye(plan: Any, cam2flange: np.ndarray | None, cfg: PlanMoveConfig, where: str) -> np.ndarray:
    """The hand-eye to record: the plan's, or the given one when they agree (else InputError)."""
    if plan.cam2flange is None and cam2flange is None:
        raise InputError(f"{where}: the plan has no cam2flange and none was given (--cam2flange)")
    if plan.cam2flange is None:
        return np.asarray(cam2flange, dtype=np.float64)
    if cam2flange is None:
        return np.asarray(plan.cam2flange, dtype=np.float64)
    dt = float(np.linalg.norm(plan.cam2flange[:3, 3] - cam2flange[:3, 3]))
    da = math.degrees(rotation_angle_rad(plan.cam2flange[:3, :3], cam2flange[:3, :3]))
    if dt > cfg.hand_eye_tolerance_m or da > cfg.hand_eye_tolerance_deg:
        raise InputError(f"{where} cam2flange: differs from --cam2flange by {dt * 1e3:.2f} mm / {da:.2f} deg; "
                         "the plan's views were made for another hand-eye (plan again)")
    return np.asarray(cam2flange, dtype=np.float64)


def check_plan(plan: Any, start_joints: np.ndarray | None, cfg: PlanMoveConfig, where: str = "plan",
               cam2flange: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) joints to move to, one IK branch from ``start_joints``; UnreachableError naming the view."""
    flanges = np.array([v.flange2base for v in plan.views])
    labels = [f"{where} view {k}" for k in range(len(flanges))]
    clearance = max(0.0, cfg.table_z_m + cfg.table_clearance_m)
    poses = plan_robot_poses(flanges, np.eye(4), joints_seed_rad=start_joints, table_clearance_m=clearance,
                             labels=labels)
    q = poses.joints_rad
    for k, v in enumerate(plan.views):  # a plan's own joints are the branch it was checked on
        if v.joints_rad is not None and float(np.abs(v.joints_rad - q[k]).max()) < math.radians(1.0):
            q[k] = v.joints_rad
    c2f = plan.cam2flange if cam2flange is None else cam2flange
    checker = ClearanceSpheres(np.zeros((0, 3)), (0.0, 0.0, 1.0), -cfg.table_z_m, np.asarray(c2f, dtype=np.float64))
    prev = None if start_joints is None else np.asarray(start_joints, dtype=np.float64)
    for k, qk in enumerate(q):
        why = checker.pose_reason(qk) or (None if prev is None else checker.motion_reason(prev, qk))
        if why is not None:
            raise UnreachableError(f"{labels[k]}: {why}; nothing moved")
        prev = qk
    return q


def _wait_still(robot: Any, cfg: Any, view: int, sleep: Callable[[float], None]) -> tuple[Any, float]:
    """The first robot sample after the flange has been still ``cfg.settle_s``, and when it stopped."""
    start, still_since = time.monotonic(), None
    while True:
        s = robot.read()
        if s.tcp_speed_m_s < cfg.still_speed_m_s and s.tcp_speed_rad_s < cfg.still_speed_rad_s:
            still_since = s.time_s if still_since is None else still_since
            if s.time_s - still_since >= cfg.settle_s:
                return s, still_since
        else:
            still_since = None
        if time.monotonic() - start > cfg.view_timeout_s:
            raise CaptureTimeoutError(f"capture plan view {view}: the robot did not settle within "
                                      f"{cfg.view_timeout_s:g} s")
        sleep(cfg.poll_s)


def capture_plan(out: str | os.PathLike, cam: Any, robot: Any, mover: Any, plan: Any, cfg: Any,
                 move: PlanMoveConfig = PlanMoveConfig(), cam2flange: np.ndarray | None = None,
                 plan_name: str = "plan", sleep: Callable[[float], None] = time.sleep) -> Path:
    """Drive the robot through ``plan`` and take a view at each stop (see the module docstring).

    Parameters
    ----------
    out : path
    cam : object with ``camera`` and ``grab()`` (a RealSenseCamera)
    robot : object with ``read()`` -> FlangeSample (a UrFlangeReader)
    mover : object with ``move_joints(q)`` (a :class:`UrJointMover`)
    plan : ScanPlan
    cfg : CaptureConfig
    move : PlanMoveConfig
    cam2flange : (4, 4) float64 or None
        ``--cam2flange``; must agree with the plan's.

    Raises
    ------
    InputError, UnreachableError
        The plan is refused (before anything moves).
    CaptureTimeoutError, CameraError, RobotConnectionError, StageError
    """
    move = move.check()
    hand_eye = plan_hand_eye(plan, cam2flange, move, plan_name)
    first = robot.read()
    start = None if getattr(first, "joints_rad", None) is None else np.asarray(first.joints_rad, dtype=np.float64)
    joints = check_plan(plan, start, move, plan_name, hand_eye)
    times: list[float] = []
    with _writer(out, cam, hand_eye, "UR5e") as w:
        t_first = None
        for k, (view, q) in enumerate(zip(plan.views, joints)):
            if not mover.move_joints(q):
                raise StageError(f"capture plan view {k}: the controller refused the joint move (moveJ returned "
                                 "false: protective stop or program not running)")
            s, still_since = _wait_still(robot, cfg, k, sleep)
            for _ in range(max(3, cfg.fps)):  # frames queued before the stop are stale
                color, depth, t = cam.grab()
                if t >= still_since:
                    break
            after = robot.read()
            dt = float(np.linalg.norm(after.flange2base[:3, 3] - view.flange2base[:3, 3]))
            da = math.degrees(rotation_angle_rad(after.flange2base[:3, :3], view.flange2base[:3, :3]))
            if dt > move.pose_tolerance_m or da > move.pose_tolerance_deg:
                raise StageError(f"capture plan view {k}: the controller reports the flange {dt * 1e3:.1f} mm / "
                                 f"{da:.2f} deg from the planned pose (a TCP offset or base the plan did not "
                                 "assume); nothing written")
            t_first = t if t_first is None else t_first
            w.add_frame(color, depth, time_s=t - t_first, flange2base=after.flange2base,
                        robot_time_s=after.robot_time_s)
            times.append(t - t_first)
            log.info("capture plan view %d/%d at %.1f s", k + 1, len(plan.views), t - t_first)
        _meta(w, cfg, cam, robot, times, {"views": len(plan.views), "stop_s": cfg.settle_s, "plan": plan_name,
                                          "joint_speed_rad_s": move.joint_speed_rad_s})
    return Path(out)


class UrJointMover:
    """Joint moves through ``RTDEControlInterface`` (a class: it holds the connection).

    Parameters
    ----------
    host : str
    rtde_control : module, optional
        ``ur_rtde``'s ``rtde_control`` (imported when None; tests pass a fake).
    cfg : PlanMoveConfig
    """

    def __init__(self, host: str, rtde_control: Any = None, cfg: PlanMoveConfig = PlanMoveConfig()):
        self.cfg = cfg
        mod = rtde_control or _import("rtde_control")
        try:
            self._ctrl = mod.RTDEControlInterface(host)
        except RuntimeError as exc:
            raise RobotConnectionError(f"robot {host}: RTDE control does not connect "
                                       f"({' '.join(str(exc).split())}); is the robot in remote control?") from None

    def move_joints(self, joints_rad: np.ndarray) -> bool:
        """A blocking ``moveJ``; False when the controller refuses it."""
        return bool(self._ctrl.moveJ([float(v) for v in joints_rad], self.cfg.joint_speed_rad_s,
                                     self.cfg.joint_accel_rad_s2))

    def close(self) -> None:
        for name in ("stopScript", "disconnect"):
            try:
                getattr(self._ctrl, name)()
            except (RuntimeError, AttributeError):
                pass


def capture_with_plan(opts: Any, rs: Any = None, rtde_receive: Any = None, rtde_control: Any = None) -> Path:
    """``cadless capture --plan`` (a :class:`~cadless.scan.capture.CaptureOptions` with ``plan``): the plan
    read and checked first, then the devices (closed on every path)."""
    plan = read_scan_plan(opts.plan)
    move = PlanMoveConfig(table_z_m=float(opts.table_z_m)).check()
    given = None if np.allclose(opts.cam2flange, np.eye(4)) else np.asarray(opts.cam2flange, dtype=np.float64)
    hand_eye = plan_hand_eye(plan, given, move, str(opts.plan))
    check_plan(plan, None, move, str(opts.plan), hand_eye)  # refuse a bad plan before connecting anything
    robot = UrFlangeReader(UrClientConfig(opts.robot, tcp_offset=opts.tcp_offset), rtde_receive, rtde_control)
    try:
        mover = UrJointMover(opts.robot, rtde_control, move)
        try:
            cam = open_realsense(opts.cfg, rs)
            try:
                return capture_plan(opts.out, cam, robot, mover, plan, opts.cfg, move, given, str(opts.plan))
            finally:
                cam.close()
        finally:
            mover.close()
    finally:
        robot.close()
