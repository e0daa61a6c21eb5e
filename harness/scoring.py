"""The harness's methods (``stale``, ``full@20``, ``full+aware+restore``, ...) and the scores of
one warped display frame against its ground truth (``docs/harness.md``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from rwarp.client.warp import DEFAULT_SETTINGS, WarpResult, WarpSettings
from rwarp.common.layers import LayerSet
from rwarp.harness.metrics import error_map, flip, psnr, ssim, temporal_flicker

DEFAULT_METHODS = ("stale", "diffuse", "full", "full+thesis", "full+aware", "full+aware+restore")
SMOOTHINGS = ("thesis", "aware")
TWO_REFERENCES = "2ref"  # the suffix of a method that also warps the previous reference
PREDICT = "predict"  # the suffix of a method whose references are rendered predicted
BOUNDED = "bounded"  # the suffix of a full method with the false-match guards on
CSV_COLUMNS = (
    "frame",
    "time_s",
    "method",
    "reference_seq",
    "frame_age_ms",
    "apparent_age_ms",
    "psnr",
    "psnr_reflective",
    "ssim",
    "ssim_reflective",
    "psnr_refractive",
    "ssim_refractive",
    "flip",
    "coverage",
    "failed_share",
    "mean_steps",
    "flicker",
    "warp_ms",
    "splat_ms",
    "blend_ms",
)
# Columns measured on the wall clock: the only ones that differ between repeated runs.
TIMING_COLUMNS = ("warp_ms", "splat_ms", "blend_ms")
MEAN_KEYS = (
    "psnr", "psnr_reflective", "ssim", "ssim_reflective", "psnr_refractive", "ssim_refractive",
    "flip", "coverage", "failed_share", "mean_steps", "flicker",
)  # fmt: skip
MEDIAN_KEYS = ("warp_ms", "frame_age_ms", "apparent_age_ms")


@dataclass(frozen=True)
class Method:
    """A named way to show a display frame: warp settings and the smoothing of its reference."""

    name: str
    settings: WarpSettings
    smoothing: str = "off"  # the server's smooth_normals for the references it warps
    predict: bool = False  # its references rendered for the predicted pose (``+predict``)


def parse_method(
    name: str,
    steps: int = 20,
    early_exit: bool = DEFAULT_SETTINGS.early_exit,
    edge_fallback: bool = DEFAULT_SETTINGS.edge_fallback,
) -> Method:
    """``stale``, ``diffuse``, ``full``, ``full@N``, ``full+thesis``, ``full+aware``,
    ``full+aware+restore`` (and ``@N`` after any ``full`` form), each form also with
    ``+predict`` last (references rendered for the predicted pose), each warping form with
    ``+2ref`` (two references, ``WarpSettings.references``) before it and each ``full`` form
    with ``+bounded`` (the false-match guards, ``WarpSettings.guarded``) before that; ``ValueError``
    otherwise."""
    base, _, step_text = name.partition("@")
    if step_text:
        if not step_text.isdigit():
            raise ValueError(f"method {name!r}: the steps after @ must be a whole number")
        steps = int(step_text)
    parts = base.split("+")
    predict = len(parts) > 1 and parts[-1] == PREDICT
    parts = parts[:-1] if predict else parts
    references = 1
    if len(parts) > 1 and parts[-1] == TWO_REFERENCES:
        references, parts = 2, parts[:-1]
    if parts[0] in ("stale", "diffuse") and len(parts) == 1 and not step_text:
        try:
            settings = WarpSettings(parts[0], references=references)
        except ValueError as error:  # stale with two references
            raise ValueError(f"method {name!r}: {error}") from None
        return Method(name, settings, predict=predict)
    if parts[0] != "full":
        raise ValueError(
            f"unknown method {name!r}: use stale, diffuse, full, full@N, full+thesis, "
            f"full+aware or full+aware+restore, +{TWO_REFERENCES} after a warping one, "
            f"+{PREDICT} last"
        )
    smoothing, restore = "off", False
    rest = parts[1:]
    if rest and rest[0] in SMOOTHINGS:
        smoothing, rest = rest[0], rest[1:]
    if rest[:1] == ["restore"] and smoothing != "off":
        restore, rest = True, rest[1:]
    bounded = rest == [BOUNDED]
    rest = [] if bounded else rest
    if rest:
        raise ValueError(
            f"method {name!r}: after full+ comes thesis or aware, then restore, "
            f"then {BOUNDED}, then {TWO_REFERENCES}, then {PREDICT}"
        )
    try:
        settings = WarpSettings(
            "full",
            steps=steps,
            restore_detail=restore,
            early_exit=early_exit,
            edge_fallback=edge_fallback,
            references=references,
        )
    except ValueError as error:
        raise ValueError(f"method {name!r}: {error}") from None
    return Method(name, settings.guarded() if bounded else settings, smoothing, predict)


def parse_methods(
    text: str,
    steps: str = "",
    early_exit: bool = DEFAULT_SETTINGS.early_exit,
    edge_fallback: bool = DEFAULT_SETTINGS.edge_fallback,
) -> list[Method]:
    """A comma-separated method list plus ``full@N`` for each of the comma-separated ``steps``;
    ``early_exit``: each search stops once its match is within the threshold;
    ``edge_fallback``: ``WarpSettings.edge_fallback`` of the ``full`` forms."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    names += [f"full@{value.strip()}" for value in steps.split(",") if value.strip()]
    if not names:
        raise ValueError("--methods: give at least one method")
    methods = [
        parse_method(name, early_exit=early_exit, edge_fallback=edge_fallback) for name in names
    ]
    # One run per configuration: `full` and `full@20` (20 steps is the default) are the same
    # warp, so `--steps 5,20` must not warp and score it twice. The `full@N` name is kept (the
    # search-step charts want that point), otherwise the first; the place is the first one's.
    chosen: dict[tuple[WarpSettings, str, bool], Method] = {}
    for method in methods:
        key = (method.settings, method.smoothing, method.predict)
        kept = chosen.get(key)
        if kept is None or ("@" in method.name and "@" not in kept.name):
            chosen[key] = method if kept is None else replace(kept, name=method.name)
    return list(chosen.values())


def reflective_mask(
    result: WarpResult, truth: LayerSet, source_reflects: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Defined pixels where the truth reflects and the warped source pixel reflects too."""
    mask: NDArray[np.bool_] = (~result.undefined) & (truth.reflectivity > 0) & source_reflects
    return mask


def score_frame(
    result: WarpResult,
    truth: LayerSet,
    source_reflects: NDArray[np.bool_],
    previous_error: NDArray[np.float64] | None,
    with_flip: bool = True,
    transmissive: NDArray[np.bool_] | None = None,
) -> tuple[dict[str, float], NDArray[np.float64]]:
    """The scores of one warped frame and its error map (for the next frame's flicker).

    PSNR, SSIM and FLIP are taken over the pixels the warp defined; ``*_reflective`` over
    ``reflective_mask``; ``*_refractive`` over the defined pixels of ``transmissive`` (where
    the truth's primary hit is glass; NaN in a scene without); flicker is the mean change of
    the error map from the previous frame shown with the same method (NaN for the first).
    """
    defined = ~result.undefined
    reflective = reflective_mask(result, truth, source_reflects)
    refractive = defined & transmissive if transmissive is not None else np.zeros_like(defined)
    error = error_map(result.color, truth.final)
    stats = result.stats()
    timings = result.timings_ms
    flicker = math.nan if previous_error is None else temporal_flicker(previous_error, error)
    scores = {
        "psnr": psnr(result.color, truth.final, defined),
        "psnr_reflective": psnr(result.color, truth.final, reflective),
        "ssim": ssim(result.color, truth.final, defined),
        "ssim_reflective": ssim(result.color, truth.final, reflective),
        "psnr_refractive": psnr(result.color, truth.final, refractive),
        "ssim_refractive": ssim(result.color, truth.final, refractive),
        "flip": flip(truth.final, result.color, defined) if with_flip else math.nan,
        "coverage": stats["coverage"],
        "failed_share": stats["failed_share"],
        "mean_steps": stats["mean_steps"],
        "flicker": flicker,
        # Both references' passes for +2ref (the previous one's are named previous_...).
        "splat_ms": sum(
            v for k, v in timings.items() if k.removeprefix("previous_").startswith("splat")
        ),
        "blend_ms": timings.get("blend", math.nan) + timings.get("previous_blend", 0.0),
    }
    return scores, error


def summarize_rows(
    rows: list[dict[str, object]], methods: list[str]
) -> dict[str, dict[str, float]]:
    """Per method: the mean of each score (NaN and inf left out) and median times and age.

    Frame 0 is left out when there are later frames: it shows the start-up reference, rendered
    at its own camera before any message crossed the network, so it is exact and age 0.
    """
    summary: dict[str, dict[str, float]] = {}
    for method in methods:
        mine = [row for row in rows if row["method"] == method]
        if len(mine) > 1:
            mine = [row for row in mine if row["frame"] != 0]
        entry: dict[str, float] = {}
        for key in (*MEAN_KEYS, *MEDIAN_KEYS):
            values = [float(row[key]) for row in mine if _finite(row[key])]  # type: ignore[arg-type]
            if not values:
                entry[key] = math.nan
            elif key in MEDIAN_KEYS:
                entry[key] = float(np.median(values))
            else:
                entry[key] = float(np.mean(values))
        summary[method] = entry
    return summary


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


APPARENT_WINDOW_S = 0.5  # how far back ApparentAge looks
APPARENT_PIXELS = 100_000  # about how many pixels it compares per image


class ApparentAge:
    """How old a shown image looks to the user: the age of the display frame, at most
    ``window_s`` back, whose ground truth it matches best (least mean squared error over the
    pixels the warp defined; ties go to the newest). A stale reference shown unchanged looks
    as old as the camera it was rendered for; a warp that hides the latency looks 0 ms old.

    Images are compared on every ``step``-th row and column (about ``APPARENT_PIXELS``).
    """

    def __init__(
        self, display_hz: float, width: int, height: int, window_s: float = APPARENT_WINDOW_S
    ) -> None:
        self.display_hz = display_hz
        self.step = max(1, math.ceil(math.sqrt(width * height / APPARENT_PIXELS)))
        self.truths: deque[tuple[int, NDArray[np.float32]]] = deque(
            maxlen=max(1, round(window_s * display_hz)) + 1
        )

    def add_truth(self, frame: int, final: NDArray[np.floating]) -> None:
        """The ground truth of display frame ``frame`` (copied: callers may reuse the array)."""
        sampled = np.array(final[:: self.step, :: self.step], dtype=np.float32)
        self.truths.appendleft((frame, sampled))

    def age_ms(self, frame: int, color: NDArray[np.floating], defined: NDArray[np.bool_]) -> float:
        """The apparent age of ``color`` shown at display frame ``frame``; NaN when the image
        defines no pixel or no truth was added."""
        mask = defined[:: self.step, :: self.step]
        if not self.truths or not mask.any():
            return math.nan
        shown = np.asarray(color[:: self.step, :: self.step], dtype=np.float32)[mask]
        best_error, best_frame = math.inf, frame
        for number, truth in self.truths:  # newest first
            error = float(np.mean((shown - truth[mask]) ** 2))
            if error < best_error:
                best_error, best_frame = error, number
        return 1e3 * (frame - best_frame) / self.display_hz
