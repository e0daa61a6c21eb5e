"""The adaptive guard band (``SessionParams.guard_budget``): the reference's margin sized per
frame from how far the camera has lately turned within one lead (the time from a camera's
capture to the display of the frame rendered for it, ``CameraUpdate.lead_ms``), at the
display's own pixel density, within a budget of pixels.

A fixed band costs its pixels all the time and still leaves black edges after a turn faster
than it; this one is as narrow as the plain band while the camera is still and pays for a
wider one only while the camera turns (and while the session is young, its motion unknown).
It keeps the display's density because a coarser reference costs more than the edges it
fills: measured, 1.3 dB on the shake and 6 dB on stop-and-go at 1.5 x the pixels
(BENCHMARKS.md, "Coverage on fast turns at equal server pixels").
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rwarp.common.camera import FloatArray, guard_band_size
from rwarp.common.pose_prediction import PoseSample

# The span searched for the largest turn, in leads: frame ages vary around their median.
SPAN_SLACK = 1.25
# The band covers this times the largest turn seen: the cameras are sampled only as often as
# the client sends them, which misses the extremes of a swing.
TURN_SLACK = 1.25
MARGIN_STEP = 0.05  # margins round up to this, so the reference size changes seldom
MAX_MARGIN = 2.0  # guard_band_size's limit
MAX_HALF_FOV_DEG = 89.0  # the widened field of view stays below 178 degrees
# Until the history spans this long (and 1.25 leads), or fills, the motion is unknown: the band
# is the widest the budget allows (a session that starts with a swing otherwise shows black
# edges for its first leads).
WARMUP_MS = 250.0


def largest_turns(
    samples: Sequence[PoseSample], span_ms: float, tan_y: float, aspect: float
) -> tuple[float, float]:
    """How far, in radians, the view has swung past the display's edges sideways and up/down
    between two of ``samples`` (oldest first) at most ``span_ms`` apart, either way round
    (``swing_past_edges``): the band a reference rendered for one camera needs to be shown at
    the other."""
    times = np.array([sample.time_ms for sample in samples])
    gaps = np.abs(times[None, :] - times[:, None])
    shown, rendered = np.nonzero((gaps > 0.0) & (gaps <= span_ms))
    rotations = np.stack([sample.view[:3, :3] for sample in samples])
    return swing_past_edges(rotations[shown], rotations[rendered], tan_y, aspect)


def largest_misses(
    shown: Sequence[PoseSample],
    rendered: Sequence[PoseSample],
    lead_ms: float,
    tan_y: float,
    aspect: float,
) -> tuple[float, float]:
    """``largest_turns`` for references rendered at predicted poses: how far the view of each
    of ``shown`` (the cameras the client sent) has swung past the edges of each of
    ``rendered`` (the pose its reference was rendered at, stamped with the time of the camera
    it answered) between ``1 / SPAN_SLACK`` and ``SPAN_SLACK`` leads earlier, when such a
    frame is shown. A steady turn the prediction follows needs no band; a swing's reversals,
    which it overshoots, do."""
    shown_times = np.array([sample.time_ms for sample in shown])
    rendered_times = np.array([sample.time_ms for sample in rendered])
    ages = shown_times[None, :] - rendered_times[:, None]  # [rendered, shown]
    window = (ages >= lead_ms / SPAN_SLACK) & (ages <= lead_ms * SPAN_SLACK)
    which, seen = np.nonzero(window)
    references = np.stack([sample.view[:3, :3] for sample in rendered])
    displays = np.stack([sample.view[:3, :3] for sample in shown])
    return swing_past_edges(displays[seen], references[which], tan_y, aspect)


def swing_past_edges(
    shown: FloatArray, rendered: FloatArray, tan_y: float, aspect: float
) -> tuple[float, float]:
    """How far, in radians, the display rays through the image corners of each camera
    rotation in ``shown`` reach past the half field of view (``atan(tan_y · aspect)``,
    ``atan(tan_y)``) of its partner in ``rendered`` (world -> camera rotations, paired by
    index), the largest over all pairs, sideways and up/down; 0 where there are none.
    Corners, not edges, because a turn about an axis the camera is tilted against (a yaw
    while looking down) also swings them up/down."""
    if len(shown) == 0:
        return 0.0, 0.0
    corners = np.array([[x * tan_y * aspect, y * tan_y, -1.0] for x in (-1, 1) for y in (-1, 1)])
    # All pairs at once (24 cameras: up to 552, on every camera update): shown camera ->
    # world -> rendered camera (rotations only: directions).
    rays = np.einsum("pab,pcb,kc->pka", rendered, shown, corners)
    ahead = -rays[..., 2]
    if np.any(ahead <= 1e-9):  # a corner ray at or behind the rendered camera's image plane
        return math.pi / 2, math.pi / 2
    sideways = math.atan(float(np.max(np.abs(rays[..., 0]) / ahead))) - math.atan(tan_y * aspect)
    updown = math.atan(float(np.max(np.abs(rays[..., 1]) / ahead))) - math.atan(tan_y)
    return max(sideways, 0.0), max(updown, 0.0)


def margin_for_turn(turn_rad: float, tangent: float) -> float:
    """The smallest margin (``rwarp.common.camera.guard_band``'s) whose band covers a turn of
    ``turn_rad`` along an image axis with half-field tangent ``tangent``, rounded up to
    ``MARGIN_STEP``: the band covers ``atan((1 + m) t) - atan(t)``, so
    ``m = tan(atan(t) + turn) / t - 1``."""
    edge = min(math.atan(tangent) + turn_rad, math.radians(MAX_HALF_FOV_DEG))
    margin = math.tan(edge) / tangent - 1.0
    steps = math.ceil(margin / MARGIN_STEP - 1e-9)
    return min(round(steps * MARGIN_STEP, 9), MAX_MARGIN)


def within_budget(
    width: int, height: int, margin: tuple[float, float], min_margin: float, budget_pixels: float
) -> tuple[float, float]:
    """``margin``, or where its band would take more than ``budget_pixels`` the widest band
    that does not: both margins' excess over ``min_margin`` shrunk by one factor (so the
    axis that needs more keeps more), rounded down to ``MARGIN_STEP``."""
    for step in range(20, -1, -1):
        sideways, updown = (
            max(min_margin, _round_down(min_margin + step / 20 * (value - min_margin)))
            for value in margin
        )
        band_width, band_height = guard_band_size(width, height, (sideways, updown))
        if band_width * band_height <= budget_pixels:
            return sideways, updown
    return min_margin, min_margin


def widest_even_margin(width: int, height: int, min_margin: float, budget_pixels: float) -> float:
    """The widest margin, the same on both axes, whose band takes at most ``budget_pixels``."""
    margin = min_margin
    while margin + MARGIN_STEP <= MAX_MARGIN + 1e-9:
        band_width, band_height = guard_band_size(width, height, margin + MARGIN_STEP)
        if band_width * band_height > budget_pixels:
            break
        margin = round(margin + MARGIN_STEP, 9)
    return margin


def _round_down(margin: float) -> float:
    return round(math.floor(margin / MARGIN_STEP + 1e-9) * MARGIN_STEP, 9)


def warming_up(samples: Sequence[PoseSample], span_ms: float, capacity: int) -> bool:
    """Whether ``samples`` (oldest first, at most ``capacity`` kept) are too few to say how
    the camera moves: not full, and spanning less than ``WARMUP_MS`` or ``span_ms``."""
    if len(samples) >= capacity:
        return False
    history = samples[-1].time_ms - samples[0].time_ms if samples else 0.0
    return history < max(WARMUP_MS, span_ms)


def adaptive_band(
    samples: Sequence[PoseSample],
    lead_ms: float,
    fov_y_deg: float,
    width: int,
    height: int,
    min_margin: float,
    budget: float,
    capacity: int,
    rendered: Sequence[PoseSample] = (),
) -> tuple[float, float]:
    """(sideways, up/down) margin of the next reference: a band that covers ``TURN_SLACK``
    times the largest turns within ``SPAN_SLACK`` leads (all the history's turns while
    ``lead_ms`` is 0, unmeasured; given the poses the references were ``rendered`` at,
    predicted, the largest misses of the prediction, ``largest_misses``), never narrower than
    ``min_margin`` (the plain band), and at least the widest even band within budget while
    the history is warming up; all within ``budget`` times the plain band's pixels, at the
    display's density."""
    tan_y = math.tan(math.radians(fov_y_deg) / 2.0)
    span = lead_ms * SPAN_SLACK if lead_ms > 0 else math.inf
    if rendered and lead_ms > 0.0:
        sideways, updown = largest_misses(samples, rendered, lead_ms, tan_y, width / height)
    else:
        sideways, updown = largest_turns(samples, span, tan_y, width / height)
    margin = (
        max(min_margin, margin_for_turn(TURN_SLACK * sideways, tan_y * width / height)),
        max(min_margin, margin_for_turn(TURN_SLACK * updown, tan_y)),
    )
    plain_width, plain_height = guard_band_size(width, height, min_margin)
    budget_pixels = budget * plain_width * plain_height
    if warming_up(samples, span, capacity):
        even = widest_even_margin(width, height, min_margin, budget_pixels)
        margin = (max(margin[0], even), max(margin[1], even))
    return within_budget(width, height, margin, min_margin, budget_pixels)
