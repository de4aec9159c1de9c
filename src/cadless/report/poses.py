"""The report's "Camera poses" section: where the poses came from, and how sure they are.

Rendered from ``metrics.json`` only: the pose source asked for and the one used (with
``auto``'s reason), the calibration health check of ``hybrid``/``auto`` (its status, the
correction, what the views pin down and what they do not, with the view that would fix
it), the odometry's keyframes and dropped frames, and the poses' ATE / RPE against the
truth once ``cadless evaluate --truth`` has run.
"""

from __future__ import annotations

import html
import math
from typing import Any

STATUS_CLASS = {"ok": "note", "recalibrate": "warn", "unreliable": "warn"}


def _row(name: str, value: str) -> str:
    return f"<tr><td>{html.escape(name)}</td><td>{value}</td></tr>"


def _calibration_rows(cal: dict[str, Any]) -> list[str]:
    status = str(cal.get("status", "?"))
    cls = STATUS_CLASS.get(status, "note")
    rows = [_row("calibration status", f"<span class='{cls}'><b>{html.escape(status)}</b></span> "
                 f"({'applied' if cal.get('applied') else 'not applied: robot poses kept'})"),
            _row("hand-eye correction", f"{1e3 * cal.get('correction_translation_m', 0):.2f} mm / "
                 f"{math.degrees(cal.get('correction_rotation_rad', 0)):.3f} deg")]
    if cal.get("depth_scale_bias") is not None:
        rows.append(_row("depth scale bias", f"{100 * cal['depth_scale_bias']:+.3f} %"))
    obs = cal.get("observable_correction")
    if obs:
        rows.append(_row("pinned down by the views", f"{1e3 * obs['translation_m']:.2f} mm / "
                         f"{math.degrees(obs['rotation_rad']):.3f} deg"))
    dis = cal.get("disagreement_rms_m") or {}
    if dis.get("before") is not None and dis.get("after") is not None:
        rows.append(_row("views' disagreement (RMS)", f"{1e3 * dis['before']:.3f} mm before, "
                         f"{1e3 * dis['after']:.3f} mm after"))
    unobs = cal.get("unobservable") or []
    rows.append(_row("not observable from these views",
                     "none" if not unobs else html.escape("; ".join(unobs))
                     + (f"<br><b>{html.escape(cal['advice'])}</b>" if cal.get("advice") else "")))
    if cal.get("reason"):
        rows.append(_row("why not applied", f"<span class='warn'>{html.escape(str(cal['reason']))}</span>"))
    return rows


def _odometry_rows(p: dict[str, Any]) -> list[str]:
    rows = [_row("keyframes", str(p.get("keyframes", "?"))),
            _row("frames dropped", html.escape(", ".join(str(f) for f in p.get("skipped_frames", [])) or "none"))]
    for f in (p.get("failures") or [])[:5]:
        rows.append(_row(f"frame {f['frames'][0]} -> {f['frames'][1]}", f"<span class='warn'>"
                         f"{html.escape(str(f['reason']))}</span>"))
    return rows


def _accuracy_rows(pa: dict[str, Any]) -> list[str]:
    rows = [_row("ATE (base frame / aligned)", f"{1e3 * pa['ate_m']['rmse']:.2f} / "
                 f"{1e3 * pa['ate_aligned_m']['rmse']:.2f} mm RMSE over {pa['frames']} frames")]
    if pa.get("ate_share_of_path") is not None:
        rows.append(_row("ATE / path length", f"{100 * pa['ate_share_of_path']:.2f} %"))
    rpe_t, rpe_r = pa["rpe_translation_m"]["rmse"], pa["rpe_rotation_rad"]["rmse"]
    if math.isfinite(rpe_t):
        rows.append(_row("RPE per step", f"{1e3 * rpe_t:.2f} mm / {math.degrees(rpe_r):.3f} deg"))
    return rows


def poses_section(metrics: dict[str, Any]) -> list[str]:
    """HTML parts of the "Camera poses" section (empty when metrics has no pose information)."""
    p = metrics.get("poses") or {}
    if not p and not metrics.get("pose_source"):
        return []
    asked, used = metrics.get("pose_source", "?"), p.get("used", metrics.get("pose_source", "?"))
    rows = [_row("source", html.escape(f"{used}" + (f" (asked: {asked})" if asked != used else "")))]
    if p.get("why"):
        rows.append(_row("why", html.escape(str(p["why"]))))
    if isinstance(p.get("calibration"), dict):
        rows += _calibration_rows(p["calibration"])
    if "keyframes" in p:
        rows += _odometry_rows(p)
    if isinstance(metrics.get("pose_accuracy"), dict):
        rows += _accuracy_rows(metrics["pose_accuracy"])
    return ["<h2>Camera poses</h2>", "<table>" + "".join(rows) + "</table>"]
