"""Safety limits of the cell, as a robot integrator sets them, and the checks against them.

Defaults (:class:`SafetyLimits`): contact force at most 30 N, contact speed at most
100 mm/s, touch-stop approach at most 10 mm/s, and every waypoint inside the workspace box
(default: the UR5e's reach around the base, above z = -50 mm). A job that asks for more is
refused at load time unless its ``limits`` section raises the limit explicitly::

    limits: {max_force_n: 50, max_speed_mm_s: 250, max_approach_speed_mm_s: 20,
             workspace_mm: {min_mm: [-500, -800, -10], max_mm: [500, 0, 600]}}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.errors import ConfigError, StageError
from cadless.geometry import AxisBox

MM = 1e-3
LIMIT_KEYS = ("max_force_n", "max_speed_mm_s", "max_approach_speed_mm_s", "max_deviation_mm",
              "workspace_mm")
#: Hard ceilings a job cannot raise a limit beyond (UR5e force mode and speeds).
HARD_MAX_FORCE_N = 150.0
HARD_MAX_SPEED_M_S = 1.0
HARD_MAX_APPROACH_M_S = 0.05


class SafetyLimitError(StageError):
    """A planned program would exceed the configured safety limits."""


@dataclass(frozen=True, eq=False)
class SafetyLimits:
    """The limits every exported program stays within.

    Attributes
    ----------
    max_force_n : float, newtons
        Largest contact force along tool z.
    max_speed_m_s : float, m/s
        Largest tool speed while in contact.
    max_approach_speed_m_s : float, m/s
        Largest touch-stop speed towards the surface (also the force-mode speed limit
        along the compliant axis: if contact is lost the tool moves no faster).
    max_deviation_m : float, metres
        Force-mode deviation limit on the non-compliant axes (always set in the program).
    workspace : AxisBox, metres, base frame
        Every waypoint (contact, approach and retract) must lie inside.
    """

    max_force_n: float = 30.0
    max_speed_m_s: float = 0.100
    max_approach_speed_m_s: float = 0.010
    max_deviation_m: float = 0.010
    workspace: AxisBox = field(default_factory=lambda: AxisBox((-0.85, -0.85, -0.05), (0.85, 0.85, 0.90)))

    def to_yaml_dict(self) -> dict[str, Any]:
        return {"max_force_n": self.max_force_n, "max_speed_mm_s": round(self.max_speed_m_s / MM, 3),
                "max_approach_speed_mm_s": round(self.max_approach_speed_m_s / MM, 3),
                "max_deviation_mm": round(self.max_deviation_m / MM, 3),
                "workspace_mm": {"min_mm": [round(v / MM, 3) for v in self.workspace.min_m],
                                 "max_mm": [round(v / MM, 3) for v in self.workspace.max_m]}}


def parse_limits(d: Any, where: str = "limits") -> SafetyLimits:
    """:class:`SafetyLimits` from a job file's ``limits`` mapping (newtons, mm/s, mm).

    Raises
    ------
    ConfigError
        On an unknown key, a non-positive value, or a value above the hard ceilings
        (150 N, 1000 mm/s, 50 mm/s approach).
    """
    if d is None:
        return SafetyLimits()
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping, got {d!r}")
    extra = sorted(set(d) - set(LIMIT_KEYS))
    if extra:
        raise ConfigError(f"{where}: unknown keys {extra}; expected some of {list(LIMIT_KEYS)}")
    base = SafetyLimits()

    def num(key: str, default: float, ceiling: float) -> float:
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{where}.{key}: expected a positive number, got {v!r}")
        if v > ceiling:
            raise ConfigError(f"{where}.{key}: {v:g} is above the hard ceiling {ceiling:g}")
        return float(v)

    ws = base.workspace
    if "workspace_mm" in d:
        w = d["workspace_mm"]
        try:
            lo = [float(v) * MM for v in w["min_mm"]]
            hi = [float(v) * MM for v in w["max_mm"]]
            ws = AxisBox(lo, hi)
        except (TypeError, KeyError, ValueError):
            raise ConfigError(f"{where}.workspace_mm: expected {{min_mm: [x, y, z], max_mm: [x, y, z]}} "
                              f"with max > min, got {w!r}") from None
    return SafetyLimits(
        max_force_n=num("max_force_n", base.max_force_n, HARD_MAX_FORCE_N),
        max_speed_m_s=num("max_speed_mm_s", base.max_speed_m_s / MM, HARD_MAX_SPEED_M_S / MM) * MM,
        max_approach_speed_m_s=num("max_approach_speed_mm_s", base.max_approach_speed_m_s / MM,
                                   HARD_MAX_APPROACH_M_S / MM) * MM,
        max_deviation_m=num("max_deviation_mm", base.max_deviation_m / MM, 100.0) * MM,
        workspace=ws)


def check_process(process: Any, limits: SafetyLimits, where: str = "process") -> None:
    """Refuse a process (a :class:`cadless.toolpath.job.ProcessSpec`) beyond the limits.

    Raises
    ------
    ConfigError
        Naming the field, the asked value and the limit, and how to raise it.
    """
    checks = [("force_n", process.force_n, limits.max_force_n, "limits.max_force_n", 1.0, "N"),
              ("speed_mm_s", process.speed_m_s, limits.max_speed_m_s, "limits.max_speed_mm_s", MM, "mm/s"),
              ("approach_speed_mm_s", process.approach_speed_m_s, limits.max_approach_speed_m_s,
               "limits.max_approach_speed_mm_s", MM, "mm/s")]
    for key, asked, limit, knob, unit, name in checks:
        if asked > limit * (1 + 1e-9):
            raise ConfigError(f"{where}.{key}: {asked / unit:g} {name} exceeds the safety limit "
                              f"{limit / unit:g} {name}; raise {knob} in the job explicitly to allow it")


def check_trajectory(traj: Any, limits: SafetyLimits) -> None:
    """Verify a planned :class:`~cadless.toolpath.types.Trajectory` against the limits.

    Raises
    ------
    SafetyLimitError
        Listing the offending waypoints (global indices, as in ``trajectory.json``).
    """
    from cadless.toolpath.types import APPROACH, CONTACT

    w = traj.stacked()
    problems = []
    over_f = np.flatnonzero(w["force_n"] > limits.max_force_n + 1e-9)
    if len(over_f):
        problems.append(f"force above {limits.max_force_n:g} N at waypoints {_idx(over_f)}")
    contact = w["kind"] == CONTACT
    first = contact & np.concatenate([[True], w["kind"][:-1] == APPROACH])
    over_v = np.flatnonzero(contact & ~first & (w["speed_m_s"] > limits.max_speed_m_s + 1e-12))
    if len(over_v):
        problems.append(f"contact speed above {limits.max_speed_m_s / MM:g} mm/s at waypoints {_idx(over_v)}")
    over_a = np.flatnonzero(first & (w["speed_m_s"] > limits.max_approach_speed_m_s + 1e-12))
    if len(over_a):
        problems.append(f"touch-stop speed above {limits.max_approach_speed_m_s / MM:g} mm/s at waypoints "
                        f"{_idx(over_a)}")
    if np.any((w["force_n"] != 0) & ~contact):
        problems.append("non-contact waypoints with a force")
    outside = np.flatnonzero(~limits.workspace.contains(w["positions_m"]))
    if len(outside):
        problems.append(f"waypoints {_idx(outside)} outside the workspace box {limits.workspace} "
                        "(limits.workspace_mm)")
    if problems:
        raise SafetyLimitError("program refused by the safety limits: " + "; ".join(problems))


def _idx(idx: np.ndarray, limit: int = 8) -> str:
    items = ", ".join(str(int(i)) for i in idx[:limit])
    return f"[{items}{', ...' if len(idx) > limit else ''}] ({len(idx)} in all)"
