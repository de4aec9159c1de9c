"""The report's clearance section (issue 14): how close the robot comes to the cell along the program.

One plot of the clearance of every move (the distance of the robot, tool and camera to the
table, workpiece, scene and keep-out boxes, as ``trajectory.json`` ``clearance_m`` holds it)
against the waypoint index, free moves and contact moves apart, with the configured
minimum; and a table of the closest approach of each kind (body, object, where).
"""

from __future__ import annotations

import html
from typing import Any

from cadless.report.figures import line_plot


def clearance_section(motion: dict[str, Any] | None, waypoints: list[dict[str, Any]] | None,
                      min_clearance_m: float = 0.010) -> list[str]:
    """HTML parts of the section; empty when the plan holds no clearance.

    Parameters
    ----------
    motion : dict or None
        ``metrics.json`` ``planning.motion``.
    waypoints : list of dict or None
        ``trajectory.json`` ``waypoints`` (with ``clearance_m`` and ``kind``).
    min_clearance_m : float, metres
        The clearance the free moves were held to (drawn as a line).
    """
    if not motion or not waypoints or not any("clearance_m" in w for w in waypoints):
        return []
    xs = list(range(len(waypoints)))
    free = [None if w.get("kind") == "contact" or w.get("clearance_m") is None else 1e3 * w["clearance_m"]
            for w in waypoints]
    contact = [1e3 * w["clearance_m"] if w.get("kind") == "contact" and w.get("clearance_m") is not None else None
               for w in waypoints]
    limit = 1e3 * min_clearance_m
    parts = ["<h2>Clearance of the robot along the program</h2>",
             "<p class='note'>Every move was checked along its interpolation (movel: Cartesian; movej: joints) "
             "against the table, the workpiece, the rest of the fused scene and the keep-out boxes; the arm, the "
             "tool cylinder and the camera are modelled as spheres (their error subtracted). Contact moves do not "
             "count the tool against the workpiece. Values above 50 mm are shown as 50 mm. "
             f"{html.escape(str(motion.get('definition', '')))}</p>",
             line_plot([("free moves", xs, free), ("contact moves", xs, contact),
                        ("minimum for free moves", [0, len(xs) - 1], [limit, limit])],
                       "Clearance of the move into each waypoint", "waypoint", "clearance (mm)",
                       dashed=("minimum for free moves",))]
    rows = []
    for name in ("free", "contact"):
        c = motion.get(f"closest_{name}")
        if c is not None:
            tcp = ", ".join(f"{1e3 * v:.0f}" for v in c["tcp_m"])
            rows.append(f"<tr><td>{name}</td><td>{1e3 * motion[f'min_{name}_clearance_m']:.1f} mm</td>"
                        f"<td>{html.escape(c['body'])}</td><td>{html.escape(c['object'])}</td>"
                        f"<td>move {c['move']}</td><td>TCP at ({tcp}) mm</td></tr>")
    if rows:
        parts.append("<table><tr><th>moves</th><th>closest</th><th>body</th><th>object</th><th>where</th>"
                     "<th></th></tr>" + "".join(rows) + "</table>")
    return parts
