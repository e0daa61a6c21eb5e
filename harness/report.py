"""The harness report: a run dir (``frames.csv``, ``summary.json``, ``images/``) -> ``report.html``.

``write_report(run_dir)`` draws ``charts/*.png`` and writes one ``report.html`` with every
chart and image embedded as a base64 data URI, so the file opens alone (no server, nothing
beside it). ``write_sweep_report(run_dirs, out_dir)`` does the same for runs that differ in
network latency. ``progress()`` is the progress bar of long harness runs (stderr only).
The tables, sections and page are built by ``report_html``, the charts by ``charts``. The
schema and every chart are described in ``docs/report.md``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

from rwarp.harness.report_html import (
    best_values,
    chart_section,
    esc,
    images_section,
    kv_table,
    number_cells,
    page,
    shown_value,
    summary_table,
)
from rwarp.harness.results import load_run, method_order, shown_columns

T = TypeVar("T")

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
SWEEP_CHARTS = ("accuracy_vs_latency", "frame_age_vs_latency", "speed_accuracy")


def _clear(chart_dir: Path, names: Sequence[str]) -> None:
    """Remove an earlier report's charts, so charts/ holds only those of this report."""
    for name in names:
        (chart_dir / f"{name}.png").unlink(missing_ok=True)


def write_report(out_dir: Path) -> Path:
    """Charts into ``out_dir/charts/`` and ``out_dir/report.html``; returns the HTML path."""
    from rwarp.harness import charts

    run = load_run(out_dir)
    chart_dir = run.path / "charts"
    _clear(chart_dir, REPORT_CHARTS)
    s = run.summary
    n_frames = max((int(np.isfinite(c["frame"]).sum()) for c in run.frames.values()), default=0)
    title = f"rwarp harness report: {s.get('scene', '?')} / {s.get('path', '?')}"
    body = [
        f"<p>Run dir <code>{esc(run.path.name)}</code>: {len(run.methods)} methods "
        f"({esc(', '.join(run.methods))}), {n_frames} displayed frames.</p>",
        "<h2>Run settings and network</h2>",
        "<div class='row'>",
        *(kv_table(key, s.get(key, {})) for key in ("settings", "network", "server")),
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
    path.write_text(page(title, body), encoding="utf-8")
    return path


def _run_link(run_dir: Path, out_dir: Path) -> str:
    """The run's name, linked (relative to the sweep report) to its report where it has one."""
    name = f"<code>{esc(run_dir.name)}</code>"
    report = run_dir / "report.html"
    if not report.is_file():
        return name
    href = Path(os.path.relpath(report.resolve(), out_dir.resolve())).as_posix()
    return f"<a href='{esc(href)}'>{name}</a>"


def write_sweep_report(run_dirs: list[Path], out_dir: Path) -> Path:
    """Runs that differ in latency -> ``out_dir/charts/`` and ``out_dir/report.html``."""
    from rwarp.harness import charts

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
    # One speed-accuracy point per (method, latency): the sweep's configurations.
    points = {
        f"{m}, {x:g} ms": (m, f"{x:g} ms", s[m])
        for m in methods
        for x, s in zip(latencies, stats, strict=True)
        if m in s
    }
    keys = ("latency_ms", "jitter_ms", "bandwidth_mbps", "loss")
    runs_rows = "".join(
        f"<tr><td>{_run_link(r.path, out_dir)}</td>"
        + "".join(
            f"<td class='num'>{esc(shown_value(k, r.summary['network'].get(k)))}</td>" for k in keys
        )
        + f"<td>{esc(r.summary.get('scene', '?'))} / {esc(r.summary.get('path', '?'))}</td></tr>"
        for r in runs
    )
    head = "".join(f"<th>{k}</th>" for k in keys)
    columns = shown_columns([s[m] for s in stats for m in s])
    sweep_rows = "".join(
        f"<tr><td class='num' data-latency='{x!r}'>{x:g}</td><th>{esc(m)}</th>"
        + number_cells(s[m], best_values([s[n] for n in s]), columns)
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
        chart_section(
            "Speed against accuracy",
            charts.speed_accuracy(
                {name: point for name, (_, _, point) in points.items()},
                list(points),
                out_dir / "charts" / "speed_accuracy.png",
                method_of={name: m for name, (m, _, _) in points.items()},
                label_of={name: label for name, (_, label, _) in points.items()},
            ),
            "Each point is one method (its colour, in the legend) at one latency (its label): "
            "further right costs the client more time per frame, higher is more accurate, so "
            "up and to the left is best. A method's points drift down as latency grows; warp "
            "time hardly changes with latency.",
            "no method has a warp time",
        ),
        "<h2>Numbers per latency and method</h2>",
        f"<table id='sweep'><tr><th>latency ms</th><th>method</th>"
        f"{''.join(f'<th>{esc(h)}</th>' for _, h, _ in columns)}</tr>{sweep_rows}</table>",
    ]
    path = out_dir / "report.html"
    path.write_text(page("rwarp harness sweep: accuracy against latency", body), "utf-8")
    return path


# --- progress --------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rwarp.harness.report RUN_DIR`` or ``... --sweep OUT_DIR RUN_DIR...``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m rwarp.harness.report")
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
