"""The report's "What the scan missed" section, from ``gaps.json`` and ``metrics.json`` (issue 15).

Totals (the coverage estimate, unseen, single-view and grazing areas, the job's work
area), coverage before and after for a merged run (``coverage_by_group``: the estimate
with the first scan's frames only, then with each added scan), the largest patches with
their reason, and the patches' points as layers of the 3D view (:func:`gap_point_sets`),
coloured by kind.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np

#: Layer colour per patch kind (unseen: red; single view: orange; grazing: yellow).
KIND_COLOURS = {"unseen": "#d62728", "single_view": "#ff7f0e", "grazing": "#d4b000"}
KIND_NAMES = {"unseen": "unseen (holes)", "single_view": "seen by one view", "grazing": "seen only at grazing angles"}
#: Patches listed in the table, at most.
MAX_ROWS = 8


def gap_point_sets(gaps: dict[str, Any] | None) -> list[tuple[str, np.ndarray, str]]:
    """(layer name, (N, 3) points in metres, colour) per patch kind with points, workpiece patches only."""
    if not gaps:
        return []
    out = []
    for kind, colour in KIND_COLOURS.items():
        pts = [p["points_m"] for p in gaps.get("patches", []) if p.get("kind") == kind and p.get("on") == "workpiece"
               and p.get("points_m")]
        if pts:
            out.append((f"gaps: {KIND_NAMES[kind]}", np.concatenate([np.asarray(p, float) for p in pts]), colour))
    return out


def _mm2(x: float | None) -> str:
    return "–" if x is None else f"{x * 1e6:.0f}"


def gaps_section(metrics: dict[str, Any], gaps: dict[str, Any] | None) -> list[str]:
    """HTML parts of the section (empty when the run has no gap analysis)."""
    t = (gaps or {}).get("totals") or metrics.get("gaps")
    if not t:
        return []
    e = html.escape
    parts = ["<h2>What the scan missed</h2>",
             f"<p class='note'>Coverage estimate <b>{100 * t['coverage_estimate']:.1f} %</b> of the workpiece surface "
             f"(reconstructed, or next to space no view saw into): unseen {_mm2(t['unseen_workpiece_m2'])} mm², seen "
             f"by one view only {_mm2(t['single_view_m2'])} mm², only at grazing angles {_mm2(t['grazing_m2'])} mm². "
             "In the 3D view: red holes, orange single-view, yellow grazing surface. `cadless rescan` proposes the "
             "views that see them (docs/rescan.md).</p>"]
    job = t.get("job_area") or {}
    if job.get("holes"):
        parts.append(f"<p class='warn'>The job's work area has {job['holes']} hole(s), {_mm2(job['unseen_m2'])} mm² "
                     "unseen.</p>")
    groups = t.get("coverage_by_group")
    if groups:
        rows = "".join(f"<tr><td>first {g['scans']} scan(s)</td><td>{g.get('frames', '')}</td>"
                       f"<td>{100 * g['coverage_estimate']:.1f}</td></tr>" for g in groups)
        parts.append("<table><thead><tr><th>coverage before and after</th><th>frames</th><th>estimate (%)</th>"
                     f"</tr></thead><tbody>{rows}</tbody></table>")
    patches = [p for p in (gaps or {}).get("patches", []) if p.get("on") == "workpiece"][:MAX_ROWS]
    if patches:
        rows = "".join(f"<tr><td>{e(str(p['why']))}</td><td>{_mm2(p['area_m2'])}</td>"
                       f"<td>{', '.join(f'{1e3 * c:.0f}' for c in p['centre_m'])}</td></tr>" for p in patches)
        parts.append("<table><thead><tr><th>patch</th><th>area (mm²)</th><th>centre (mm, base)</th></tr></thead>"
                     f"<tbody>{rows}</tbody></table>")
    return parts
