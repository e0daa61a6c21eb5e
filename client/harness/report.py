"""The harness report: a run dir (``frames.csv``, ``summary.json``, ``images/``) -> ``report.html``.

``write_report(run_dir)`` draws ``charts/*.png`` and writes one ``report.html`` with every
chart and image embedded as a base64 data URI, so the file opens alone (no server, nothing
beside it). ``write_sweep_report(run_dirs, out_dir)`` does the same for runs that differ in
network latency. ``progress()`` is the progress bar of long harness runs (stderr only).
The schema and every chart are described in ``docs/report.md``.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence, Sized
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from client.harness.results import TABLE, Run, load_run, method_order

T = TypeVar("T")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HIGHER_BETTER = ("psnr", "psnr_reflective", "ssim", "ssim_reflective", "coverage")
LOWER_BETTER = ("flip", "failed_share", "flicker")

# --- HTML ------------------------------------------------------------------------------------

CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px}
td.num{text-align:right;font-variant-numeric:tabular-nums}th{background:#f3f3f3}
img.chart{max-width:100%;border:1px solid #ddd}p.explain{max-width:60em;color:#444}
table.frames img{width:100%;min-width:240px;image-rendering:pixelated}
table.frames td{vertical-align:top}.scroll{overflow-x:auto}
.note{color:#a40}td.best{font-weight:bold}.row{display:flex;gap:2em;flex-wrap:wrap}
"""


def data_uri(path: Path) -> str | None:
    """A PNG as a base64 data URI; None when the file is not a readable PNG."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if not data.startswith(PNG_SIGNATURE):
        return None
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}" if math.isfinite(value) else "n/a"


def _kv_table(title: str, items: Mapping[str, Any]) -> str:
    if not items:
        return f"<div><h3>{_esc(title)}</h3><p class='note'>not in summary.json</p></div>"
    rows = "".join(
        f"<tr><th>{_esc(k)}</th><td>{_esc(json.dumps(v) if not isinstance(v, str) else v)}</td>"
        "</tr>"
        for k, v in items.items()
    )
    return f"<div><h3>{_esc(title)}</h3><table>{rows}</table></div>"


def _best(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """The best value of each accuracy column (higher or lower); no best for costs/steps."""
    best = {}
    for key, pick in (*((k, max) for k in HIGHER_BETTER), *((k, min) for k in LOWER_BETTER)):
        values = [v for r in rows if math.isfinite(v := r.get(key, math.nan))]
        if values:
            best[key] = pick(values)
    return best


def _cells(stats: Mapping[str, float], best: Mapping[str, float]) -> str:
    """One table row's number cells: text rounded, exact value in data-value, best in bold."""
    cells = []
    for key, _, decimals in TABLE:
        value = stats.get(key, math.nan)
        cls = "num best" if key in best and value == best[key] else "num"
        cells.append(
            f"<td class='{cls}' data-key='{key}' data-value='{value!r}'>"
            f"{_fmt(value, decimals)}</td>"
        )
    return "".join(cells)


def summary_table(run: Run) -> str:
    """The summary numbers, one row per method; each cell's exact value is in data-value."""
    head = "".join(f"<th>{_esc(h)}</th>" for _, h, _ in TABLE)
    best = _best([run.stats[m] for m in run.methods])
    rows = []
    for m in run.methods:
        cells = _cells(run.stats[m], best)
        mark = " *" if m in run.computed else ""
        rows.append(f"<tr><th data-method='{_esc(m)}'>{_esc(m)}{mark}</th>{cells}</tr>")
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
        f"<img class='chart' alt='{_esc(title)}' src='{uri}'>"
        if uri
        else f"<p class='note'>Not drawn: {_esc(why_not)}.</p>"
    )
    return f"<h3>{_esc(title)}</h3>{body}<p class='explain'>{_esc(explain)}</p>"


def images_section(run: Run) -> str:
    if not run.images:
        return "<p class='note'>No kept frames (images/ is missing or empty).</p>"
    parts = [
        "<p class='explain'>The ground-truth raytrace at the displayed camera, then what each "
        "method displayed for that frame; under each, its error heat map (brighter = larger "
        "error). Compare reflections, object edges and disoccluded areas.</p>"
    ]
    for frame, named in sorted(run.images.items()):
        shown = [m for m in method_order(list(named)) if m != "truth" and m in run.methods]
        columns = ["truth", *shown]
        head = "".join(f"<th>{_esc(c)}</th>" for c in columns)

        def cell(name: str, alt: str, named: dict[str, Path] = named) -> str:
            uri = data_uri(named[name]) if name in named else None
            return f"<td><img alt='{_esc(alt)}' src='{uri}'></td>" if uri else "<td></td>"

        pictures = "".join(cell(c, c) for c in columns)
        errors = "".join(cell(f"error_{c}", f"error {c}") for c in columns)
        parts.append(
            f"<h3>Frame {frame}</h3><div class='scroll'><table class='frames'><tr>{head}</tr>"
            f"<tr>{pictures}</tr><tr>{errors}</tr></table></div>"
        )
    return "".join(parts)


def _page(title: str, body: Sequence[str]) -> str:
    return (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_esc(title)}"
        f"</title><style>{CSS}</style></head><body><h1>{_esc(title)}</h1>{''.join(body)}"
        "</body></html>\n"
    )


EXPLAIN = {
    "accuracy_over_time": "Each line is one method's PSNR on every displayed frame (top: whole "
    "image, middle: reflective pixels only); higher is closer to the ground-truth raytrace. The "
    "bottom panel is the age of the shown frame: accuracy dips that line up with a rising frame "
    "age come from the network, not from the warp.",
    "speed_accuracy": "Each point is one method: further right costs the client more time per "
    "frame, higher is more accurate, so up and to the left is best. The dashed line joins the "
    "full@N search-step settings; where it flattens, more steps cost time but buy no accuracy.",
    "coverage_vs_steps": "Coverage is the share of pixels the warp filled; failed share is the "
    "share whose reflection search found nothing. The thesis found that more steps resolve "
    "more, then plateau: coverage rises and failed share falls until the curve levels off.",
    "flicker": "Mean frame-to-frame change of the error: a lower bar is a steadier picture. "
    "Smoothing (thesis, aware) should lower it where failed searches make reflections "
    "flicker, as on the rough scene.",
}


REPORT_CHARTS = ("accuracy_over_time", "speed_accuracy", "coverage_vs_steps", "flicker")
SWEEP_CHARTS = ("accuracy_vs_latency", "frame_age_vs_latency")


def _clear(chart_dir: Path, names: Sequence[str]) -> None:
    """Remove an earlier report's charts, so charts/ holds only those of this report."""
    for name in names:
        (chart_dir / f"{name}.png").unlink(missing_ok=True)


def write_report(out_dir: Path) -> Path:
    """Charts into ``out_dir/charts/`` and ``out_dir/report.html``; returns the HTML path."""
    from client.harness import charts

    run = load_run(out_dir)
    chart_dir = run.path / "charts"
    _clear(chart_dir, REPORT_CHARTS)
    s = run.summary
    n_frames = max((int(np.isfinite(c["frame"]).sum()) for c in run.frames.values()), default=0)
    title = f"rwarp harness report: {s.get('scene', '?')} / {s.get('path', '?')}"
    body = [
        f"<p>Run dir <code>{_esc(run.path.name)}</code>: {len(run.methods)} methods "
        f"({_esc(', '.join(run.methods))}), {n_frames} displayed frames.</p>",
        "<h2>Run settings and network</h2>",
        "<div class='row'>",
        *(_kv_table(key, s.get(key, {})) for key in ("settings", "network", "server")),
        "</div>",
        "<h2>Summary per method</h2>",
        summary_table(run),
        "<h2>Charts</h2>",
        chart_section(
            "Accuracy over time",
            charts.accuracy_over_time(
                run.frames, run.methods, chart_dir / "accuracy_over_time.png"
            ),
            EXPLAIN["accuracy_over_time"],
            "frames.csv has no frames",
        ),
        chart_section(
            "Speed against accuracy",
            charts.speed_accuracy(run.stats, run.methods, chart_dir / "speed_accuracy.png"),
            EXPLAIN["speed_accuracy"],
            "no method has a warp time",
        ),
        chart_section(
            "Coverage and failed searches against search steps",
            charts.coverage_vs_steps(run.stats, run.methods, chart_dir / "coverage_vs_steps.png"),
            EXPLAIN["coverage_vs_steps"],
            "the run has no full@N methods (harness --steps)",
        ),
        chart_section(
            f"Flicker per method ({s.get('scene', '?')})",
            charts.flicker_per_method(run.stats, run.methods, chart_dir / "flicker.png"),
            EXPLAIN["flicker"],
            "no methods",
        ),
        "<h2>Side by side</h2>",
        images_section(run),
    ]
    path = run.path / "report.html"
    path.write_text(_page(title, body), encoding="utf-8")
    return path


def _run_link(run_dir: Path, out_dir: Path) -> str:
    """The run's name, linked (relative to the sweep report) to its report where it has one."""
    name = f"<code>{_esc(run_dir.name)}</code>"
    report = run_dir / "report.html"
    if not report.is_file():
        return name
    href = Path(os.path.relpath(report.resolve(), out_dir.resolve())).as_posix()
    return f"<a href='{_esc(href)}'>{name}</a>"


def write_sweep_report(run_dirs: list[Path], out_dir: Path) -> Path:
    """Runs that differ in latency -> ``out_dir/charts/`` and ``out_dir/report.html``."""
    from client.harness import charts

    if not run_dirs:
        raise ValueError("write_sweep_report: no run dirs given")
    seen: set[Path] = set()
    for run_dir in map(Path, run_dirs):
        if run_dir.resolve() in seen:
            raise ValueError(f"{run_dir}: given twice (each run dir once)")
        seen.add(run_dir.resolve())
    runs = [load_run(d) for d in run_dirs]
    latencies = []
    for run in runs:
        value = run.summary.get("network", {}).get("latency_ms")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{run.path / 'summary.json'}: network.latency_ms must be a number")
        latencies.append(float(value))
    order = sorted(range(len(runs)), key=lambda i: latencies[i])
    runs, latencies = [runs[i] for i in order], [latencies[i] for i in order]
    methods = method_order([m for r in runs for m in r.methods])
    stats = [r.stats for r in runs]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _clear(out_dir / "charts", SWEEP_CHARTS)
    keys = ("latency_ms", "jitter_ms", "bandwidth_mbps", "loss")
    runs_rows = "".join(
        f"<tr><td>{_run_link(r.path, out_dir)}</td>"
        + "".join(f"<td class='num'>{_esc(r.summary['network'].get(k, 'n/a'))}</td>" for k in keys)
        + f"<td>{_esc(r.summary.get('scene', '?'))} / {_esc(r.summary.get('path', '?'))}</td></tr>"
        for r in runs
    )
    head = "".join(f"<th>{k}</th>" for k in keys)
    sweep_rows = "".join(
        f"<tr><td class='num' data-latency='{x!r}'>{x:g}</td><th>{_esc(m)}</th>"
        + _cells(s[m], _best([s[n] for n in s]))
        + "</tr>"
        for x, s in zip(latencies, stats, strict=True)
        for m in methods
        if m in s
    )
    body = [
        f"<h2>Runs</h2><table id='runs'><tr><th>run</th>{head}<th>scene / path</th></tr>"
        f"{runs_rows}</table>",
        "<h2>Charts</h2>",
        chart_section(
            "Accuracy against latency",
            charts.accuracy_vs_latency(
                latencies, stats, methods, out_dir / "charts" / "accuracy_vs_latency.png"
            ),
            "Each line is one method across runs that differ in network latency. A method that "
            "hides latency stays flat as latency grows; stale falls fastest, since what it "
            "shows is as old as the round trip.",
            "no method has a PSNR",
        ),
        chart_section(
            "Frame age against latency",
            charts.frame_age_vs_latency(
                latencies, stats, methods, out_dir / "charts" / "frame_age_vs_latency.png"
            ),
            "Left: median frame age per method (frames.csv frame_age_ms, the age of the "
            "camera the shown reference was rendered for) against latency. Right: median "
            "apparent age (apparent_age_ms), how old the image the user sees looks: the age "
            "of the past display frame whose ground truth it matches best. Warping keeps it "
            "near 0 while the reference ages; the dotted line is the network round trip "
            "(twice the one-way latency) for comparison.",
            "no method has a frame age",
        ),
        "<h2>Numbers per latency and method</h2>",
        f"<table id='sweep'><tr><th>latency ms</th><th>method</th>"
        f"{''.join(f'<th>{_esc(h)}</th>' for _, h, _ in TABLE)}</tr>{sweep_rows}</table>",
    ]
    path = out_dir / "report.html"
    path.write_text(_page("rwarp harness sweep: accuracy against latency", body), "utf-8")
    return path


# --- progress --------------------------------------------------------------------------------


def progress(
    iterable: Iterable[T], total: int | None = None, label: str = "", *, force: bool = False
) -> Iterator[T]:
    """Yield from ``iterable``, reporting progress on stderr (never stdout).

    A tqdm bar when tqdm is installed and stderr is a terminal (or ``force``), else a plain
    line about every 10 % (with no known total: at 1, 2, 5, 10, 20, 50, ... items) and at the end.
    """
    if total is None and isinstance(iterable, Sized):
        total = len(iterable)
    stream = sys.stderr
    if force or getattr(stream, "isatty", lambda: False)():
        try:
            from tqdm import tqdm
        except ImportError:
            pass
        else:
            bar = tqdm(iterable, total=total, desc=label or None, file=stream)
            try:
                yield from bar
            finally:
                bar.close()
            return
    name = f"{label}: " if label else ""
    start, count = time.monotonic(), 0
    next_at = math.ceil(total / 10) if total else 1
    for item in iterable:
        yield item
        count += 1
        if count >= next_at and (total is None or count < total):
            shown = f"{count}/{total} ({100 * count // total}%)" if total else f"{count}"
            print(f"{name}{shown} {time.monotonic() - start:.1f} s", file=stream, flush=True)
            if total:
                next_at = math.ceil(((count * 10 // total) + 1) * total / 10)
            else:
                next_at = next(n for n in _steps125() if n > count)
    print(f"{name}done, {count} in {time.monotonic() - start:.1f} s", file=stream, flush=True)


def _steps125() -> Iterator[int]:
    scale = 1
    while True:
        yield from (scale, 2 * scale, 5 * scale)
        scale *= 10


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m client.harness.report RUN_DIR`` or ``... --sweep OUT_DIR RUN_DIR...``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m client.harness.report")
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--sweep", type=Path, help="write a sweep report of the runs here")
    args = parser.parse_args(argv)
    try:
        if args.sweep is not None:
            print(write_sweep_report(args.run_dirs, args.sweep))
        else:
            for run_dir in args.run_dirs:
                print(write_report(run_dir))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. --sweep names an existing file
        where = f" {e.filename}" if e.filename else ""
        print(f"error:{where}: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
