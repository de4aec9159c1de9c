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

Register a backend with :func:`register_backend`; get one by name with :func:`get_backend`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cadless.robot.execution.trajectory import Trajectory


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


BackendFactory = Callable[..., ExecutionBackend]
BACKENDS: dict[str, BackendFactory] = {}


def register_backend(name: str) -> Callable[[BackendFactory], BackendFactory]:
    """Decorator: register a backend factory under ``name``."""
    def deco(factory: BackendFactory) -> BackendFactory:
        BACKENDS[name] = factory
        return factory
    return deco


def get_backend(name: str, **kwargs: Any) -> ExecutionBackend:
    """Build the backend registered under ``name`` (``"mujoco"``) with ``kwargs``.

    Raises
    ------
    KeyError
        If no backend has that name; the message lists the known ones.
    """
    if name == "mujoco" and name not in BACKENDS:
        import cadless.robot.execution.mujoco_backend  # noqa: F401  (registers itself)
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise KeyError(f"unknown execution backend {name!r}; known: {', '.join(sorted(BACKENDS)) or 'none'}") \
            from None
    return factory(**kwargs)
