"""Inline SVG for the report: line charts of learning curves and the skill timeline of an episode.

Drawn as SVG text here rather than embedded matplotlib output so the page stays small, scales
with the window, and carries hover titles on every point; every piece of text is escaped. The
skill colours are matplotlib's tab10/tab20, the palette of the PNG figures `explain` writes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

from matplotlib import colormaps
from matplotlib.colors import to_hex

LINE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
               "#17becf", "#7f7f7f", "#bcbd22")
"""Colours of chart lines, in order (matplotlib's tab10, reordered for contrast)."""


def skill_colors(n_skills: int) -> list[str]:
    """One hex colour per skill index, as the explain figures colour skills."""
    cmap = colormaps["tab20"] if n_skills > 10 else colormaps["tab10"]
    return [to_hex(cmap(k % cmap.N)) for k in range(n_skills)]


def text_color(background: str) -> str:
    """Black or white, whichever reads better on the hex colour `background`."""
    r, g, b = (int(background[i : i + 2], 16) / 255 for i in (1, 3, 5))
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 0.55 else "#fff"


@dataclass(frozen=True)
class Series:
    """One line of a chart; `low`/`high` (same length as `x`) draw a shaded band."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    color: str
    low: Sequence[float] | None = None
    high: Sequence[float] | None = None


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] with about `target` intervals (1, 2, 2.5, 5 x 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.floor(lo / step + 1e-9) * step
    ticks = []
    v = start
    while v <= hi + step * 1e-6:
        ticks.append(round(v, 12))
        v += step
    if ticks[-1] < hi - step * 1e-6:
        ticks.append(round(ticks[-1] + step, 12))
    return ticks


def format_number(v: float) -> str:
    """Compact tick label: 1500 -> '1.5k', 2e6 -> '2M', 0.25 -> '0.25'."""
    a = abs(v)
    if a >= 1e6:
        return f"{v / 1e6:.3g}M"
    if a >= 1000:
        return f"{v / 1e3:.3g}k"
    return f"{v:.3g}"


def line_chart(series: Sequence[Series], x_label: str, y_label: str, *,
               y_min: float | None = 0.0, y_max: float | None = None,
               width: int = 520, height: int = 270) -> str:
    """An SVG line chart of `series` (points marked, hover titles with the exact values).

    The y axis starts at `y_min` and reaches at least `y_max` (e.g. the number of subtasks);
    None lets the data decide. An empty `series` draws empty axes.
    """
    left, right, top, bottom = 52, 22, 10, 42
    plot_w, plot_h = width - left - right, height - top - bottom
    xs = [float(v) for s in series for v in s.x]
    ys = [float(v) for s in series for v in (*s.y, *(s.low or ()), *(s.high or ()))]
    ys = [v for v in ys if math.isfinite(v)]
    x_lo, x_hi = (min(xs), max(xs)) if xs else (0.0, 1.0)
    if x_hi <= x_lo:
        x_lo, x_hi = x_lo - 1.0, x_hi + 1.0
    y_lo = min(ys + ([y_min] if y_min is not None else [])) if ys or y_min is not None else 0.0
    y_hi = max(ys + ([y_max] if y_max is not None else [])) if ys or y_max is not None else 1.0
    if y_hi <= y_lo:
        y_hi = y_lo + 1.0
    x_ticks = [t for t in nice_ticks(x_lo, x_hi, 6) if x_lo - 1e-9 <= t <= x_hi + 1e-9]
    y_ticks = nice_ticks(y_lo, y_hi, 5)
    y_lo, y_hi = min(y_lo, y_ticks[0]), max(y_hi, y_ticks[-1])

    def px(v: float) -> float:
        return left + (float(v) - x_lo) / (x_hi - x_lo) * plot_w

    def py(v: float) -> float:
        return top + plot_h - (float(v) - y_lo) / (y_hi - y_lo) * plot_h

    out = [f'<svg class="chart" viewBox="0 0 {width} {height}" style="max-width:{width}px" '
           f'role="img" aria-label="{escape(y_label)} against {escape(x_label)}">']
    for t in y_ticks:
        y = py(t)
        out.append(f'<line class="grid" x1="{left}" x2="{left + plot_w}" y1="{y:.1f}" '
                   f'y2="{y:.1f}"/>')
        out.append(f'<text class="tick" x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">'
                   f"{escape(format_number(t))}</text>")
    for t in x_ticks:
        x = px(t)
        out.append(f'<line class="axis" x1="{x:.1f}" x2="{x:.1f}" y1="{top + plot_h}" '
                   f'y2="{top + plot_h + 4}"/>')
        out.append(f'<text class="tick" x="{x:.1f}" y="{top + plot_h + 17}" '
                   f'text-anchor="middle">{escape(format_number(t))}</text>')
    out.append(f'<line class="axis" x1="{left}" x2="{left + plot_w}" y1="{top + plot_h}" '
               f'y2="{top + plot_h}"/>')
    out.append(f'<line class="axis" x1="{left}" x2="{left}" y1="{top}" y2="{top + plot_h}"/>')
    out.append(f'<text class="label" x="{left + plot_w / 2:.1f}" y="{height - 6}" '
               f'text-anchor="middle">{escape(x_label)}</text>')
    out.append(f'<text class="label" transform="translate(14 {top + plot_h / 2:.1f}) '
               f'rotate(-90)" text-anchor="middle">{escape(y_label)}</text>')
    for s in series:
        pts = [(px(x), py(y)) for x, y in zip(s.x, s.y, strict=True) if math.isfinite(y)]
        color = escape(s.color)
        if s.low is not None and s.high is not None and len(s.x) > 1:
            upper = [f"{px(x):.1f},{py(v):.1f}" for x, v in zip(s.x, s.high, strict=True)]
            lower = [f"{px(x):.1f},{py(v):.1f}" for x, v in zip(s.x, s.low, strict=True)]
            out.append(f'<polygon class="band" fill="{color}" '
                       f'points="{" ".join(upper + lower[::-1])}"/>')
        if len(pts) > 1:
            out.append(f'<polyline class="line" stroke="{color}" points="'
                       + " ".join(f"{x:.1f},{y:.1f}" for x, y in pts) + '"/>')
        for (x, y), xv, yv in zip(pts, s.x, s.y, strict=False):
            out.append(f'<circle class="point" cx="{x:.1f}" cy="{y:.1f}" r="3" fill="{color}">'
                       f"<title>{escape(s.label)}: {escape(y_label)} {float(yv):.3g} at "
                       f"{escape(x_label)} {float(xv):,.0f}</title></circle>")
    out.append("</svg>")
    return "".join(out)


def timeline_svg(skills: Sequence[int], completions: Sequence[tuple[int, str]],
                 skill_names: Sequence[str], descriptions: Sequence[str],
                 width: int = 960) -> str:
    """One coloured cell per high-level step (the skill chosen), completed subtasks marked
    below the step during which they happened; hover a cell for the skill's description."""
    n = len(skills)
    colors = skill_colors(len(skill_names))
    left, strip_top, strip_h = 4, 4, 30
    cell = max(4.0, min(32.0, (width - 2 * left) / max(n, 1)))
    used_w = cell * n
    levels_end: list[float] = []
    marks = []
    for step, name in completions:
        x = left + (step + 0.5) * cell
        label_w = 7.0 * len(str(name)) + 10
        level = next((i for i, end in enumerate(levels_end) if end < x), len(levels_end))
        if level == len(levels_end):
            levels_end.append(0.0)
        levels_end[level] = x + label_w
        marks.append((x, level, str(name), step))
    axis_y = strip_top + strip_h + 14
    height = axis_y + 8 + 16 * max(len(levels_end), 0) + 8
    out = [f'<svg class="timeline" viewBox="0 0 {max(width, used_w + 2 * left):.0f} '
           f'{height}" role="img" aria-label="skill chosen at each high-level step">']
    for i, k in enumerate(skills):
        k = int(k)
        x = left + i * cell
        color = colors[k % len(colors)]
        tip = f"step {i}: {skill_names[k]}" + (f" ({descriptions[k]})" if descriptions[k] else "")
        out.append(f'<g class="step" data-step="{i}" data-skill="{k}"><rect x="{x:.1f}" '
                   f'y="{strip_top}" width="{cell:.1f}" height="{strip_h}" fill="{color}">'
                   f"<title>{escape(tip)}</title></rect>")
        if cell >= 14:
            out.append(f'<text class="cell" x="{x + cell / 2:.1f}" y="{strip_top + 20}" '
                       f'text-anchor="middle" fill="{text_color(color)}">{k}</text>')
        out.append("</g>")
    every = max(1, int(nice_ticks(0, max(n, 1), 8)[1]))
    for i in range(0, n, every):
        x = left + (i + 0.5) * cell
        out.append(f'<text class="tick" x="{x:.1f}" y="{axis_y}" text-anchor="middle">{i}</text>')
    for x, level, name, step in marks:
        y = axis_y + 8 + 16 * level
        out.append(f'<g class="completion"><line x1="{x:.1f}" x2="{x:.1f}" y1="{strip_top}" '
                   f'y2="{y + 4:.1f}"/><circle cx="{x:.1f}" cy="{y + 4:.1f}" r="3"/>'
                   f'<text x="{x + 6:.1f}" y="{y + 8:.1f}">{escape(name)}</text>'
                   f"<title>{escape(name)} completed during step {step}</title></g>")
    out.append("</svg>")
    return "".join(out)
