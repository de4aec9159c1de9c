"""The report's program sections (issue 14): cycle time and dry run; the touch-stop along the tool axis.

* :func:`program_section`: the estimated cycle time per segment (approach, touch-down,
  contact, retract) and per area, the return home, and whether ``program-dryrun.script``
  was written (offset, speed, its own time and clearance) or why not;
* :func:`tool_axis_parts`: in the touch-stop section, the error along the tool axis and
  the tool's angle to the true normal along the path, their table and the verdict.
"""

from __future__ import annotations

import html
import math
from typing import Any

from cadless.report.figures import line_plot


def _table(header: list[str], rows: list[list[Any]]) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def program_section(planning: dict[str, Any] | None) -> list[str]:
    """HTML parts: the cycle time table and the dry run; empty without a planned program.

    Parameters
    ----------
    planning : dict or None
        ``metrics.json`` ``planning`` (its ``cycle_time`` and ``dryrun``).
    """
    c = (planning or {}).get("cycle_time")
    if not c:
        return []
    rows = [[f"{s['segment']}: {s['label'] or 'pass'}", f"{s['approach_s']:.1f}", f"{s['touch_s']:.1f}",
             f"{s['contact_s']:.1f}", f"{s['retract_s']:.1f}", f"{s['total_s']:.1f}",
             f"{s['contact_length_m'] * 1e3:.0f}"] for s in c["segments"]]
    rows.append(["back to the safe home", "", "", "", "", f"{c['home_return_s']:.1f}", ""])
    rows.append(["total", "", "", f"{c['contact_s']:.1f}", "", f"{c['total_s']:.1f}", ""])
    areas = ", ".join(f"{html.escape(k)} {v:.1f} s" for k, v in c.get("areas_s", {}).items())
    parts = ["<h2>Program: cycle time and dry run</h2>",
             f"<p class='note'>Estimated time of <code>program.script</code>: {c['total_s']:.1f} s "
             f"(per area: {areas}). {html.escape(c.get('definition', ''))}.</p>",
             _table(["segment", "approach (s)", "touch-down (s)", "contact (s)", "retract (s)", "total (s)",
                     "contact path (mm)"], rows)]
    parts += _dryrun_parts((planning or {}).get("dryrun"))
    return parts


def _dryrun_parts(d: dict[str, Any] | None) -> list[str]:
    if not d:
        return ["<p class='note'>No dry run was asked for (<code>export.dryrun: false</code>).</p>"]
    if not d.get("written"):
        return [f"<p class='warn'><b>No dry run written:</b> {html.escape(str(d.get('problem', '')))}</p>"]
    return [f"<p class='note'>Dry run <code>{html.escape(d['file'])}</code> for the first try on the cell: the "
            f"same path {d['offset_m'] * 1e3:g} mm away from the surface along the tool axis, no force mode, "
            f"{100 * d['speed_factor']:g} % of the program's speeds (at most {d['max_speed_m_s'] * 1e3:g} mm/s), "
            f"the same safe home; {d.get('cycle_time_s', 0):.1f} s. Collision-checked: closest "
            f"{d.get('min_clearance_m', 0) * 1e3:.1f} mm ({html.escape(d.get('closest', ''))}).</p>"]


def tool_axis_parts(ta: dict[str, Any], tc: dict[str, Any]) -> list[str]:
    """HTML parts of the touch-stop along the tool axis; empty for an evaluation without them.

    Parameters
    ----------
    ta : dict
        ``metrics.json`` ``trajectory_accuracy``.
    tc : dict
        ``evaluation.json`` ``touch`` curves.
    """
    e = ta.get("tool_axis_error_m")
    if not e:
        return []
    s_mm = [x * 1000 for x in tc["path_s_m"]]
    parts = ["<h3>Along the tool axis</h3>",
             "<p class='note'>On a side face the height error hides the error: along tool z (the direction "
             "force mode pushes in) the waypoint's distance to the true surface, and the angle between tool z and "
             "the true surface normal.</p>"]
    if tc.get("tool_axis_error_m"):
        parts.append(line_plot([("error along tool z", s_mm, [None if v is None else v * 1000
                                                             for v in tc["tool_axis_error_m"]])],
                               "Error along the tool axis", "path (mm)", "waypoint to surface along tool z (mm)"))
    if tc.get("tool_angle_rad"):
        parts.append(line_plot([("tool angle", s_mm, [None if v is None else math.degrees(v)
                                                      for v in tc["tool_angle_rad"]])],
                               "Tool axis against the true normal", "path (mm)", "angle (deg)"))
    g = ta.get("tool_angle_rad") or {}
    rows = [["|error| along tool z (mm)", f"{e['min'] * 1e3:.3f}", f"{e['mean'] * 1e3:.3f}", f"{e['p95'] * 1e3:.3f}",
             f"{e['max'] * 1e3:.3f}"]]
    if g:
        rows.append(["tool angle to the true normal (deg)", "", f"{math.degrees(g['mean']):.2f}",
                     f"{math.degrees(g['p95']):.2f}", f"{math.degrees(g['max']):.2f}"])
    parts.append(_table(["", "min", "mean", "p95", "max"], rows))
    verdict = ta.get("verdict") or {}
    for line in verdict.get("problems", []):
        parts.append(f"<p class='warn'><b>FAILED:</b> {html.escape(line)}</p>")
    if verdict.get("ok"):
        parts.append(f"<p class='note'>Verdict: within {verdict['max_tool_axis_error_m'] * 1e3:g} mm along the tool "
                     f"axis and {math.degrees(verdict['max_tool_angle_rad']):g} deg of the true normal "
                     f"({html.escape(verdict.get('rule', ''))}; {html.escape(verdict.get('note', ''))}).</p>")
    return parts
