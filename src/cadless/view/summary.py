"""What the viewer says about a planned trajectory: the program summary and limit warnings."""

from __future__ import annotations

from typing import Any

import numpy as np

from cadless.robot.safety import SafetyLimits
from cadless.trajectory import CONTACT, Trajectory


def program_summary(traj: Trajectory) -> dict[str, Any]:
    """Segments, waypoints, contact length, force and speed ranges and the estimated time.

    The time sums, over consecutive waypoints, the distance over the speed of the motion
    that ends at the waypoint (the trajectory's ``speed_m_s`` convention): free travel,
    approach, touch-stop, contact and retract; blending and accelerations are ignored.
    """
    p, v, kind = traj.positions_m, traj.speed_m_s, traj.kind
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    time_s = float(np.sum(step / np.maximum(v[1:], 1e-6)))
    contact = kind == CONTACT
    # moves in contact (the touch-stop move onto the first contact waypoint is not one)
    moving = np.r_[False, contact[1:] & contact[:-1] & (traj.segment[1:] == traj.segment[:-1])]
    f, sp = traj.force_n[contact], v[moving]
    lengths = traj.contact_length_m()
    segs = [{"segment": i, "label": s.label, "contact_waypoints": int(s.contact.sum()),
             "length_mm": round(lengths[i] * 1e3, 1),
             "force_n": round(float(s.force_n[s.contact].max()), 2) if s.contact.any() else 0.0,
             "speed_mm_s": round(float(np.median(s.speed_m_s[s.contact])) * 1e3, 1) if s.contact.any() else 0.0}
            for i, s in enumerate(traj.split())]
    return {"segments": traj.n_segments, "waypoints": int(len(p)), "contact_waypoints": int(contact.sum()),
            "contact_length_mm": round(float(sum(lengths)) * 1e3, 1),
            "force_n": [round(float(f.min()), 2), round(float(f.max()), 2)] if len(f) else [0.0, 0.0],
            "speed_mm_s": [round(float(sp.min()) * 1e3, 1), round(float(sp.max()) * 1e3, 1)] if len(sp) else [0, 0],
            "estimated_time_s": round(time_s, 1), "per_segment": segs}


def limit_warnings(traj: Trajectory, limits: SafetyLimits, share: float = 0.8) -> list[str]:
    """Values close to a safety limit (above ``share`` of it): worth a look before running."""
    contact = traj.contact
    out = []
    fmax = float(traj.force_n[contact].max()) if contact.any() else 0.0
    if fmax > share * limits.max_force_n:
        out.append(f"contact force {fmax:g} N is {100 * fmax / limits.max_force_n:.0f} % of the limit "
                   f"{limits.max_force_n:g} N")
    vmax = float(traj.speed_m_s[contact].max()) if contact.any() else 0.0
    if vmax > share * limits.max_speed_m_s:
        out.append(f"contact speed {vmax * 1e3:g} mm/s is {100 * vmax / limits.max_speed_m_s:.0f} % of the limit "
                   f"{limits.max_speed_m_s * 1e3:g} mm/s")
    return out
