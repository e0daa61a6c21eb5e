"""The adaptive guard band (server/adaptive_guard.py) against geometry worked out by hand:
turns of known axis and angle, the band each margin covers by its tangents, and pixel counts
of the reference sizes ``guard_band`` gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwarp.common.camera import Camera, guard_band, guard_band_size
from rwarp.common.pose_prediction import PoseSample
from rwarp.server.adaptive_guard import (
    MARGIN_STEP,
    MAX_MARGIN,
    adaptive_band,
    budget_density,
    largest_turns,
    margin_for_turn,
)

LEVEL = Camera.look_at((0.0, 1.0, 5.0), (0.0, 1.0, 0.0), fov_y_deg=60.0)  # looks along -z


def samples(turn: tuple[float, float, float], degrees: list[float], dt_ms: float = 50.0):
    """The level camera turned by each of ``degrees`` about world axis ``turn``, dt apart."""
    return [
        PoseSample(i * dt_ms, LEVEL.turned(turn, math.radians(angle)).view())
        for i, angle in enumerate(degrees)
    ]


TAN_Y = math.tan(math.radians(30.0))  # LEVEL's 60 degrees
ASPECT = 16 / 9


def corner_swing(turn: float, along: float, across: float) -> float:
    """How far past the display's edge across a yaw (or pitch) of ``turn`` swings a corner of
    a level camera whose half-field tangents are ``along`` (the turn's axis of the image) and
    ``across``: the corner's ray leaves the image plane at azimuth atan(along) + turn, with
    its forward component shrunk from sqrt(1 + along^2) by cos of that."""
    forward = math.hypot(1.0, along) * math.cos(math.atan(along) + turn)
    return math.atan(across / forward) - math.atan(across)


def test_largest_turns_are_the_corners_swing_past_each_edge() -> None:
    tan_x = TAN_Y * ASPECT
    yaw = largest_turns(samples((0, 1, 0), [0, 4, 10, 3]), 1000.0, TAN_Y, ASPECT)
    # Sideways the corners swing by the turn itself; up/down only because they swing closer.
    assert yaw == pytest.approx((math.radians(10), corner_swing(math.radians(10), tan_x, TAN_Y)))
    pitch = largest_turns(samples((1, 0, 0), [0, -6, 2]), 1000.0, TAN_Y, ASPECT)
    assert pitch == pytest.approx((corner_swing(math.radians(8), TAN_Y, tan_x), math.radians(8)))
    roll = largest_turns(samples((0, 0, 1), [0, 5]), 1000.0, TAN_Y, ASPECT)
    assert roll[0] > 0 and roll[1] > 0  # swings the corners both ways
    behind = largest_turns(samples((0, 1, 0), [0, 150]), 1000.0, TAN_Y, ASPECT)
    assert behind == (math.pi / 2, math.pi / 2)


def test_only_pairs_within_the_span_count() -> None:
    poses = samples((0, 1, 0), [0, 2, 4, 6, 8], dt_ms=100.0)

    def sideways(span_ms: float) -> float:
        return largest_turns(poses, span_ms, TAN_Y, ASPECT)[0]

    assert sideways(150.0) == pytest.approx(math.radians(2))
    assert sideways(250.0) == pytest.approx(math.radians(4))
    assert sideways(math.inf) == pytest.approx(math.radians(8))
    assert largest_turns(poses[:1], math.inf, TAN_Y, ASPECT) == (0.0, 0.0)


@pytest.mark.parametrize("tangent", [0.3, math.tan(math.radians(30)), 1.0264])
@pytest.mark.parametrize("degrees", [0.5, 5.0, 16.0, 30.0])
def test_the_margin_is_the_smallest_step_that_covers_the_turn(
    tangent: float, degrees: float
) -> None:
    turn = math.radians(degrees)
    margin = margin_for_turn(turn, tangent)
    covered = math.atan((1 + margin) * tangent) - math.atan(tangent)
    if covered < turn - 1e-12:  # only past guard_band_size's widest band
        assert margin == MAX_MARGIN
        return
    assert margin <= MAX_MARGIN
    narrower = margin - MARGIN_STEP
    assert math.atan((1 + narrower) * tangent) - math.atan(tangent) < turn
    assert round(margin / MARGIN_STEP, 9).is_integer()


def test_the_density_keeps_the_reference_within_the_budget() -> None:
    display = Camera.look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0), fov_y_deg=60.0)
    plain = np.prod(guard_band_size(320, 180, 0.2))
    for margin in [(0.2, 0.2), (1.2, 0.3), (2.0, 2.0)]:
        density = budget_density(320, 180, margin, 1.5 * plain)
        wide, width, height = guard_band(display, 320, 180, margin, density)
        assert width * height <= 1.5 * plain
        full_width, full_height = guard_band_size(320, 180, margin)
        if density < 1.0:
            assert width * height > 0.97 * 1.5 * plain  # rounded down only
            # The same field at fewer pixels: the field of view is the full-density one's.
            assert wide.fov_y_deg == pytest.approx(
                guard_band(display, 320, 180, margin)[0].fov_y_deg
            )
        else:
            assert (width, height) == (full_width, full_height)


def test_a_still_camera_keeps_the_plain_band_and_a_swing_widens_it() -> None:
    still = samples((0, 1, 0), [0, 0, 0, 0])
    assert adaptive_band(still, 200.0, 60.0, 320, 180, 0.2, 1.5) == ((0.2, 0.2), 1.0)
    swing = samples((0, 1, 0), [0, 8, 0, -8, 0, 8], dt_ms=100.0)
    (sideways, updown), density = adaptive_band(swing, 160.0, 60.0, 320, 180, 0.2, 1.5)
    # 200 ms span (1.25 leads): the largest turn is 16 degrees, covered 1.25 times.
    tan_x = TAN_Y * 320 / 180
    turn = math.radians(16)
    assert sideways == margin_for_turn(1.25 * turn, tan_x)
    assert updown == margin_for_turn(1.25 * corner_swing(turn, tan_x, TAN_Y), TAN_Y)
    assert sideways > updown > 0.2
    assert density == budget_density(320, 180, (sideways, updown), 1.5 * 384 * 216) < 1.0
    # Before a lead is measured every turn in the history counts.
    unmeasured = adaptive_band(swing, 0.0, 60.0, 320, 180, 0.2, 1.5)
    assert unmeasured[0][0] == sideways
