"""Page assembly: one self-contained HTML file per report, and the pieces every page shares.

A page inlines its stylesheet, its script and every figure (SVG), and names no font, image or
script outside itself, so it opens from disk on a machine with no network. Every piece of text
that comes from a run (names, descriptions, paths) is escaped here or in the section builders.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from html import escape
from importlib import resources
from pathlib import Path
from typing import Any

import skilltree
from skilltree.report.svg import Series


def asset(name: str) -> str:
    """The text of one of the package's page assets (``report.css``, ``report.js``)."""
    return resources.files("skilltree.report").joinpath("assets", name).read_text("utf-8")


def page(title: str, header: str, blocks: Sequence[tuple[str, str, str]]) -> str:
    """A whole HTML document: `header` (trusted HTML) and `blocks` of (id, heading, body HTML),
    with a table of contents linking to each block."""
    toc = "".join(f'<a href="#{escape(i)}">{escape(h)}</a>' for i, h, _ in blocks)
    body = "".join(f'<section class="card" id="{escape(i)}"><h2>{escape(h)}</h2>{b}</section>'
                   for i, h, b in blocks)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(title)}</title><style>{asset('report.css')}</style></head><body>"
        f'<header class="page"><div class="wrap">{header}<nav class="toc">{toc}</nav></div>'
        f'</header><main class="wrap">{body}</main>'
        f'<footer class="wrap">Written by skilltree {escape(skilltree.__version__)}; '
        "this page is self-contained and needs no network.</footer>"
        f"<script>{asset('report.js')}</script></body></html>\n"
    )


def acs_value(row: Mapping[str, Any]) -> float:
    """A row's mean ACS for comparisons; -inf for a row that could not be evaluated."""
    return float("-inf") if row.get("acs_mean") is None else float(row["acs_mean"])


def fmt_acs(mean: float, std: float) -> str:
    """ACS as results.md prints it: 'mean ± std' to 2 decimals."""
    return f"{mean:.2f} ± {std:.2f}"


def acs_cell(row: Mapping[str, Any], scale: float) -> str:
    """A table cell with a row's ACS, a meter filled to acs_mean / scale, and the exact values as
    data attributes; 'n/a (why)' for a row that could not be evaluated."""
    if row.get("acs_mean") is None:
        why = str(row.get("unavailable") or "not evaluated")
        return f'<td class="acs empty"><span class="v">n/a ({escape(why)})</span></td>'
    mean, std = float(row["acs_mean"]), float(row["acs_std"])
    width = 0.0 if scale <= 0 or not math.isfinite(mean) else max(0.0, min(1.0, mean / scale))
    return (f'<td class="acs" data-acs-mean="{mean!r}" data-acs-std="{std!r}">'
            f'<span class="v">{escape(fmt_acs(mean, std))}</span><span class="meter">'
            f'<span style="width:{100 * width:.1f}%"></span></span></td>')


def shade(value: float, rgb: tuple[int, int, int] = (37, 99, 235)) -> str:
    """Inline style for a cell whose background deepens with `value` in [0, 1]."""
    v = max(0.0, min(1.0, float(value))) if math.isfinite(value) else 0.0
    if v == 0.0:
        return ""
    color = "#fff" if v > 0.6 else "inherit"
    alpha = 0.08 + 0.8 * v
    return f'style="background:rgba({rgb[0]},{rgb[1]},{rgb[2]},{alpha:.2f});color:{color}"'


def legend(series: Iterable[Series]) -> str:
    """An HTML legend for chart lines."""
    items = "".join(f'<li><span class="key" style="background:{escape(s.color)}"></span>'
                    f"{escape(s.label)}</li>" for s in series)
    return f'<ul class="legend">{items}</ul>'


def missing(lines: Iterable[str]) -> str:
    """A note listing what is not available yet (empty string when nothing is missing)."""
    lines = list(lines)
    if not lines:
        return ""
    return '<div class="missing">' + "<br>".join(escape(x) for x in lines) + "</div>"


def relative_link(target: Path, page_path: Path) -> str:
    """`target` as a link from a page written at `page_path` (relative, POSIX separators)."""
    rel = os.path.relpath(Path(target).resolve(), Path(page_path).resolve().parent)
    return Path(rel).as_posix()
