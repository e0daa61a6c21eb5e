"""The adaptive guard band (server/adaptive_guard.py) against geometry worked out by hand:
turns of known axis and angle, the band each margin covers by its tangents, and pixel counts
of the reference sizes ``guard_band`` gives."""

from __future__ import annotations

import math

import pytest

from rwarp.common.camera import Camera, guard_band_size
from rwarp.common.pose_prediction import PoseSample
from rwarp.server.adaptive_guard import (
    MARGIN_STEP,
    MAX_MARGIN,
    adaptive_band,
    largest_misses,
    largest_turns,
    margin_for_turn,
    warming_up,
    widest_even_margin,
    within_budget,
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


PLAIN = 384 * 216  # 320x180 with the 0.2 band


def pixels(margin: tuple[float, float] | float) -> int:
    width, height = guard_band_size(320, 180, margin)
    return width * height


def test_a_band_over_the_budget_shrinks_both_margins_by_one_factor() -> None:
    assert within_budget(320, 180, (0.6, 0.3), 0.2, 2.0 * PLAIN) == (0.6, 0.3)  # fits
    sideways, updown = within_budget(320, 180, (1.8, 0.6), 0.2, 1.5 * PLAIN)
    assert pixels((sideways, updown)) <= 1.5 * PLAIN
    for value in (sideways, updown):
        assert round(value / MARGIN_STEP, 9).is_integer()
    # The excess over the plain band keeps its proportion (4 : 1), up to the rounding down.
    assert (sideways - 0.2) / 1.6 == pytest.approx((updown - 0.2) / 0.4, abs=0.15)
    assert sideways > 0.2 and pixels((sideways + MARGIN_STEP, updown)) > 1.5 * PLAIN * 0.97
    # A budget below the plain band leaves the plain band.
    assert within_budget(320, 180, (1.0, 1.0), 0.2, 0.5 * PLAIN) == (0.2, 0.2)


def test_the_widest_even_margin_within_a_budget() -> None:
    # 0.65: 528 x 298 = 157,344 <= 165,888; 0.7: 544 x 306 = 166,464 > 165,888.
    assert widest_even_margin(320, 180, 0.2, 2.0 * PLAIN) == 0.65
    assert widest_even_margin(320, 180, 0.2, PLAIN) == 0.2
    assert widest_even_margin(320, 180, 0.2, 100.0 * PLAIN) == MAX_MARGIN


def test_a_young_history_is_warming_up() -> None:
    poses = samples((0, 1, 0), [0, 1, 2, 3, 4], dt_ms=50.0)  # spans 200 ms
    assert warming_up(poses, 100.0, capacity=24)  # < 250 ms
    assert not warming_up(poses[:5] + samples((0, 1, 0), [0], 100.0)[:0], 100.0, capacity=5)
    longer = samples((0, 1, 0), [0] * 7, dt_ms=50.0)  # spans 300 ms
    assert not warming_up(longer, 250.0, capacity=24)
    assert warming_up(longer, 500.0, capacity=24)  # 1.25 leads of 400 ms not yet seen


def test_a_prediction_that_follows_a_steady_turn_misses_only_the_spread_of_ages() -> None:
    """Each reference rendered for the pose 200 ms on, shown 160..250 ms later: a prediction
    that is right leaves only the spread of the frames' ages to cover (one camera either
    side: 3 degrees); rendering where each camera was leaves the whole turn."""
    degrees = [3.0 * i for i in range(24)]  # 90 deg/s, one camera every 33 1/3 ms
    shown = samples((0, 1, 0), degrees, dt_ms=100.0 / 3.0)
    right = [
        PoseSample(pose.time_ms, LEVEL.turned((0, 1, 0), math.radians(angle + 18.0)).view())
        for pose, angle in zip(shown, degrees, strict=True)
    ]
    sideways, updown = largest_misses(shown, right, 200.0, TAN_Y, ASPECT)
    assert sideways == pytest.approx(math.radians(3.0))
    assert updown == pytest.approx(corner_swing(math.radians(3.0), TAN_Y * ASPECT, TAN_Y))
    # Rendered where each camera was (no prediction): shown up to 7 cameras (233 ms) later.
    sideways, _ = largest_misses(shown, shown, 200.0, TAN_Y, ASPECT)
    assert sideways == pytest.approx(math.radians(21.0))
    assert largest_misses(shown[:2], shown[:2], 200.0, TAN_Y, ASPECT) == (0.0, 0.0)


def test_a_still_camera_keeps_the_plain_band_and_a_swing_widens_it() -> None:
    still = samples((0, 1, 0), [0] * 8)  # 350 ms: past the warm-up
    assert adaptive_band(still, 200.0, 60.0, 320, 180, 0.2, 2.0, 24) == (0.2, 0.2)
    assert adaptive_band(still[:3], 200.0, 60.0, 320, 180, 0.2, 2.0, 24) == (0.65, 0.65)
    swing = samples((0, 1, 0), [0, 8, 0, -8, 0, 8], dt_ms=100.0)
    sideways, updown = adaptive_band(swing, 160.0, 60.0, 320, 180, 0.2, 4.0, 24)
    # 200 ms span (1.25 leads): the largest turn is 16 degrees, covered 1.25 times.
    tan_x = TAN_Y * 320 / 180
    turn = math.radians(16)
    assert sideways == margin_for_turn(1.25 * turn, tan_x)
    assert updown == margin_for_turn(1.25 * corner_swing(turn, tan_x, TAN_Y), TAN_Y)
    assert sideways > updown > 0.2
    # Within a smaller budget: the widest that fits, at the display's density.
    assert pixels(adaptive_band(swing, 160.0, 60.0, 320, 180, 0.2, 1.5, 24)) <= 1.5 * PLAIN
    # Before a lead is measured every turn in the history counts, and the history is young
    # however long it is (until it fills): at least the widest even band within the budget.
    unmeasured = adaptive_band(swing, 0.0, 60.0, 320, 180, 0.2, 4.0, 24)
    even = widest_even_margin(320, 180, 0.2, 4.0 * PLAIN)
    assert even > sideways
    assert unmeasured == within_budget(320, 180, (even, even), 0.2, 4.0 * PLAIN) == (even, even)
    assert adaptive_band(swing, 0.0, 60.0, 320, 180, 0.2, 4.0, 6) == (sideways, updown)  # full
