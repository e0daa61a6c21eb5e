"""The report's charts: matplotlib figures on the Agg canvas saved as PNG, without pyplot.

Each is a ``Figure`` with a ``FigureCanvasAgg`` of its own, so nothing global is touched (no
backend switch, no figure registry to leak into). Each chart function takes plain numbers
(``Stats``: method -> statistic -> value, NaN where undefined) and the method order, and
returns the PNG it wrote, or ``None`` where the run has nothing to draw (no ``full@N``
methods, say). matplotlib is imported on the first chart, so reading a run
(``rwarp.harness.results``) stays cheap.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rwarp.harness.labels import freeze_layout, place_labels
from rwarp.harness.results import FloatArray, steps_of

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

Stats = Mapping[str, Mapping[str, float]]
FrameColumns = Mapping[str, Mapping[str, FloatArray]]
Color = tuple[float, float, float, float]
_DPI = 110
_DOT_AREA = 36.0  # scatter marker area of the speed-accuracy dots, points^2


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _colors(methods: Sequence[str]) -> dict[str, Color]:
    """One colour per method, the same in every chart of a report."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(methods) <= 10 else "tab20"]
    return {m: cmap(i % cmap.N) for i, m in enumerate(methods)}


def _figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")  # measured as saved
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=_DPI)
    fig.clear()
    return path


def _legend(ax: Axes, ncols: int = 1) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small", loc="best", ncols=ncols)


def _value_label(ax: Axes, text: str, x: float, y: float) -> None:
    ax.annotate(text, (x, y), textcoords="offset points", xytext=(0, 4), ha="center", fontsize=7)


def accuracy_over_time(frames: FrameColumns, methods: Sequence[str], path: Path) -> Path | None:
    """PSNR, reflective-pixel PSNR (refractive-pixel PSNR too in a scene with glass) and frame
    age of every displayed frame, per method."""
    drawn = [m for m in methods if m in frames and frames[m]["time_s"].size]
    if not drawn:
        return None
    colors = _colors(methods)
    panels = [("psnr", "PSNR (dB)"), ("psnr_reflective", "PSNR reflective (dB)")]
    if any(np.isfinite(frames[m].get("psnr_refractive", np.array([np.nan]))).any() for m in drawn):
        panels.append(("psnr_refractive", "PSNR refractive (dB)"))
    fig = _figure(10.0, 8.0 if len(panels) == 2 else 10.5)
    axes = fig.subplots(len(panels) + 1, 1, sharex=True)
    for ax, (column, label) in zip(axes[:-1], panels, strict=True):
        for m in drawn:
            ax.plot(frames[m]["time_s"], frames[m][column], color=colors[m], lw=1.2, label=m)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ages = [frames[m]["frame_age_ms"] for m in drawn]
    if all(np.array_equal(a, ages[0], equal_nan=True) for a in ages):  # one shown reference
        axes[-1].plot(frames[drawn[0]]["time_s"], ages[0], color="k", lw=1.0)
    else:
        for m, age in zip(drawn, ages, strict=True):
            axes[-1].plot(frames[m]["time_s"], age, color=colors[m], lw=1.0)
    axes[-1].set_ylabel("frame age (ms)")
    axes[-1].set_xlabel("time (s)")
    axes[-1].grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize="small")
    fig.suptitle("Accuracy over time")
    return _save(fig, path)


def speed_accuracy_figure(
    stats: Stats,
    methods: Sequence[str],
    method_of: Mapping[str, str] | None = None,
    label_of: Mapping[str, str] | None = None,
) -> Figure | None:
    """The speed-accuracy chart (see ``speed_accuracy``); each dot and its label carry the
    point's name as their ``gid``."""
    points = [m for m in methods if m in stats and math.isfinite(stats[m].get("warp_ms", math.nan))]
    if not points:
        return None
    method, label = dict(method_of or {}).get, dict(label_of or {}).get
    palette = list(dict.fromkeys(method(m, m) for m in methods))
    colors = _colors(palette)  # indexed as in the other charts of the report
    fig = _figure(10.0, 4.5)
    axes = fig.subplots(1, 2)
    panels = []
    for ax, column, name in zip(
        axes, ("psnr", "psnr_reflective"), ("PSNR (dB)", "PSNR reflective (dB)"), strict=True
    ):
        steps = sorted((s, m) for m in points if (s := steps_of(method(m, m))) is not None)
        curve = [(stats[m]["warp_ms"], stats[m].get(column, math.nan)) for _, m in steps]
        curve = [(x, y) for x, y in curve if _finite(x, y)]
        if len(curve) > 1 and len(steps) == len({s for s, _ in steps}):  # not across sweep runs
            xs, ys = zip(*curve, strict=True)
            ax.plot(xs, ys, color="0.6", lw=1, ls="--", zorder=1, label="full@N (by steps)")
        labelled = []
        for m in points:
            x, y = stats[m]["warp_ms"], stats[m].get(column, math.nan)
            if _finite(x, y):
                ax.scatter([x], [y], color=colors[method(m, m)], s=_DOT_AREA, zorder=2,
                           alpha=0.8, ec="k", lw=0.5, gid=m)  # fmt: skip
                labelled.append((m, label(m, m), x, y))
        ax.margins(0.15)  # room for the labels of the outermost points
        ax.set_xlabel("client warp time per frame (ms, median)")
        ax.set_ylabel(f"mean {name}")
        ax.grid(alpha=0.3)
        panels.append((ax, labelled))
    _speed_legend(fig, axes, palette if method_of else [], colors)
    fig.suptitle("Speed against accuracy")
    freeze_layout(fig)
    dot_px = math.sqrt(_DOT_AREA) / 2 * fig.dpi / 72 + 1.0  # marker radius and its edge
    for ax, labelled in panels:
        place_labels(ax, labelled, dot_px)
    return fig


def _speed_legend(
    fig: Figure, axes: Sequence[Axes], methods: Sequence[str], colors: Mapping[str, Color]
) -> None:
    """Under the panels (no label has to dodge it): the steps line, and the colour of each
    method where the labels do not name it (the sweep's)."""
    from matplotlib.lines import Line2D

    handles, names = max((ax.get_legend_handles_labels() for ax in axes), key=lambda h: len(h[0]))
    for m in methods:
        handles.append(Line2D([], [], ls="", marker="o", color=colors[m], mec="k", mew=0.5))
        names.append(m)
    if handles:
        fig.legend(handles, names, loc="outside lower center", fontsize="small",
                   ncols=min(len(handles), 6))  # fmt: skip


def speed_accuracy(
    stats: Stats,
    methods: Sequence[str],
    path: Path,
    method_of: Mapping[str, str] | None = None,
    label_of: Mapping[str, str] | None = None,
) -> Path | None:
    """Mean PSNR (whole image, reflective pixels) against the client's warp ms per frame.

    One labelled dot per name in ``methods``. For points that are not named by their method
    (the sweep report's "full, 50 ms"), ``method_of`` maps a name to its method (its colour,
    shown in the legend, and for ``full@N`` its place on the dashed steps line) and
    ``label_of`` to the text of its label ("50 ms").
    """
    fig = speed_accuracy_figure(stats, methods, method_of, label_of)
    return None if fig is None else _save(fig, path)


def coverage_vs_steps(stats: Stats, methods: Sequence[str], path: Path) -> Path | None:
    """Coverage and failed-search share of the ``full@N`` methods against N (own y scales)."""
    steps = sorted((s, m) for m in methods if m in stats and (s := steps_of(m)) is not None)
    if not steps:
        return None
    fig = _figure(10.0, 4.2)
    xs = [float(s) for s, _ in steps]
    panels = (("coverage", "coverage (share filled)", "o", "C0"),
              ("failed_share", "failed-search share", "s", "C1"))  # fmt: skip
    for ax, (column, label, marker, color) in zip(fig.subplots(1, 2), panels, strict=True):
        ys = [stats[m].get(column, math.nan) for _, m in steps]
        ax.plot(xs, ys, marker=marker, color=color)
        for x, y in zip(xs, ys, strict=True):
            if math.isfinite(y):
                _value_label(ax, f"{y:.4g}", x, y)
        if len(xs) > 1 and xs[0] > 0 and xs[-1] / xs[0] >= 10:
            ax.set_xscale("log")
        ax.set_xticks(xs, [str(int(x)) for x in xs])
        ax.margins(y=0.15)
        ax.set_xlabel("search steps (full@N)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle("Coverage and failed searches against search steps")
    return _save(fig, path)


def flicker_per_method(stats: Stats, methods: Sequence[str], path: Path) -> Path | None:
    """Mean temporal flicker (frame-to-frame change of the error), one bar per method."""
    shown = [m for m in methods if m in stats]
    if not shown:
        return None
    colors = _colors(methods)
    values = [stats[m].get("flicker", math.nan) for m in shown]
    fig = _figure(max(6.0, 0.8 * len(shown) + 2), 4.5)
    ax = fig.subplots()
    heights = [v if math.isfinite(v) else 0.0 for v in values]
    ax.bar(range(len(shown)), heights, color=[colors[m] for m in shown])
    for i, v in enumerate(values):
        _value_label(ax, "n/a" if not math.isfinite(v) else f"{v:.4g}", i, heights[i])
    ax.set_xticks(range(len(shown)), shown, rotation=30, ha="right")
    ax.set_ylabel("mean flicker (lower is steadier)")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("Temporal flicker per method")
    return _save(fig, path)


def _by_latency(
    latencies: Sequence[float],
    runs: Sequence[Stats],
    methods: Sequence[str],
    path: Path,
    columns: Sequence[tuple[str, str]],
    title: str,
    round_trip: bool = False,
) -> Path | None:
    colors = _colors(methods)
    fig = _figure(5.0 * len(columns) + 1, 4.5)
    axes = np.atleast_1d(fig.subplots(1, len(columns)))
    drawn = False
    for ax, (column, label) in zip(axes, columns, strict=True):
        for m in methods:
            pts = [
                (x, s[m].get(column, math.nan))
                for x, s in zip(latencies, runs, strict=True)
                if m in s
            ]
            pts = [(x, y) for x, y in pts if _finite(x, y)]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, marker="o", color=colors[m], label=m)
                drawn = True
        if round_trip and latencies:
            ax.plot(latencies, [2 * x for x in latencies], color="k", ls=":", label="round trip")
        ax.set_xlabel("one-way network latency (ms)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        _legend(ax)
    if not drawn:
        fig.clear()
        return None
    fig.suptitle(title)
    return _save(fig, path)


def accuracy_vs_latency(
    latencies: Sequence[float], runs: Sequence[Stats], methods: Sequence[str], path: Path
) -> Path | None:
    """Mean PSNR (whole image, reflective pixels) per method against the run's latency."""
    columns = (("psnr", "mean PSNR (dB)"), ("psnr_reflective", "mean PSNR reflective (dB)"))
    return _by_latency(latencies, runs, methods, path, columns, "Accuracy against latency")


def frame_age_vs_latency(
    latencies: Sequence[float], runs: Sequence[Stats], methods: Sequence[str], path: Path
) -> Path | None:
    """Median frame age (of the reference shown) and apparent age (of the image the user
    sees) per method against latency, with the network round trip beside them."""
    columns = (
        ("frame_age_ms", "median frame age (ms)"),
        ("apparent_age_ms", "median apparent age (ms)"),
    )
    return _by_latency(latencies, runs, methods, path, columns, "Frame age against latency", True)
