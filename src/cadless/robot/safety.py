"""Safety limits of the cell, as a robot integrator sets them, and the checks against them.

Every motion of an exported program is bounded (:class:`SafetyLimits`):

* contact: force at most 30 N, speed at most 100 mm/s, touch-stop approach at most 10 mm/s;
* free motion (to the approach pose, away from the retract pose, between segments): at most
  250 mm/s (ISO 10218-1's "reduced speed", what an integrator allows near a part without
  a risk assessment of faster moves) and accelerations at most 1.2 m/s^2 (the UR default
  tool acceleration);
* the approach and retract poses at least 5 mm off the surface (``min_clearance_mm``):
  the free motion ends there at travel speed, so the clearance must exceed the
  reconstruction's worst height error (the papers: 3 mm max on a box; here 0.6 mm);
* every waypoint inside the workspace box (default: the UR5e's reach around the base,
  above z = -50 mm); force-mode deviation limit 10 mm on the non-compliant axes.

A job that asks for more is refused at load time unless its ``limits`` section raises the
limit explicitly, up to hard ceilings no job can pass (:data:`HARD_LIMITS`)::

    limits: {max_force_n: 50, max_speed_mm_s: 250, max_approach_speed_mm_s: 20,
             max_travel_speed_mm_s: 500, min_clearance_mm: 3,
             workspace_mm: {min_mm: [-500, -800, -10], max_mm: [500, 0, 600]}}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.errors import ConfigError, StageError
from cadless.geometry import AxisBox
from cadless.safeio import short
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory

MM = 1e-3
LIMIT_KEYS = ("max_force_n", "max_speed_mm_s", "max_approach_speed_mm_s", "max_deviation_mm",
              "workspace_mm", "max_travel_speed_mm_s", "max_accel_mm_s2", "min_clearance_mm")
#: Hard ceilings a job cannot raise a limit beyond (UR5e force mode and speeds).
HARD_MAX_FORCE_N = 150.0
HARD_MAX_SPEED_M_S = 1.0
HARD_MAX_APPROACH_M_S = 0.05
#: The UR5e's largest TCP speed.
HARD_MAX_TRAVEL_M_S = 1.0
#: Accelerations beyond this make a 5 kg payload swing; UR's own maximum for linear moves
#: in the teach pendant is 5 m/s^2 too.
HARD_MAX_ACCEL_M_S2 = 5.0
#: Deviation limit of force mode on the non-compliant axes: how far a tool that lost
#: contact may drift sideways before the controller stops it (2.5x the default 10 mm).
HARD_MAX_DEVIATION_M = 0.025
#: The approach pose can never be closer to the surface than this (the reconstruction's
#: noise and the robot's repeatability add up to about a millimetre).
HARD_MIN_CLEARANCE_M = 0.002
#: No waypoint can be farther from the base than the UR5e's reach (0.85 m) plus the longest
#: accepted TCP (0.5 m): a workspace box beyond that is a typo.
HARD_WORKSPACE = AxisBox((-1.35, -1.35, -1.35), (1.35, 1.35, 1.5))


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
    max_travel_speed_m_s : float, m/s
        Largest free-motion tool speed (to the approach pose, from the retract pose).
    max_accel_m_s2 : float, m/s^2
        Largest tool acceleration of a ``movel``/``movep``.
    min_clearance_m : float, metres
        Smallest distance of the approach and retract poses from their contact waypoint.
    """

    max_force_n: float = 30.0
    max_speed_m_s: float = 0.100
    max_approach_speed_m_s: float = 0.010
    max_deviation_m: float = 0.010
    workspace: AxisBox = field(default_factory=lambda: AxisBox((-0.85, -0.85, -0.05), (0.85, 0.85, 0.90)))
    max_travel_speed_m_s: float = 0.250
    max_accel_m_s2: float = 1.2
    min_clearance_m: float = 0.005

    def to_yaml_dict(self) -> dict[str, Any]:
        return {"max_force_n": float(self.max_force_n), "max_speed_mm_s": round(self.max_speed_m_s / MM, 3),
                "max_approach_speed_mm_s": round(self.max_approach_speed_m_s / MM, 3),
                "max_deviation_mm": round(self.max_deviation_m / MM, 3),
                "workspace_mm": {"min_mm": [round(float(v) / MM, 3) for v in self.workspace.min_m],
                                 "max_mm": [round(float(v) / MM, 3) for v in self.workspace.max_m]},
                "max_travel_speed_mm_s": round(self.max_travel_speed_m_s / MM, 3),
                "max_accel_mm_s2": round(self.max_accel_m_s2 / MM, 3),
                "min_clearance_mm": round(self.min_clearance_m / MM, 3)}


#: Limit key -> (hard bound in job units, "ceiling" or "floor"); the bound no job can pass.
HARD_LIMITS: dict[str, tuple[float, str]] = {
    "max_force_n": (HARD_MAX_FORCE_N, "ceiling"),
    "max_speed_mm_s": (HARD_MAX_SPEED_M_S / MM, "ceiling"),
    "max_approach_speed_mm_s": (HARD_MAX_APPROACH_M_S / MM, "ceiling"),
    "max_deviation_mm": (HARD_MAX_DEVIATION_M / MM, "ceiling"),
    "max_travel_speed_mm_s": (HARD_MAX_TRAVEL_M_S / MM, "ceiling"),
    "max_accel_mm_s2": (HARD_MAX_ACCEL_M_S2 / MM, "ceiling"),
    "min_clearance_mm": (HARD_MIN_CLEARANCE_M / MM, "floor"),
}


def parse_limits(d: Any, where: str = "limits") -> SafetyLimits:
    """:class:`SafetyLimits` from a job file's ``limits`` mapping (newtons, mm/s, mm/s^2, mm).

    Raises
    ------
    ConfigError
        On an unknown key, a non-positive value, a value beyond its hard bound
        (:data:`HARD_LIMITS`: 150 N, 1000 mm/s, 50 mm/s approach, 25 mm deviation,
        1000 mm/s travel, 5000 mm/s^2, clearance at least 2 mm), or a workspace box
        reaching beyond :data:`HARD_WORKSPACE`.
    """
    if d is None:
        return SafetyLimits()
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping, got {short(d)}")
    extra = sorted(str(k) for k in set(d) - set(LIMIT_KEYS))
    if extra:
        raise ConfigError(f"{where}: unknown keys {extra}; expected some of {list(LIMIT_KEYS)}")
    base = SafetyLimits()

    def num(key: str, default: float) -> float:
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{where}.{key}: expected a positive number, got {short(v)}")
        bound, kind = HARD_LIMITS[key]
        if kind == "ceiling" and v > bound:
            raise ConfigError(f"{where}.{key}: {v:g} is above the hard ceiling {bound:g}")
        if kind == "floor" and v < bound:
            raise ConfigError(f"{where}.{key}: {v:g} is below the hard floor {bound:g}")
        return float(v)

    return SafetyLimits(
        max_force_n=num("max_force_n", base.max_force_n),
        max_speed_m_s=num("max_speed_mm_s", base.max_speed_m_s / MM) * MM,
        max_approach_speed_m_s=num("max_approach_speed_mm_s", base.max_approach_speed_m_s / MM) * MM,
        max_deviation_m=num("max_deviation_mm", base.max_deviation_m / MM) * MM,
        workspace=_workspace(d, where, base.workspace),
        max_travel_speed_m_s=num("max_travel_speed_mm_s", base.max_travel_speed_m_s / MM) * MM,
        max_accel_m_s2=num("max_accel_mm_s2", base.max_accel_m_s2 / MM) * MM,
        min_clearance_m=num("min_clearance_mm", base.min_clearance_m / MM) * MM)


def _workspace(d: dict[str, Any], where: str, default: AxisBox) -> AxisBox:
    if "workspace_mm" not in d:
        return default
    w = d["workspace_mm"]
    try:
        lo = [float(v) * MM for v in w["min_mm"]]
        hi = [float(v) * MM for v in w["max_mm"]]
        ws = AxisBox(lo, hi)
    except (TypeError, KeyError, ValueError, IndexError):
        raise ConfigError(f"{where}.workspace_mm: expected {{min_mm: [x, y, z], max_mm: [x, y, z]}} "
                          f"with max > min, got {short(w)}") from None
    if np.any(ws.min_m < HARD_WORKSPACE.min_m - 1e-12) or np.any(ws.max_m > HARD_WORKSPACE.max_m + 1e-12):
        hard = {"min_mm": (HARD_WORKSPACE.min_m / MM).round().tolist(),
                "max_mm": (HARD_WORKSPACE.max_m / MM).round().tolist()}
        raise ConfigError(f"{where}.workspace_mm: reaches beyond {hard} (the UR5e's reach plus the longest "
                          "accepted tool); no waypoint there can be reached")
    return ws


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
               "limits.max_approach_speed_mm_s", MM, "mm/s"),
              ("travel_speed_mm_s", process.travel_speed_m_s, limits.max_travel_speed_m_s,
               "limits.max_travel_speed_mm_s", MM, "mm/s"),
              ("retract_speed_mm_s", process.retract_speed_m_s, limits.max_travel_speed_m_s,
               "limits.max_travel_speed_mm_s", MM, "mm/s")]
    for key, asked, limit, knob, unit, name in checks:
        if asked > limit * (1 + 1e-9):
            raise ConfigError(f"{where}.{key}: {asked / unit:g} {name} exceeds the safety limit "
                              f"{limit / unit:g} {name}; raise {knob} in the job explicitly to allow it")


def check_path(path: Any, limits: SafetyLimits, where: str = "path") -> None:
    """Refuse a path (a :class:`cadless.toolpath.job.PathSpec`) whose approach is too short.

    Raises
    ------
    ConfigError
        ``path.approach_mm`` below ``limits.min_clearance_mm``.
    """
    if path.approach_m < limits.min_clearance_m * (1 - 1e-9):
        raise ConfigError(f"{where}.approach_mm: {path.approach_m / MM:g} mm is below the minimum clearance "
                          f"{limits.min_clearance_m / MM:g} mm (the free motion ends there at travel speed); "
                          "lower limits.min_clearance_mm in the job explicitly to allow it")


def check_trajectory(traj: Trajectory, limits: SafetyLimits) -> None:
    """Verify a planned :class:`~cadless.trajectory.Trajectory` against the limits.

    Checks every waypoint: finite values; contact force and speed, touch-stop speed,
    free-motion speed (approach and retract waypoints) within the limits; no force off
    contact; inside the workspace box; and per segment, the approach and retract poses next
    to the contact at least ``min_clearance_m`` from their contact waypoint, on the outer
    side of the surface (against tool z).

    Raises
    ------
    SafetyLimitError
        Listing the offending waypoints (global indices, as in ``trajectory.json``).
    """
    bad = ~(np.isfinite(traj.positions_m).all(1) & np.isfinite(traj.rotations).all((1, 2))
            & np.isfinite(traj.speed_m_s) & np.isfinite(traj.force_n))
    if bad.any():
        raise SafetyLimitError(f"program refused: non-finite waypoints {_idx(np.flatnonzero(bad))}")
    problems = _motion_problems(traj, limits)
    outside = np.flatnonzero(~limits.workspace.contains(traj.positions_m))
    if len(outside):
        problems.append(f"waypoints {_idx(outside)} outside the workspace box {limits.workspace} "
                        "(limits.workspace_mm)")
    close = _short_clearances(traj, limits.min_clearance_m)
    if len(close):
        problems.append(f"approach/retract waypoints {_idx(close)} closer than {limits.min_clearance_m / MM:g} mm "
                        "to the surface, or not above it (limits.min_clearance_mm)")
    if problems:
        raise SafetyLimitError("program refused by the safety limits: " + "; ".join(problems))


def _motion_problems(traj: Trajectory, limits: SafetyLimits) -> list[str]:
    """Force and speed of every waypoint against the limits, as messages."""
    problems = []
    speed, force, kind = traj.speed_m_s, traj.force_n, traj.kind
    over_f = np.flatnonzero(force > limits.max_force_n + 1e-9)
    if len(over_f):
        problems.append(f"force above {limits.max_force_n:g} N at waypoints {_idx(over_f)}")
    contact = kind == CONTACT
    first = contact & np.concatenate([[True], kind[:-1] == APPROACH])
    over_v = np.flatnonzero(contact & ~first & (speed > limits.max_speed_m_s + 1e-12))
    if len(over_v):
        problems.append(f"contact speed above {limits.max_speed_m_s / MM:g} mm/s at waypoints {_idx(over_v)}")
    over_a = np.flatnonzero(first & (speed > limits.max_approach_speed_m_s + 1e-12))
    if len(over_a):
        problems.append(f"touch-stop speed above {limits.max_approach_speed_m_s / MM:g} mm/s at waypoints "
                        f"{_idx(over_a)}")
    free = ~contact
    over_t = np.flatnonzero(free & ((speed > limits.max_travel_speed_m_s + 1e-12) | (speed <= 0)))
    if len(over_t):
        problems.append(f"free-motion speed outside (0, {limits.max_travel_speed_m_s / MM:g}] mm/s at waypoints "
                        f"{_idx(over_t)}")
    if np.any((force != 0) & ~contact):
        problems.append("non-contact waypoints with a force")
    if np.any(contact & (force <= 0)):
        problems.append("contact waypoints without a force")
    return problems


def _short_clearances(traj: Trajectory, min_clearance_m: float) -> np.ndarray:
    """Global indices of approach/retract poses less than the clearance above their contact.

    The approach pose is the last approach waypoint before the first contact (where the
    touch-down starts), the retract pose the first retract waypoint after the last contact;
    the waypoints before and after them (entries, lifts over the scene) are travel, which
    the collision check holds clear of the scene: a lift straight up from a side face whose
    tool z tilts up by 5 deg is not "against tool z" by the clearance, and is no hazard. A
    segment with approach or retract waypoints but no contact has them all listed.
    """
    out = []
    for idx in traj.segment_indices():
        c = idx[traj.contact[idx]]
        for kind, ref in ((APPROACH, c[:1]), (RETRACT, c[-1:])):
            own = idx[traj.kind[idx] == kind]
            if not len(ref):
                out += own.tolist()
                continue
            pose = own[own < ref[0]][-1:] if kind == APPROACH else own[own > ref[0]][:1]
            for i in pose:
                d = traj.positions_m[i] - traj.positions_m[ref[0]]
                # the pose lies against tool z (outside the part) by at least the clearance
                if -(d @ traj.tool_z[ref[0]]) < min_clearance_m * (1 - 1e-6):
                    out.append(i)
    return np.array(sorted(out), dtype=int)


def _idx(idx: np.ndarray, limit: int = 8) -> str:
    items = ", ".join(str(int(i)) for i in idx[:limit])
    return f"[{items}{', ...' if len(idx) > limit else ''}] ({len(idx)} in all)"
