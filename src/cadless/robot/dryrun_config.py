"""The dry run's settings (``config.yaml`` section ``export``): a leaf, so that the run
configuration imports it without the collision check (:mod:`cadless.robot.dryrun`)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from cadless.errors import ConfigError


@dataclass(frozen=True)
class DryRunConfig:
    """``program-dryrun.script`` settings (``config.yaml`` section ``export``; SI units).

    Attributes
    ----------
    dryrun : bool
        Write the dry run beside every program.
    dryrun_offset_m : float, metres
        How far every waypoint is moved away from the surface along its tool axis.
    dryrun_speed_factor : float
        Every speed of the program times this (0 < f <= 1).
    dryrun_max_speed_m_s : float, m/s
        No linear move of the dry run is faster.
    """

    dryrun: bool = True
    dryrun_offset_m: float = 0.020
    dryrun_speed_factor: float = 0.5
    dryrun_max_speed_m_s: float = 0.100

    def check(self) -> DryRunConfig:
        """Return self, or raise :class:`ConfigError` naming the field."""
        if not 0.005 <= self.dryrun_offset_m <= 0.2:
            raise ConfigError(f"export.dryrun_offset_m: expected 0.005..0.2 m (metres), got {self.dryrun_offset_m}")
        if not 0 < self.dryrun_speed_factor <= 1:
            raise ConfigError(f"export.dryrun_speed_factor: expected 0 < f <= 1, got {self.dryrun_speed_factor}")
        if not 0 < self.dryrun_max_speed_m_s <= 0.25:
            raise ConfigError(f"export.dryrun_max_speed_m_s: expected 0 < v <= 0.25 m/s, got "
                              f"{self.dryrun_max_speed_m_s}")
        return self

    def motion(self, program: Any) -> Any:
        """The dry run's speeds from the program's (:class:`cadless.robot.cycletime.MotionParams`)."""
        return replace(program, joint_speed_rad_s=program.joint_speed_rad_s * self.dryrun_speed_factor,
                       touch_speed_m_s=None, speed_factor=1.0, max_speed_m_s=None)
