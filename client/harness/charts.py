"""The report's numbers and pictures: reading a harness run dir, and drawing its charts.

``load_run(dir)`` reads ``frames.csv``, ``summary.json`` and ``images/`` (schema in
``docs/report.md``); anything malformed is a one-line ValueError naming the file. The charts
are matplotlib figures on the Agg canvas saved as PNG, without pyplot: each is a ``Figure``
with a ``FigureCanvasAgg`` of its own, so nothing global is touched (no backend switch, no
figure registry to leak into). Each chart function takes plain numbers (``Stats``: method ->
statistic -> value, NaN where undefined) and the method order, and returns the PNG it wrote,
or ``None`` where the run has nothing to draw (no ``full@N`` methods, say). matplotlib is
imported on the first chart, so reading a run stays cheap.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.transforms import Bbox

FloatArray = NDArray[np.float64]
Stats = Mapping[str, Mapping[str, float]]
FrameColumns = Mapping[str, Mapping[str, FloatArray]]

# The order methods appear in: simplest first, then the search-step settings by steps.
BASE_METHODS = ("stale", "diffuse", "full", "full+thesis", "full+aware", "full+aware+restore")
_STEPS = re.compile(r"full@(\d+)")
_DPI = 110
_LABEL_OFFSETS = ((5, 5), (5, -12), (-5, 5), (-5, -12), (5, 16), (-5, 16), (5, -23), (-5, -23))


def steps_of(method: str) -> int | None:
    """N of a ``full@N`` method (the search-step setting), else None."""
    match = _STEPS.fullmatch(method)
    return int(match.group(1)) if match else None


def method_order(methods: Sequence[str]) -> list[str]:
    """Known methods in their fixed order, then ``full@N`` by N, then the rest by name."""

    def key(method: str) -> tuple[int, int, str]:
        if method in BASE_METHODS:
            return (0, BASE_METHODS.index(method), method)
        steps = steps_of(method)
        return (1, steps, method) if steps is not None else (2, 0, method)

    return sorted(dict.fromkeys(methods), key=key)


def nanmean(values: FloatArray) -> float:
    """Mean of the finite values; NaN (without a warning) when there are none."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


def nanmedian(values: FloatArray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else math.nan


# --- the run dir ---------------------------------------------------------------------------

REQUIRED_COLUMNS = ("frame", "time_s", "method")
NUMERIC_COLUMNS = (
    "frame", "time_s", "reference_seq", "frame_age_ms", "apparent_age_ms", "psnr",
    "psnr_reflective", "ssim",
    "ssim_reflective", "flip", "coverage", "failed_share", "mean_steps", "flicker", "warp_ms",
    "splat_ms", "blend_ms",
)  # fmt: skip
# summary.json gives medians of these, means of the rest
MEDIAN_STATS = ("warp_ms", "frame_age_ms", "apparent_age_ms")
# The summary table: (statistic, heading, decimals).
TABLE = (
    ("psnr", "PSNR (dB)", 2), ("psnr_reflective", "PSNR reflective (dB)", 2), ("ssim", "SSIM", 4),
    ("flip", "FLIP", 4), ("coverage", "coverage", 3), ("failed_share", "failed share", 3),
    ("mean_steps", "mean steps", 1), ("flicker", "flicker", 4), ("warp_ms", "warp ms", 2),
    ("frame_age_ms", "frame age ms", 1), ("apparent_age_ms", "apparent age ms", 1),
)  # fmt: skip


@dataclass(frozen=True)
class Run:
    """One harness run as read from its dir."""

    path: Path
    summary: dict[str, Any]
    frames: dict[str, dict[str, FloatArray]]  # method -> column -> values in frame order
    stats: dict[str, dict[str, float]]  # method -> statistic (summary.json, else frames.csv)
    computed: frozenset[str]  # methods missing from summary.json, their stats from frames.csv
    methods: list[str]
    images: dict[int, dict[str, Path]]  # frame -> "truth" | method | "error_<method>" -> PNG


def _number(value: object, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: expected a number or null, got {value!r}")
    return float(value)


def _read_summary(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ValueError(f"{path}: missing (the harness writes it with --out)")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(summary, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(summary).__name__}")
    methods = summary.get("methods")
    if not isinstance(methods, dict):
        raise ValueError(f"{path}: 'methods' must be an object of method -> statistics")
    for key in ("settings", "network", "server"):
        if not isinstance(summary.get(key, {}), dict):
            raise ValueError(f"{path}: '{key}' must be an object")
    for method, stats in methods.items():
        if not isinstance(stats, dict):
            raise ValueError(f"{path}: methods.{method} must be an object of statistics")
        for key, value in stats.items():
            _number(value, f"{path}: methods.{method}.{key}")
    return summary


def _read_frames(path: Path) -> dict[str, dict[str, FloatArray]]:
    if not path.is_file():
        raise ValueError(f"{path}: missing (the harness writes it with --out)")
    try:
        return _parse_frames(path)
    except (UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{path}: not a readable CSV ({e})") from None


def _parse_frames(path: Path) -> dict[str, dict[str, FloatArray]]:
    rows: dict[str, dict[str, list[float]]] = {}
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames
        if not header:
            raise ValueError(f"{path}: empty (no header row)")
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
        numeric = [c for c in NUMERIC_COLUMNS if c in header]
        for row in reader:
            method = (row.get("method") or "").strip()
            if not method:
                raise ValueError(f"{path}: line {reader.line_num}: empty method")
            columns = rows.setdefault(method, {c: [] for c in NUMERIC_COLUMNS})
            for c in numeric:
                text = (row.get(c) or "").strip()
                try:
                    columns[c].append(float(text) if text else math.nan)
                except ValueError:
                    raise ValueError(
                        f"{path}: line {reader.line_num}: column {c} is not a number: {text!r}"
                    ) from None
            for c in NUMERIC_COLUMNS:
                if c not in header:
                    columns[c].append(math.nan)
    if not rows:
        raise ValueError(f"{path}: no rows")
    frames = {}
    for method, columns in rows.items():
        arrays = {c: np.asarray(v, dtype=np.float64) for c, v in columns.items()}
        order = np.argsort(arrays["frame"], kind="stable")
        frames[method] = {c: a[order] for c, a in arrays.items()}
    return frames


def _find_images(images_dir: Path) -> dict[int, dict[str, Path]]:
    """``frame_NNNNN_<truth|method|error_method>.png`` grouped by frame; others are ignored."""
    found: dict[int, dict[str, Path]] = {}
    if not images_dir.is_dir():
        return found
    for p in sorted(images_dir.glob("frame_*_*.png")):
        number, _, name = p.stem.removeprefix("frame_").partition("_")
        if number.isdigit() and name:
            found.setdefault(int(number), {})[name] = p
    return found


def load_run(run_dir: Path) -> Run:
    """Read a run dir; a ValueError names the file and what is wrong with it."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(f"{run_dir}: not a directory (expected a harness --out dir)")
    summary = _read_summary(run_dir / "summary.json")
    frames = _read_frames(run_dir / "frames.csv")
    stats: dict[str, dict[str, float]] = {}
    for method, given in summary["methods"].items():
        stats[method] = {k: _number(v, "") for k, v in given.items()}
    computed = frozenset(m for m in frames if m not in stats)
    for method in frames:
        own = stats.setdefault(method, {})
        for key, _, _ in TABLE:  # fill what summary.json lacks from frames.csv
            if key not in own:
                values = frames[method][key]
                own[key] = nanmedian(values) if key in MEDIAN_STATS else nanmean(values)
    methods = method_order([*summary["methods"], *frames])
    return Run(run_dir, summary, frames, stats, computed, methods, _find_images(run_dir / "images"))


# --- charts --------------------------------------------------------------------------------


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _colors(methods: Sequence[str]) -> dict[str, tuple[float, float, float, float]]:
    """One colour per method, the same in every chart of a report."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(methods) <= 10 else "tab20"]
    return {m: cmap(i % cmap.N) for i, m in enumerate(methods)}


def _figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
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
    """PSNR, reflective-pixel PSNR and frame age of every displayed frame, per method."""
    drawn = [m for m in methods if m in frames and frames[m]["time_s"].size]
    if not drawn:
        return None
    colors = _colors(methods)
    fig = _figure(10.0, 8.0)
    axes = fig.subplots(3, 1, sharex=True)
    panels = (("psnr", "PSNR (dB)"), ("psnr_reflective", "PSNR reflective (dB)"))
    for ax, (column, label) in zip(axes[:2], panels, strict=True):
        for m in drawn:
            ax.plot(frames[m]["time_s"], frames[m][column], color=colors[m], lw=1.2, label=m)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ages = [frames[m]["frame_age_ms"] for m in drawn]
    if all(np.array_equal(a, ages[0], equal_nan=True) for a in ages):  # one shown reference
        axes[2].plot(frames[drawn[0]]["time_s"], ages[0], color="k", lw=1.0)
    else:
        for m, age in zip(drawn, ages, strict=True):
            axes[2].plot(frames[m]["time_s"], age, color=colors[m], lw=1.0)
    axes[2].set_ylabel("frame age (ms)")
    axes[2].set_xlabel("time (s)")
    axes[2].grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize="small")
    fig.suptitle("Accuracy over time")
    return _save(fig, path)


def _place_labels(fig: Figure, ax: Axes, points: Sequence[tuple[str, float, float]]) -> None:
    """Label each point at the first nearby spot where its text overlaps no earlier label."""
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)  # final axes positions, so the text boxes below are where they land
    renderer = cast("FigureCanvasAgg", fig.canvas).get_renderer()  # type: ignore[no-untyped-call]
    placed: list[Bbox] = []
    for name, x, y in points:
        for dx, dy in _LABEL_OFFSETS:
            text = ax.annotate(name, (x, y), textcoords="offset points", xytext=(dx, dy),
                               fontsize=8, ha="left" if dx > 0 else "right")  # fmt: skip
            box = text.get_window_extent(renderer)
            if not any(box.overlaps(other) for other in placed) or (dx, dy) == _LABEL_OFFSETS[-1]:
                break
            text.remove()
        placed.append(box)


def speed_accuracy(stats: Stats, methods: Sequence[str], path: Path) -> Path | None:
    """Mean PSNR (whole image, reflective pixels) against the client's warp ms per frame."""
    points = [m for m in methods if m in stats and math.isfinite(stats[m].get("warp_ms", math.nan))]
    if not points:
        return None
    colors = _colors(methods)
    fig = _figure(10.0, 4.5)
    axes = fig.subplots(1, 2)
    for ax, column, label in zip(
        axes, ("psnr", "psnr_reflective"), ("PSNR (dB)", "PSNR reflective (dB)"), strict=True
    ):
        steps = sorted((s, m) for m in points if (s := steps_of(m)) is not None)
        curve = [(stats[m]["warp_ms"], stats[m].get(column, math.nan)) for _, m in steps]
        curve = [(x, y) for x, y in curve if _finite(x, y)]
        if len(curve) > 1:
            xs, ys = zip(*curve, strict=True)
            ax.plot(xs, ys, color="0.6", lw=1, ls="--", zorder=1, label="full@N (by steps)")
        labelled = []
        for m in points:
            x, y = stats[m]["warp_ms"], stats[m].get(column, math.nan)
            if _finite(x, y):
                ax.scatter([x], [y], color=colors[m], s=36, zorder=2, alpha=0.8, ec="k", lw=0.5)
                labelled.append((m, x, y))
        ax.margins(0.12)  # room for the labels of the outermost points
        _place_labels(fig, ax, labelled)
        ax.set_xlabel("client warp time per frame (ms, median)")
        ax.set_ylabel(f"mean {label}")
        ax.grid(alpha=0.3)
        _legend(ax)
    fig.suptitle("Speed against accuracy")
    return _save(fig, path)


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
