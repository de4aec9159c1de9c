"""Execution backends: follow a trajectory in force mode and record force and position.

``get_backend("mujoco", heightfield=...)`` is the simulated UR5e (MuJoCo, headless); a
real robot (``ur_rtde``) implements the same :class:`ExecutionBackend` Protocol.
"""

from cadless.robot.execution.backend import (
    BACKENDS,
    ExecutionBackend,
    ExecutionLog,
    get_backend,
    register_backend,
)
from cadless.robot.execution.trajectory import Trajectory, read_trajectory, write_trajectory, zigzag_trajectory

__all__ = ["BACKENDS", "ExecutionBackend", "ExecutionLog", "Trajectory", "get_backend", "read_trajectory",
           "register_backend", "write_trajectory", "zigzag_trajectory"]
