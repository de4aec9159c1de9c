"""Execution backends: follow a trajectory in force mode and record force and position.

``get_backend("mujoco", heightfield=...)`` is the simulated UR5e (MuJoCo, headless); a
real robot (``ur_rtde``) implements the same :class:`ExecutionBackend` Protocol. The
trajectory they follow is :class:`cadless.trajectory.Trajectory`.
"""

from cadless.robot.execution.backend import (
    BACKENDS,
    ExecutionBackend,
    ExecutionLog,
    check_executable,
    get_backend,
    register_backend,
)

__all__ = ["BACKENDS", "ExecutionBackend", "ExecutionLog", "check_executable", "get_backend", "register_backend"]
