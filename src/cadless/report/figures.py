"""Static figures for the report as inline SVG (no scripts, no fonts, no network)."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

import numpy as np

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd")


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not math.isfinite(lo) or not math.isfinite(hi) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=raw)
    start = math.ceil(lo / step) * step
    return [round(start + i * step, 10) for i in range(int((hi - start) / step) + 1)]


def _frame(title: str, xlabel: str, ylabel: str, xlim: tuple[float, float], ylim: tuple[float, float],
           width: int, height: int) -> tuple[list[str], object, object]:
    ml, mr, mt, mb = 60, 15, 28, 42
    pw, ph = width - ml - mr, height - mt - mb

    def sx(x: float) -> float:
        return ml + (x - xlim[0]) / (xlim[1] - xlim[0]) * pw

    def sy(y: float) -> float:
        return mt + ph - (y - ylim[0]) / (ylim[1] - ylim[0]) * ph

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
             f'<rect x="0" y="0" width="{width}" height="{height}" fill="white"/>',
             f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="13">{html.escape(title)}</text>',
             f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>']
    for t in _nice_ticks(*xlim):
        if xlim[0] <= t <= xlim[1]:
            parts.append(f'<line x1="{sx(t):.1f}" y1="{mt + ph}" x2="{sx(t):.1f}" y2="{mt + ph + 4}" stroke="#888"/>'
                         f'<text x="{sx(t):.1f}" y="{mt + ph + 16}" text-anchor="middle">{t:g}</text>')
    for t in _nice_ticks(*ylim):
        if ylim[0] <= t <= ylim[1]:
            parts.append(f'<line x1="{ml}" y1="{sy(t):.1f}" x2="{ml + pw}" y2="{sy(t):.1f}" stroke="#eee"/>'
                         f'<text x="{ml - 5}" y="{sy(t) + 4:.1f}" text-anchor="end">{t:g}</text>')
    parts.append(f'<text x="{ml + pw / 2}" y="{height - 6}" text-anchor="middle">{html.escape(xlabel)}</text>')
    parts.append(f'<text x="14" y="{mt + ph / 2}" text-anchor="middle" '
                 f'transform="rotate(-90 14 {mt + ph / 2})">{html.escape(ylabel)}</text>')
    return parts, sx, sy


def line_plot(series: Sequence[tuple[str, Sequence[float], Sequence[float | None]]], title: str, xlabel: str,
              ylabel: str, width: int = 640, height: int = 280, dashed: Sequence[str] = ()) -> str:
    """An SVG line plot of ``(label, xs, ys)`` series (None in ys breaks the line)."""
    xs_all = [x for _, xs, ys in series for x, y in zip(xs, ys) if y is not None]
    ys_all = [y for _, xs, ys in series for y in ys if y is not None]
    if not xs_all:
        return f"<p>{html.escape(title)}: no data</p>"
    pad = 0.05 * (max(ys_all) - min(ys_all) or 1.0)
    parts, sx, sy = _frame(title, xlabel, ylabel, (min(xs_all), max(xs_all) if max(xs_all) > min(xs_all)
                                                   else min(xs_all) + 1), (min(ys_all) - pad, max(ys_all) + pad),
                           width, height)
    for k, (label, xs, ys) in enumerate(series):
        color = PALETTE[k % len(PALETTE)]
        pts, runs = [], []
        for x, y in zip(xs, ys):
            if y is None:
                if pts:
                    runs.append(pts)
                pts = []
            else:
                pts.append(f"{sx(x):.1f},{sy(y):.1f}")
        if pts:
            runs.append(pts)
        dash = ' stroke-dasharray="5,4"' if label in dashed else ""
        for r in runs:
            parts.append(f'<polyline fill="none" stroke="{color}" stroke-width="1.2"{dash} points="{" ".join(r)}"/>')
        parts.append(f'<rect x="{70 + 150 * k}" y="32" width="12" height="3" fill="{color}"/>'
                     f'<text x="{86 + 150 * k}" y="37">{html.escape(label)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def histogram_plot(edges: Sequence[float], counts: Sequence[int], title: str, xlabel: str, width: int = 640,
                   height: int = 260, colors: Sequence[str] | None = None) -> str:
    """An SVG bar histogram (``len(edges) == len(counts) + 1``)."""
    e = np.asarray(edges, dtype=float)
    c = np.asarray(counts, dtype=float)
    if len(c) == 0 or c.max() <= 0:
        return f"<p>{html.escape(title)}: no data</p>"
    parts, sx, sy = _frame(title, xlabel, "count", (float(e[0]), float(e[-1])), (0.0, float(c.max()) * 1.05),
                           width, height)
    for i, n in enumerate(c):
        col = colors[i] if colors is not None else PALETTE[0]
        x0, x1 = sx(e[i]), sx(e[i + 1])
        parts.append(f'<rect x="{x0:.1f}" y="{sy(n):.1f}" width="{max(x1 - x0 - 0.5, 0.5):.1f}" '
                     f'height="{sy(0) - sy(n):.1f}" fill="{col}"/>')
    parts.append("</svg>")
    return "".join(parts)


def error_colors(values: np.ndarray, vmax: float) -> np.ndarray:
    """(N, 3) uint8 colours of a blue-green-yellow-red map over ``0..vmax`` (clipped)."""
    t = np.clip(np.asarray(values, dtype=float) / max(vmax, 1e-12), 0.0, 1.0)
    stops = np.array([[0.0, 0.2, 0.9], [0.0, 0.8, 0.4], [1.0, 0.9, 0.0], [0.9, 0.1, 0.1]])
    pos = t * (len(stops) - 1)
    i = np.minimum(pos.astype(int), len(stops) - 2)
    f = (pos - i)[:, None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    return (rgb * 255).round().astype(np.uint8)


def colour_bar(vmax_mm: float, label: str, missing: str | None = None, width: int = 640) -> str:
    """An SVG colour bar of :func:`error_colors` over 0..``vmax_mm`` with ticks, and a grey swatch."""
    x0, bw, y0, bh = 20, width - 300 if missing else width - 40, 8, 14
    stops = "".join(f'<stop offset="{t:.3f}" stop-color="{c}"/>' for t, c in
                    zip(np.linspace(0, 1, 9), hex_colors(error_colors(np.linspace(0, vmax_mm, 9), vmax_mm))))
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="colourbar" width="{width}" height="54" '
             f'font-family="sans-serif" font-size="11"><defs><linearGradient id="cb{int(vmax_mm * 1000)}">{stops}'
             f'</linearGradient></defs><rect x="{x0}" y="{y0}" width="{bw}" height="{bh}" '
             f'fill="url(#cb{int(vmax_mm * 1000)})" stroke="#888"/>']
    for t in _nice_ticks(0.0, vmax_mm, 4):
        if 0 <= t <= vmax_mm:
            x = x0 + bw * t / vmax_mm
            parts.append(f'<line x1="{x:.1f}" y1="{y0 + bh}" x2="{x:.1f}" y2="{y0 + bh + 4}" stroke="#555"/>'
                         f'<text x="{x:.1f}" y="{y0 + bh + 15}" text-anchor="middle">'
                         f'{t:g}{"+" if t == vmax_mm else ""}</text>')
    parts.append(f'<text x="{x0}" y="{y0 + bh + 30}">{html.escape(label)}</text>')
    if missing:
        parts.append(f'<rect x="{x0 + bw + 20}" y="{y0}" width="{bh}" height="{bh}" fill="#bebebe" stroke="#888"/>'
                     f'<text x="{x0 + bw + 40}" y="{y0 + 11}">{html.escape(missing)}</text>')
    return "".join(parts) + "</svg>"


def hex_colors(rgb: np.ndarray) -> list[str]:
    """``#rrggbb`` strings of (N, 3) uint8 colours."""
    return ["#%02x%02x%02x" % tuple(int(v) for v in c) for c in rgb]
