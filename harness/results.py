"""Reading a harness run dir (``frames.csv``, ``summary.json``, ``images/``; schema in
``docs/report.md``) into a ``Run``, and the method order and statistics the report shares.

``load_run(dir)`` raises a one-line ValueError naming the file for anything malformed.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
T = TypeVar("T")

# The order methods appear in: simplest first, then the search-step settings by steps.
BASE_METHODS = ("stale", "diffuse", "full", "full+thesis", "full+aware", "full+aware+restore")
_STEPS = re.compile(r"full@(\d+)")


def steps_of(method: str) -> int | None:
    """N of a ``full@N`` method (the search-step setting), else None."""
    match = _STEPS.fullmatch(method)
    return int(match.group(1)) if match else None


def method_order(methods: Sequence[str]) -> list[str]:
    """Known methods in their fixed order, then ``full@N`` by N, then the rest by name."""

    def key(method: str) -> tuple[int, int, str]:
        # +2ref, +predict: right after the form without them
        base = method.removesuffix("+predict").removesuffix("+2ref").removesuffix("+bounded")
        if base in BASE_METHODS:
            return (0, BASE_METHODS.index(base), method)
        steps = steps_of(method)
        return (1, steps, method) if steps is not None else (2, 0, method)

    return sorted(dict.fromkeys(methods), key=key)


def shown_names(methods: Sequence[str]) -> dict[str, str]:
    """Each method -> the one name its configuration is shown under.

    Names that parse to the same warp settings and reference smoothing are one configuration
    (``full`` and ``full@20``: 20 steps is the default), so ``--steps 5,20`` does not draw the
    same run twice. A ``full@N`` name is kept, so the search-step charts keep that point;
    otherwise the first in method order (``full+aware`` over ``full+aware@20``). A name the
    harness does not know is its own configuration.
    """
    from rwarp.harness.scoring import parse_method  # imported here: it pulls in the warp

    groups: dict[object, list[str]] = {}
    for name in method_order(methods):
        try:
            method = parse_method(name)
            key: object = (method.settings, method.smoothing, method.predict)
        except ValueError:
            key = name
        groups.setdefault(key, []).append(name)
    shown = {}
    for names in groups.values():
        kept = next((n for n in names if steps_of(n) is not None), names[0])
        shown.update(dict.fromkeys(names, kept))
    return shown


def _merge(table: Mapping[str, T], shown: Mapping[str, str]) -> dict[str, T]:
    """``table`` keyed by shown names: a kept name's own entry wins over its aliases'."""
    merged = {name: value for name, value in table.items() if shown.get(name, name) == name}
    for name, value in table.items():
        merged.setdefault(shown.get(name, name), value)
    return merged


def nanmean(values: FloatArray) -> float:
    """Mean of the finite values; NaN (without a warning) when there are none."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


def nanmedian(values: FloatArray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else math.nan


REQUIRED_COLUMNS = ("frame", "time_s", "method")
NUMERIC_COLUMNS = (
    "frame", "time_s", "reference_seq", "frame_age_ms", "apparent_age_ms", "psnr",
    "psnr_reflective", "ssim", "ssim_reflective", "psnr_refractive", "ssim_refractive", "flip",
    "coverage", "failed_share", "mean_steps", "flicker", "warp_ms", "splat_ms", "blend_ms",
)  # fmt: skip
# summary.json gives medians of these, means of the rest
MEDIAN_STATS = ("warp_ms", "frame_age_ms", "apparent_age_ms")
# The summary table: (statistic, heading, decimals).
TABLE = (
    ("psnr", "PSNR (dB)", 2), ("psnr_reflective", "PSNR reflective (dB)", 2), ("ssim", "SSIM", 4),
    ("ssim_reflective", "SSIM reflective", 4), ("psnr_refractive", "PSNR refractive (dB)", 2),
    ("ssim_refractive", "SSIM refractive", 4), ("flip", "FLIP", 4), ("coverage", "coverage", 3),
    ("failed_share", "failed share", 3),
    ("mean_steps", "mean steps", 1), ("flicker", "flicker", 4), ("warp_ms", "warp ms", 2),
    ("frame_age_ms", "frame age ms", 1), ("apparent_age_ms", "apparent age ms", 1),
)  # fmt: skip


GLASS_COLUMNS = ("psnr_refractive", "ssim_refractive")  # NaN for scenes without glass


def shown_columns(stats: Sequence[Mapping[str, float]]) -> tuple[tuple[str, str, int], ...]:
    """``TABLE``'s columns to show for these statistics: the refractive ones only where some
    method has a value (a scene with glass)."""
    glass = any(math.isfinite(s.get(key, math.nan)) for s in stats for key in GLASS_COLUMNS)
    return TABLE if glass else tuple(column for column in TABLE if column[0] not in GLASS_COLUMNS)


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
    shown = shown_names([*summary["methods"], *frames])
    frames = _merge(frames, shown)
    stats: dict[str, dict[str, float]] = {}
    for method, given in _merge(summary["methods"], shown).items():
        stats[method] = {k: _number(v, "") for k, v in given.items()}
    computed = frozenset(m for m in frames if m not in stats)
    for method in frames:
        own = stats.setdefault(method, {})
        for key, _, _ in TABLE:  # fill what summary.json lacks from frames.csv
            if key not in own:
                values = frames[method][key]
                if values.size > 1:  # as summary.json: frame 0 (the start-up frame) left out
                    values = values[frames[method]["frame"] != 0]
                own[key] = nanmedian(values) if key in MEDIAN_STATS else nanmean(values)
    methods = method_order(list(stats))
    image_names = {**shown, **{f"error_{m}": f"error_{s}" for m, s in shown.items()}}
    images = {k: _merge(v, image_names) for k, v in _find_images(run_dir / "images").items()}
    return Run(run_dir, summary, frames, stats, computed, methods, images)
