"""Execution backends: what runs a trajectory and records what the robot did.

A backend follows ``trajectory.json`` in force mode along tool z and returns an
:class:`ExecutionLog`. The simulated robot (``"mujoco"``) implements it now. A real UR
e-Series robot implements the same Protocol through ``ur_rtde``; the mapping, for whoever
writes that backend (no stand-in exists in this package on purpose):

==============================  =========================================================
Protocol step                   ur_rtde call (RTDEControlInterface ``c`` / Receive ``r``)
==============================  =========================================================
move to the approach waypoint   ``c.moveL(pose, speed, acc)`` (pose = UR ``p[x..rz]``)
zero the F/T sensor             ``c.zeroFtSensor()`` (tool unloaded, in free air)
force mode along tool z         ``c.forceModeSetDamping(d)``, ``c.forceMode(task_frame,
                                [0, 0, 1, 0, 0, 0], [0, 0, F, 0, 0, 0], 2, limits)``
follow the contact waypoints    ``c.servoL(...)`` at 500 Hz (or ``moveL`` path with blends)
record                          ``r.getActualTCPPose()``, ``r.getActualTCPForce()``,
                                ``r.getTimestamp()`` each cycle
end                             ``c.forceModeStop()``, retract with ``c.moveL``
==============================  =========================================================

Register a backend with :func:`register_backend` (a factory, or the ``"module:function"``
path of one, imported when the backend is first asked for: the built-in ``mujoco`` is
registered that way, so that MuJoCo is imported only by the commands that simulate); get
one by name with :func:`get_backend`. A new backend is one new file plus one
:func:`register_backend` line.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cadless.errors import InputError
from cadless.trajectory import Trajectory


@dataclass(frozen=True, eq=False)
class ExecutionLog:
    """What the robot did, sampled at the control rate.

    Attributes
    ----------
    time_s : (T,) float64, seconds from the start of the execution
    tcp_base_m : (T, 3) float64, metres, base frame
        Actual TCP position (for a compliant tool: the tool tip).
    force_n : (T,) float64, newtons
        Contact force along tool z measured at the flange (zeroed in free air before the
        approach; positive = the tool pushes into the surface).
    setpoint_n : (T,) float64, newtons
        Commanded force along tool z (0 outside force mode).
    following : (T,) bool
        True while the contact waypoints are being followed (the phase force KPIs cover).
    path_s_m : (T,) float64, metres
        Distance travelled along the commanded contact path (summed over the passes).
    waypoint : (T,) int64
        Index of the trajectory waypoint being approached.
    info : dict
        Backend details (name, timestep, wall time, real-time factor, ...).
    contact : (T,) bool or None
        Whether the tool touches the workpiece (simulation: a physical contact; a real
        robot: force above a threshold). None: derive it from ``force_n``.
    joints_rad : (T, 6) float64, radians, or None
        Actual joint positions (``ur_rtde``: ``getActualQ()``); None if not recorded.
    """

    time_s: np.ndarray
    tcp_base_m: np.ndarray
    force_n: np.ndarray
    setpoint_n: np.ndarray
    following: np.ndarray
    path_s_m: np.ndarray
    waypoint: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    contact: np.ndarray | None = None
    joints_rad: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time_s)


@runtime_checkable
class ExecutionBackend(Protocol):
    """Runs a trajectory in force mode along tool z and records what happened."""

    name: str

    def execute(self, trajectory: Trajectory, progress: Callable[[float], None] | None = None) -> ExecutionLog:
        """Move to the approach waypoint, zero the force sensor, follow the contact
        waypoints holding each waypoint's ``force_n`` along tool z, retract.

        Parameters
        ----------
        trajectory : Trajectory
            Base frame; contact waypoints have ``force_n > 0``.
        progress : callable, optional
            Called now and then with the fraction done (0..1).

        Returns
        -------
        ExecutionLog

        Raises
        ------
        CadlessError
            If the trajectory cannot be executed (unreachable pose, no contact found).
        """
        ...


def check_executable(trajectory: Trajectory, where: str = "trajectory") -> Trajectory:
    """Refuse a trajectory no backend can follow: no waypoint, or a speed that is not positive.

    Raises
    ------
    InputError
        ``<where>: speed_m_s must be > 0, waypoint i has v`` (or no waypoints).
    """
    if len(trajectory) == 0:
        raise InputError(f"{where}: no waypoints")
    slow = trajectory.speed_m_s <= 0
    if slow.any():
        raise InputError(f"{where}: speed_m_s must be > 0, waypoint {int(np.argmax(slow))} has "
                         f"{trajectory.speed_m_s.min()}")
    return trajectory


#: Builds a backend; keyword arguments: ``heightfield`` (the simulated workpiece, for a
#: simulator), ``cfg`` (the backend's own configuration, None for its default) and, for
#: the run that checks collisions, ``scene`` (an
#: :class:`~cadless.robot.execution.scene.ExecutionScene`; a backend that does not check
#: collisions ignores it and leaves ``collision_checks`` out of its log's ``info``).
BackendFactory = Callable[..., ExecutionBackend]
#: Backends by name: a factory, or the ``"module:function"`` path of one.
BACKENDS: dict[str, BackendFactory | str] = {
    "mujoco": "cadless.robot.execution.mujoco_backend:mujoco_backend",
}


def register_backend(name: str, factory: BackendFactory | str) -> None:
    """Register a backend factory (or the ``"module:function"`` path of one) under ``name``."""
    BACKENDS[name] = factory


def get_backend(name: str, **kwargs: Any) -> ExecutionBackend:
    """Build the backend registered under ``name`` (``"mujoco"``) with ``kwargs``.

    Raises
    ------
    KeyError
        If no backend has that name; the message lists the known ones.
    """
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise KeyError(f"unknown execution backend {name!r}; known: {', '.join(sorted(BACKENDS)) or 'none'}") \
            from None
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = BACKENDS[name] = getattr(importlib.import_module(module), attr)
    return factory(**kwargs)
