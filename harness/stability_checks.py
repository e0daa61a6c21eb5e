"""The numbers and verdicts of the stability cases (``rwarp.harness.stability``): each check
takes a run's ``frames.csv`` rows per method and returns the case's key numbers and whether its
expectation held (``docs/stability.md``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

Rows = dict[str, list[dict[str, float]]]  # method -> its frames.csv rows (numbers)
Check = Callable[[Rows], tuple[dict[str, float], bool]]
SETTLE_S = 0.15  # after a spike's last late reference: a round trip and a render, with margin


def read_rows(run_dir: Path) -> Rows:
    rows: Rows = {}
    with (run_dir / "frames.csv").open(newline="") as file:
        for row in csv.DictReader(file):
            numbers = {k: float(v) for k, v in row.items() if k != "method"}
            rows.setdefault(row["method"], []).append(numbers)
    return rows


def _extreme(rows: Sequence[dict[str, float]], key: str, pick: Callable[..., Any]) -> float:
    """``pick`` (min, max, np.mean) of the finite values of ``key``; NaN where none is."""
    values = [row[key] for row in rows if math.isfinite(row[key])]
    return float(pick(values)) if values else math.nan


def _mean(rows: Sequence[dict[str, float]], key: str) -> float:
    return _extreme(rows, key, np.mean)


def check_at_rest(rows: Rows) -> tuple[dict[str, float], bool]:
    full = rows["full"]
    numbers = {
        "full_min_psnr": _extreme(full, "psnr", min),
        "full_min_coverage": _extreme(full, "coverage", min),
        "full_failed_share": _mean(full, "failed_share"),
        "stale_min_psnr": _extreme(rows["stale"], "psnr", min),
    }
    ok = numbers["full_min_psnr"] > 50.0 and numbers["full_min_coverage"] >= 0.999
    return numbers, ok


def check_predicted(rows: Rows) -> tuple[dict[str, float], bool]:
    settled = [row for row in rows["full"] if row["time_s"] >= 0.5]
    numbers = {
        "full_mean_coverage": _mean(settled, "coverage"),
        "full_min_coverage": _extreme(settled, "coverage", min),
        "full_mean_psnr": _mean(settled, "psnr"),
        "stale_mean_psnr": _mean([row for row in rows["stale"] if row["time_s"] >= 0.5], "psnr"),
    }
    ok = numbers["full_mean_coverage"] >= 0.995 and numbers["full_min_coverage"] >= 0.99
    return numbers, ok


def check_stop_and_go(rows: Rows) -> tuple[dict[str, float], bool]:
    """The stopgo path stops at 0.5 s of every second: the overshoot of the references
    rendered ahead must be gone 0.2 s later (one frame age plus a reference)."""
    full = rows["full"]
    still = [row for row in full if row["time_s"] % 1.0 >= 0.7]
    after_stop = [row for row in full if 0.5 < row["time_s"] % 1.0 < 0.7]
    numbers = {
        "full_min_psnr_still": _extreme(still, "psnr", min),
        "full_min_psnr_after_stop": _extreme(after_stop, "psnr", min),
        "full_mean_psnr": _mean(full, "psnr"),
    }
    return numbers, numbers["full_min_psnr_still"] > 50.0


def check_prediction_gain(rows: Rows) -> tuple[dict[str, float], bool]:
    plain, predicted = (
        [row for row in rows[m] if row["time_s"] >= 0.5] for m in ("full", "full+predict")
    )
    numbers = {
        "full_mean_psnr": _mean(plain, "psnr"),
        "predict_mean_psnr": _mean(predicted, "psnr"),
        "full_mean_coverage": _mean(plain, "coverage"),
        "predict_mean_coverage": _mean(predicted, "coverage"),
    }
    return numbers, numbers["predict_mean_psnr"] > numbers["full_mean_psnr"]


def check_prediction_idle(rows: Rows) -> tuple[dict[str, float], bool]:
    pairs = list(zip(rows["full"], rows["full+predict"], strict=True))
    numbers = {
        "full_mean_psnr": _mean(rows["full"], "psnr"),
        "predict_mean_psnr": _mean(rows["full+predict"], "psnr"),
        "worst_frame_loss_db": max(a["psnr"] - b["psnr"] for a, b in pairs),
    }
    ok = (
        numbers["predict_mean_psnr"] >= numbers["full_mean_psnr"] - 0.2
        and numbers["worst_frame_loss_db"] <= 1.0
    )
    return numbers, ok


def _two_references(rows: Rows, since_s: float) -> dict[str, float]:
    """full against full+2ref from ``since_s`` on: mean coverage and PSNR."""
    one, two = ([row for row in rows[m] if row["time_s"] >= since_s] for m in ("full", "full+2ref"))
    return {
        "full_mean_coverage": _mean(one, "coverage"),
        "two_mean_coverage": _mean(two, "coverage"),
        "full_mean_psnr": _mean(one, "psnr"),
        "two_mean_psnr": _mean(two, "psnr"),
    }


def check_two_references(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = _two_references(rows, 0.0)
    ok = (
        numbers["two_mean_coverage"] >= numbers["full_mean_coverage"]
        and numbers["two_mean_psnr"] >= numbers["full_mean_psnr"]
    )
    return numbers, ok


def check_fast_turn(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = _two_references(rows, 0.5)
    ok = (
        numbers["two_mean_coverage"] > numbers["full_mean_coverage"]
        and numbers["two_mean_psnr"] >= numbers["full_mean_psnr"]
    )
    return numbers, ok


def check_more_steps(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = {
        "steps2_psnr_reflective": _mean(rows["full@2"], "psnr_reflective"),
        "steps20_psnr_reflective": _mean(rows["full@20"], "psnr_reflective"),
        "bounded2_psnr_reflective": _mean(rows["full+bounded@2"], "psnr_reflective"),
        "bounded20_psnr_reflective": _mean(rows["full+bounded@20"], "psnr_reflective"),
    }
    ok = (
        numbers["steps20_psnr_reflective"] >= numbers["steps2_psnr_reflective"] - 1.0
        and numbers["bounded20_psnr_reflective"] >= numbers["bounded2_psnr_reflective"]
    )
    return numbers, ok


def check_large_rotation(rows: Rows) -> tuple[dict[str, float], bool]:
    full = rows["full"]
    numbers = {
        "full_first_coverage": full[0]["coverage"],
        "full_min_coverage": _extreme(full, "coverage", min),
        "full_mean_psnr": _mean(full, "psnr"),
        "stale_mean_psnr": _mean(rows["stale"], "psnr"),
    }
    ok = numbers["full_first_coverage"] >= 0.999 and numbers["full_min_coverage"] < 0.99
    return numbers, ok


def check_within_band(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = {
        "full_min_coverage": _extreme(rows["full"], "coverage", min),
        "full_mean_psnr": _mean(rows["full"], "psnr"),
        "stale_mean_psnr": _mean(rows["stale"], "psnr"),
    }
    return numbers, numbers["full_min_coverage"] >= 0.999


def check_disocclusion(rows: Rows) -> tuple[dict[str, float], bool]:
    full, stale = rows["full"], rows["stale"]
    numbers = {
        "full_min_coverage": _extreme(full, "coverage", min),
        "full_first_psnr": full[0]["psnr"],
        "full_min_psnr": _extreme(full, "psnr", min),
        "full_mean_psnr": _mean(full, "psnr"),
        "stale_mean_psnr": _mean(stale, "psnr"),
    }
    ok = (
        numbers["full_min_coverage"] < 1.0
        and numbers["full_min_psnr"] < numbers["full_first_psnr"] - 10.0
        and numbers["full_mean_psnr"] > numbers["stale_mean_psnr"]
    )
    return numbers, ok


def check_reflective(rows: Rows) -> tuple[dict[str, float], bool]:
    full, diffuse = rows["full"], rows["diffuse"]
    numbers = {
        "full_psnr_reflective": _mean(full, "psnr_reflective"),
        "diffuse_psnr_reflective": _mean(diffuse, "psnr_reflective"),
        "full_failed_share": _mean(full, "failed_share"),
        "full_mean_steps": _mean(full, "mean_steps"),
    }
    ok = numbers["full_psnr_reflective"] > numbers["diffuse_psnr_reflective"]
    return numbers, ok


def check_refractive(rows: Rows) -> tuple[dict[str, float], bool]:
    """Glass: full's refractive PSNR beats diffuse's (the refraction kept on the surface) and,
    where the case shows it, stale's."""
    numbers = {
        f"{method}_psnr_refractive": _mean(rows[method], "psnr_refractive")
        for method in ("stale", "diffuse", "full")
        if method in rows
    }
    numbers["full_ssim_refractive"] = _mean(rows["full"], "ssim_refractive")
    full = numbers["full_psnr_refractive"]
    others = [numbers[f"{m}_psnr_refractive"] for m in ("stale", "diffuse") if m in rows]
    ok = all(full > other for other in others)
    return numbers, ok


def check_glass_and_mirror(rows: Rows) -> tuple[dict[str, float], bool]:
    """Glass and mirrors in one view: the refraction as ``check_refractive``, and full's
    reflective PSNR (the mirrors, glass excluded) beats diffuse's: the glass in them moves
    as any reflected object does."""
    numbers, ok = check_refractive(rows)
    for method in ("diffuse", "full"):
        numbers[f"{method}_psnr_reflective"] = _mean(rows[method], "psnr_reflective")
    ok = ok and numbers["full_psnr_reflective"] > numbers["diffuse_psnr_reflective"]
    return numbers, ok


def check_rough(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = {
        "full_failed_share": _mean(rows["full"], "failed_share"),
        "aware_failed_share": _mean(rows["full+aware"], "failed_share"),
        "full_psnr_reflective": _mean(rows["full"], "psnr_reflective"),
        "aware_psnr_reflective": _mean(rows["full+aware"], "psnr_reflective"),
    }
    ok = numbers["aware_failed_share"] <= 0.6 * numbers["full_failed_share"]
    return numbers, ok


def check_borders(rows: Rows) -> tuple[dict[str, float], bool]:
    numbers = {
        "thesis_psnr_reflective": _mean(rows["full+thesis"], "psnr_reflective"),
        "aware_psnr_reflective": _mean(rows["full+aware"], "psnr_reflective"),
        "full_psnr_reflective": _mean(rows["full"], "psnr_reflective"),
        "thesis_failed_share": _mean(rows["full+thesis"], "failed_share"),
        "aware_failed_share": _mean(rows["full+aware"], "failed_share"),
    }
    aware, thesis = numbers["aware_psnr_reflective"], numbers["thesis_psnr_reflective"]
    ok = aware - thesis >= 1.0 and abs(aware - numbers["full_psnr_reflective"]) < 0.5
    return numbers, ok


def spike_check(start_s: float, duration_s: float, latency_ms: float) -> Check:
    """Frame age reaches the spike's latency during it and comes back to its level before."""

    def check(rows: Rows) -> tuple[dict[str, float], bool]:
        full = rows["full"]
        end_s = start_s + duration_s
        settled = end_s + 1e-3 * latency_ms + SETTLE_S  # the late references have arrived
        before = [r for r in full if start_s / 2 <= r["time_s"] < start_s]
        during = [r for r in full if start_s <= r["time_s"] < settled]
        after = [r for r in full if r["time_s"] >= settled]
        base = _extreme(before, "frame_age_ms", max)
        late = [r["time_s"] for r in full if r["time_s"] >= end_s and r["frame_age_ms"] > base]
        numbers = {
            "age_before_ms": base,
            "max_age_during_ms": _extreme(during, "frame_age_ms", max),
            "max_age_after_ms": _extreme(after, "frame_age_ms", max),
            "recovered_s_after_spike": (max(late) - end_s) if late else 0.0,
            "full_min_psnr": _extreme(full, "psnr", min),
        }
        ok = (
            numbers["max_age_during_ms"] >= latency_ms and numbers["max_age_after_ms"] <= base + 1.0
        )
        return numbers, ok

    return check
