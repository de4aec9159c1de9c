"""Read a Universal Robots arm's flange pose over RTDE (``ur_rtde``, an optional extra).

UR's ``getActualTCPPose()`` reports the *TCP* (the flange composed with the active TCP
offset set on the teach pendant or by ``set_tcp``), as ``p[x, y, z, rx, ry, rz]`` (metres,
rotation vector in radians, base frame). Scan folders need the *flange* pose, so:

    flange2base = tcp2base @ inv(tcp2flange)

where ``tcp2flange`` is the TCP offset (a UR pose of the TCP in the flange frame). It is
either given (``UrClientConfig.tcp_offset``; all zeros when the active TCP is the flange)
or read once from the controller with ``RTDEControlInterface.getTCPOffset()`` when the
reader connects. That call uploads ur_rtde's control script, which stops a program running
on the controller: connect (start ``cadless capture``) first, then start the robot's
program; or pass the offset shown under Installation > General > TCP.

``rtde_receive`` / ``rtde_control`` are imported inside the functions that need them, so
the rest of cadless works without the extra; tests pass fakes of both modules.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import InputError, StageError
from cadless.robot.frames import flange2base_from_tcp, ur_to_matrix

log = logging.getLogger(__name__)

INSTALL_HINT = "install the robot extra: .venv/bin/pip install ur_rtde"


class RobotConnectionError(StageError):
    """No robot controller answers, or the connection was lost."""


@dataclass(frozen=True)
class UrClientConfig:
    """Connection to a UR controller.

    Attributes
    ----------
    host : str
        Controller address (RTDE, TCP port 30004).
    frequency_hz : float
        RTDE output rate (125 for CB3, up to 500 for e-Series; -1: the controller's maximum).
    tcp_offset : sequence of 6 floats or None
        The active TCP offset as a UR pose ``[x, y, z, rx, ry, rz]`` (m, rad) of the TCP in
        the flange frame. None: read it from the controller when connecting.
    """

    host: str
    frequency_hz: float = 125.0
    tcp_offset: tuple[float, ...] | None = None

    def check(self) -> UrClientConfig:
        if not self.host:
            raise InputError("robot host: expected an address, got an empty string")
        if self.tcp_offset is not None:
            if len(self.tcp_offset) != 6 or not all(math.isfinite(v) for v in self.tcp_offset):
                raise InputError(f"tcp_offset: expected 6 finite numbers x,y,z (m),rx,ry,rz (rad), got {self.tcp_offset}")
        return self


@dataclass(frozen=True, eq=False)
class FlangeSample:
    """One reading of the robot.

    Attributes
    ----------
    time_s : float
        Host clock (``time.time()``) when the reading was taken, seconds.
    robot_time_s : float
        The controller's own clock (seconds since it started).
    flange2base : (4, 4) float64
    tcp_speed_m_s : float
        Norm of the TCP's linear speed.
    tcp_speed_rad_s : float
        Norm of the TCP's angular speed.
    joints_rad : tuple of 6 floats
    """

    time_s: float
    robot_time_s: float
    flange2base: np.ndarray
    tcp_speed_m_s: float
    tcp_speed_rad_s: float
    joints_rad: tuple[float, ...]


def _import(name: str) -> Any:
    try:
        return __import__(name)
    except ImportError:
        raise InputError(f"the Python module {name} (ur_rtde) is not installed; {INSTALL_HINT}") from None


class UrFlangeReader:
    """A live RTDE connection that reads the flange pose (a class: it holds the connection).

    Parameters
    ----------
    cfg : UrClientConfig
    rtde_receive, rtde_control : module, optional
        The ``ur_rtde`` modules (imported when None; tests pass fakes).

    Raises
    ------
    RobotConnectionError
        No controller answers at ``cfg.host``, or the TCP offset cannot be read.
    InputError
        ``ur_rtde`` is not installed.
    """

    def __init__(self, cfg: UrClientConfig, rtde_receive: Any = None, rtde_control: Any = None):
        self.cfg = cfg.check()
        recv_mod = rtde_receive or _import("rtde_receive")
        try:
            self._recv = recv_mod.RTDEReceiveInterface(cfg.host, cfg.frequency_hz)
        except RuntimeError as exc:
            raise RobotConnectionError(f"robot {cfg.host}: no UR controller answers on RTDE port 30004 "
                                       f"({' '.join(str(exc).split())})") from None
        if cfg.tcp_offset is not None:
            offset = list(cfg.tcp_offset)
            self.tcp_offset_source = "given"
        else:
            ctrl_mod = rtde_control or _import("rtde_control")
            try:
                ctrl = ctrl_mod.RTDEControlInterface(cfg.host)
                offset = list(ctrl.getTCPOffset())
                ctrl.disconnect()
            except RuntimeError as exc:
                raise RobotConnectionError(f"robot {cfg.host}: cannot read the TCP offset through RTDE control "
                                           f"({' '.join(str(exc).split())}); pass it with --tcp-offset") from None
            self.tcp_offset_source = "controller (RTDEControlInterface.getTCPOffset)"
        self.tcp2flange = ur_to_matrix(offset)
        self.tcp_offset = tuple(float(v) for v in offset)
        log.info("robot %s: TCP offset %s (%s)", cfg.host, self.tcp_offset, self.tcp_offset_source)

    def read(self) -> FlangeSample:
        """The current flange pose and speed.

        Raises
        ------
        RobotConnectionError
            The connection was lost.
        """
        r = self._recv
        if not r.isConnected():
            raise RobotConnectionError(f"robot {self.cfg.host}: RTDE connection lost")
        t = time.time()
        tcp2base = ur_to_matrix(r.getActualTCPPose())
        speed = np.asarray(r.getActualTCPSpeed(), dtype=np.float64)
        return FlangeSample(t, float(r.getTimestamp()), flange2base_from_tcp(tcp2base, self.tcp2flange),
                            float(np.linalg.norm(speed[:3])), float(np.linalg.norm(speed[3:])),
                            tuple(float(q) for q in r.getActualQ()))

    def close(self) -> None:
        try:
            self._recv.disconnect()
        except RuntimeError:  # already gone
            pass

    def __enter__(self) -> UrFlangeReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
