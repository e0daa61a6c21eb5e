"""The HTML pieces of the harness reports: escaping, numbers, tables, chart and image sections.

Shared by ``report.write_report`` (one run) and ``report.write_sweep_report`` (a latency
sweep). Values are shown as a reader needs them: NaN and null as ``n/a``, a missing bandwidth
cap as ``unlimited`` (``docs/report.md``); each number cell keeps its exact value in
``data-value``.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from rwarp.common.json_files import tidy
from rwarp.harness.error_maps import PNG_SIGNATURE, SCALE_LABEL, with_scale
from rwarp.harness.outputs import ERROR_FULL_SCALE
from rwarp.harness.results import TABLE, Run, method_order, shown_columns

Column = tuple[str, str, int]

HIGHER_BETTER = (
    "psnr", "psnr_reflective", "ssim", "ssim_reflective", "psnr_refractive", "ssim_refractive",
    "coverage",
)  # fmt: skip
LOWER_BETTER = ("flip", "failed_share", "flicker")
# What a null (None) in summary.json's settings, network or server means, where not "n/a".
NULL_MEANS = {"bandwidth_mbps": "unlimited"}

CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px}
td.num{text-align:right;font-variant-numeric:tabular-nums}th{background:#f3f3f3}
img.chart{max-width:100%;border:1px solid #ddd}p.explain{max-width:60em;color:#444}
.frames{display:flex;flex-wrap:wrap;gap:10px;margin:.5em 0 1.5em}
.frames figure{margin:0;width:320px;max-width:100%}.frames figcaption{font-weight:bold}
.frames img{display:block;width:100%;image-rendering:pixelated;margin-top:4px}
.note{color:#a40}td.best{font-weight:bold}.row{display:flex;gap:2em;flex-wrap:wrap}
"""


def data_uri(path: Path) -> str | None:
    """A PNG as a base64 data URI; None when the file is not a readable PNG."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    return png_uri(data)


def png_uri(data: bytes | None) -> str | None:
    """PNG bytes as a base64 data URI; None for anything else."""
    if data is None or not data.startswith(PNG_SIGNATURE):
        return None
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def fmt(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}" if math.isfinite(value) else "n/a"


def shown_value(key: str, value: object) -> str:
    """A settings, network or server value as a reader needs it: a null (or NaN) as what it
    means (``NULL_MEANS``, else "n/a"), a string as it is, anything else as JSON."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return NULL_MEANS.get(key, "n/a")
    return value if isinstance(value, str) else json.dumps(tidy(value))


def kv_table(title: str, items: Mapping[str, object]) -> str:
    if not items:
        return f"<div><h3>{esc(title)}</h3><p class='note'>not in summary.json</p></div>"
    rows = "".join(
        f"<tr><th>{esc(k)}</th><td>{esc(shown_value(k, v))}</td></tr>" for k, v in items.items()
    )
    return f"<div><h3>{esc(title)}</h3><table id='{esc(title)}'>{rows}</table></div>"


def best_values(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """The best value of each accuracy column (higher or lower); no best for costs/steps."""
    best = {}
    for key, pick in (*((k, max) for k in HIGHER_BETTER), *((k, min) for k in LOWER_BETTER)):
        values = [v for r in rows if math.isfinite(v := r.get(key, math.nan))]
        if values:
            best[key] = pick(values)
    return best


def number_cells(
    stats: Mapping[str, float], best: Mapping[str, float], columns: Sequence[Column] = TABLE
) -> str:
    """One table row's number cells: text rounded, exact value in data-value, best in bold."""
    cells = []
    for key, _, decimals in columns:
        value = stats.get(key, math.nan)
        cls = "num best" if key in best and value == best[key] else "num"
        cells.append(
            f"<td class='{cls}' data-key='{key}' data-value='{value!r}'>{fmt(value, decimals)}</td>"
        )
    return "".join(cells)


def summary_table(run: Run) -> str:
    """The summary numbers, one row per method; each cell's exact value is in data-value."""
    columns = shown_columns([run.stats[m] for m in run.methods])
    head = "".join(f"<th>{esc(h)}</th>" for _, h, _ in columns)
    best = best_values([run.stats[m] for m in run.methods])
    rows = []
    for m in run.methods:
        cells = number_cells(run.stats[m], best, columns)
        mark = " *" if m in run.computed else ""
        rows.append(f"<tr><th data-method='{esc(m)}'>{esc(m)}{mark}</th>{cells}</tr>")
    note = (
        "<p class='note'>* not in summary.json: computed here from frames.csv.</p>"
        if run.computed
        else ""
    )
    return (
        f"<table id='summary'><tr><th>method</th>{head}</tr>{''.join(rows)}</table>{note}"
        "<p class='explain'>Means over the displayed frames (warp ms and frame age: medians), "
        "as in summary.json. PSNR/SSIM: higher is better; FLIP and flicker: lower is better; "
        "coverage: share of pixels the warp filled; failed share: share of pixels whose "
        "reflection search failed. n/a: undefined for that method (e.g. no search). Bold: the "
        "best value of an accuracy column.</p>"
    )


def chart_section(title: str, png: Path | None, explain: str, why_not: str) -> str:
    uri = data_uri(png) if png is not None else None
    body = (
        f"<img class='chart' alt='{esc(title)}' src='{uri}'>"
        if uri
        else f"<p class='note'>Not drawn: {esc(why_not)}.</p>"
    )
    return f"<h3>{esc(title)}</h3>{body}<p class='explain'>{esc(explain)}</p>"


def images_section(run: Run) -> str:
    if not run.images:
        return "<p class='note'>No kept frames (images/ is missing or empty).</p>"
    parts = [
        "<p class='explain'>The ground-truth raytrace at the displayed camera, then what each "
        "method displayed for that frame; under each, its error heat map (brighter = larger "
        f"error) with its colour bar: the {SCALE_LABEL}, black for none, white at "
        f"{ERROR_FULL_SCALE:g} and above. Compare reflections, object edges and disoccluded "
        "areas.</p>"
    ]
    for frame, named in sorted(run.images.items()):
        shown = [m for m in method_order(list(named)) if m != "truth" and m in run.methods]
        figures = []
        for column in ["truth", *shown]:
            picture = data_uri(named[column]) if column in named else None
            error = named.get(f"error_{column}")
            error_picture = png_uri(with_scale(error)) if error is not None else None
            images = "".join(
                f"<img alt='{esc(alt)}' src='{uri}'>"
                for alt, uri in ((column, picture), (f"error {column}", error_picture))
                if uri
            )
            figures.append(f"<figure><figcaption>{esc(column)}</figcaption>{images}</figure>")
        # Figures that wrap onto new rows: as many methods as there are, none cut off.
        parts.append(f"<h3>Frame {frame}</h3><div class='frames'>{''.join(figures)}</div>")
    return "".join(parts)


def page(title: str, body: Sequence[str]) -> str:
    return (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}"
        f"</title><style>{CSS}</style></head><body><h1>{esc(title)}</h1>{''.join(body)}"
        "</body></html>\n"
    )
