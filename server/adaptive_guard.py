"""The adaptive guard band (``SessionParams.guard_budget``): the reference's margin sized per
frame from how far the camera has lately turned within one lead (the time from a camera's
capture to the display of the frame rendered for it, ``CameraUpdate.lead_ms``), at a sample
density lowered so that the reference never takes more than a budget of pixels.

A fixed band costs its pixels all the time and still leaves black edges after a turn faster
than it; this one is as narrow as the plain band while the camera is still, and on a fast
turn trades sample density (a coarser reference everywhere) for coverage.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rwarp.common.camera import Margin, guard_band_size
from rwarp.common.pose_prediction import PoseSample

# The span searched for the largest turn, in leads: frame ages vary around their median.
SPAN_SLACK = 1.25
# The band covers this times the largest turn seen: the cameras are sampled only as often as
# the client sends them, which misses the extremes of a swing.
TURN_SLACK = 1.25
MARGIN_STEP = 0.05  # margins round up to this, so the reference size changes seldom
MAX_MARGIN = 2.0  # guard_band_size's limit
MAX_HALF_FOV_DEG = 89.0  # the widened field of view stays below 178 degrees
MIN_DENSITY = 0.05  # rwarp.common.camera.guard_band's limit


def largest_turns(
    samples: Sequence[PoseSample], span_ms: float, tan_y: float, aspect: float
) -> tuple[float, float]:
    """How far, in radians, the view has swung past the display's edges sideways and up/down
    between two of ``samples`` (oldest first) at most ``span_ms`` apart: for each such pair,
    the display rays through one camera's image corners, seen from the other camera, reach
    ``atan(tangent)`` along each axis; the swing is that less the display's own half field
    (``atan(tan_y · aspect)``, ``atan(tan_y)``). Corners, not edges, because a turn about an
    axis the camera is tilted against (a yaw while looking down) also swings them up/down."""
    corners = np.array([[x * tan_y * aspect, y * tan_y, -1.0] for x in (-1, 1) for y in (-1, 1)])
    times = np.array([sample.time_ms for sample in samples])
    gaps = np.abs(times[None, :] - times[:, None])
    pairs = (gaps > 0.0) & (gaps <= span_ms)  # [one, other], both ways round
    if not pairs.any():
        return 0.0, 0.0
    # All pairs at once (24 cameras: 552 of them, on every camera update): one's corner rays
    # into the other's camera, one's camera -> world -> other's (rotations only: directions).
    rotations = np.stack([sample.view[:3, :3] for sample in samples])
    one, other = np.nonzero(pairs)
    rays = np.einsum("pab,pcb,kc->pka", rotations[other], rotations[one], corners)
    ahead = -rays[..., 2]
    if np.any(ahead <= 1e-9):  # a corner ray at or behind the other's image plane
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
    return min(steps * MARGIN_STEP, MAX_MARGIN)


def budget_density(width: int, height: int, margin: Margin, budget_pixels: float) -> float:
    """The sample density (1: the display's) at which a ``width`` x ``height`` display's
    reference with ``margin`` takes at most ``budget_pixels``."""
    band_width, band_height = guard_band_size(width, height, margin)
    return min(1.0, math.sqrt(budget_pixels / (band_width * band_height)))


def adaptive_band(
    samples: Sequence[PoseSample],
    lead_ms: float,
    fov_y_deg: float,
    width: int,
    height: int,
    min_margin: float,
    budget: float,
) -> tuple[tuple[float, float], float]:
    """((sideways, up/down margin), density) of the next reference: a band that covers
    ``TURN_SLACK`` times the largest turns within ``SPAN_SLACK`` leads, never narrower than
    ``min_margin`` (the plain band; all the history's turns count while ``lead_ms`` is 0,
    unmeasured), at the density that keeps it within ``budget`` times the
    plain band's pixels."""
    # Before the client has measured a lead, every turn in the history counts.
    tan_y = math.tan(math.radians(fov_y_deg) / 2.0)
    span = lead_ms * SPAN_SLACK if lead_ms > 0 else math.inf
    sideways, updown = largest_turns(samples, span, tan_y, width / height)
    margin = (
        max(min_margin, margin_for_turn(TURN_SLACK * sideways, tan_y * width / height)),
        max(min_margin, margin_for_turn(TURN_SLACK * updown, tan_y)),
    )
    plain_width, plain_height = guard_band_size(width, height, min_margin)
    density = budget_density(width, height, margin, budget * plain_width * plain_height)
    return margin, max(density, MIN_DENSITY)
