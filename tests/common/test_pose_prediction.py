"""Pose prediction (common/pose_prediction.py) against motions whose future is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwarp.common.camera import Camera
from rwarp.common.pose_prediction import MAX_LEAD_MS, MAX_TURN_DEG, PoseSample, predict_view

START = Camera.look_at((0.0, 2.0, 6.0), (0.0, 1.0, 0.0))


def turning(rate_deg_per_s: float, time_ms: float) -> Camera:
    return START.turned((0.0, 1.0, 0.0), math.radians(rate_deg_per_s * time_ms / 1e3))


def sliding(velocity: tuple[float, float, float], time_ms: float) -> Camera:
    return START.moved(np.array(velocity) * time_ms / 1e3)


def samples(pose_at, times: list[float]) -> list[PoseSample]:  # type: ignore[no-untyped-def]
    return [PoseSample(t, pose_at(t).view()) for t in times]


def every(step_ms: float, until_ms: float) -> list[float]:
    return [float(t) for t in np.arange(0.0, until_ms + 1e-9, step_ms)]


@pytest.mark.parametrize("rate", [20.0, -90.0, 126.0])
def test_a_steady_turn_is_continued_exactly(rate: float) -> None:
    known = samples(lambda t: turning(rate, t), every(33.3, 233.1))  # steady for 1.5 leads
    predicted = predict_view(known, 150.0)
    np.testing.assert_allclose(predicted, turning(rate, 383.1).view(), atol=1e-9)


def test_a_steady_slide_is_continued_exactly() -> None:
    known = samples(lambda t: sliding((1.0, 0.0, -0.5), t), every(40.0, 320.0))
    predicted = predict_view(known, 200.0)
    np.testing.assert_allclose(predicted, sliding((1.0, 0.0, -0.5), 520.0).view(), atol=1e-12)


def test_an_orbit_is_followed_within_its_curvature() -> None:
    def orbit(t: float) -> Camera:
        angle = math.radians(20.0 * t / 1e3)
        eye = (9.0 * math.sin(angle), 5.0, 9.0 * math.cos(angle) - 1.0)
        return Camera.look_at(eye, (0.0, 1.0, -1.0))

    known = samples(orbit, every(60.0, 300.0))
    predicted = Camera.from_view(predict_view(known, 200.0), 60.0)
    truth, stale = orbit(500.0), orbit(300.0)
    # The eye moves on from the last chord: off by about v w lead (lead + dt) / 2 = 0.029
    # (v = 3.1 units/s, w = 0.35 rad/s), against 0.62 for the stale pose.
    assert np.linalg.norm(predicted.eye - truth.eye) < 0.035
    assert np.linalg.norm(stale.eye - truth.eye) > 0.6
    assert np.degrees(np.arccos(min(1.0, predicted.forward @ truth.forward))) < 0.05


def test_a_stop_is_believed_at_once_and_a_start_once_it_lasts() -> None:
    stopped = samples(lambda t: turning(90.0, min(t, 280.0)), every(33.3, 333.0))
    np.testing.assert_array_equal(predict_view(stopped, 100.0), stopped[-1].view)
    starting = samples(lambda t: turning(90.0, max(t - 100.0, 0.0)), every(25.0, 200.0))
    np.testing.assert_array_equal(predict_view(starting, 100.0), starting[-1].view)
    going = samples(lambda t: turning(90.0, max(t - 100.0, 0.0)), every(25.0, 275.0))
    np.testing.assert_allclose(predict_view(going, 100.0), turning(90.0, 275.0).view(), atol=1e-9)


def test_a_turn_slowing_to_a_stop_is_predicted_to_stop_where_it_stops() -> None:
    # 90 deg/s slowing at a constant rate to a stop at 600 ms; seen until 500 ms and
    # predicted 200 ms on: it stops 100 ms in, where holding the last speed would turn on
    # by 3.2 degrees more.
    def angle(t: float) -> float:
        t = min(t, 600.0)
        return 90.0 * t / 1e3 - 0.5 * (90.0 / 600.0) * t * t / 1e3

    def slowing(t: float) -> Camera:
        return START.turned((0.0, 1.0, 0.0), math.radians(angle(t)))

    known = samples(slowing, every(50.0, 500.0))
    np.testing.assert_allclose(predict_view(known, 200.0), slowing(700.0).view(), atol=1e-9)


def test_a_stop_inside_the_last_step_is_not_overshot() -> None:
    # Steady at 60 deg/s, stopped a quarter into the last 66.7 ms step: that step's speed is a
    # quarter of the one before, so the motion had ended by the newest sample.
    known = samples(lambda t: turning(60.0, min(t, 483.3)), every(66.7, 533.6))
    np.testing.assert_array_equal(predict_view(known, 200.0), known[-1].view)


def test_an_oscillation_faster_than_the_lead_is_not_continued() -> None:
    # A 2.5 Hz head shake (reverses every 200 ms) seen 200 ms late: extrapolating it would
    # swing the wrong way, so the newest pose is kept.
    def shake(t: float) -> Camera:
        return START.turned((0.0, 1.0, 0.0), math.radians(8.0) * math.sin(2 * math.pi * t / 400.0))

    for end in (160.0, 260.0, 340.0, 430.0):
        known = samples(shake, every(30.0, end))
        np.testing.assert_array_equal(predict_view(known, 200.0), known[-1].view)


def test_the_lead_ramps_in_between_one_and_one_and_a_half_leads() -> None:
    known = samples(lambda t: sliding((1.0, 0.0, 0.0), t), every(25.0, 250.0))  # 1.25 leads
    eye = Camera.from_view(predict_view(known, 200.0), 60.0).eye
    assert eye[0] == pytest.approx(0.25 + 0.5 * 0.2)  # half the lead


def test_a_spike_is_not_believed_past_the_smaller_speed() -> None:
    # 10 deg/s, then one sample 20 times as far: the prediction turns at 10 deg/s.
    times = every(50.0, 500.0)
    angles = [0.01 * t for t in times[:-1]] + [0.01 * times[-2] + 10.0]
    known = [
        PoseSample(t, START.turned((0.0, 1.0, 0.0), math.radians(a)).view())
        for t, a in zip(times, angles, strict=True)
    ]
    predicted = predict_view(known, 100.0)
    expected = START.turned((0.0, 1.0, 0.0), math.radians(angles[-1] + 1.0)).view()
    np.testing.assert_allclose(predicted, expected, atol=1e-9)


def test_lead_and_turn_are_bounded() -> None:
    known = samples(lambda t: turning(500.0, t), every(50.0, 1600.0))
    far = predict_view(known, 5 * MAX_LEAD_MS)
    turn = far[:3, :3] @ known[-1].view[:3, :3].T
    turned = np.degrees(np.arccos(np.clip((np.trace(turn) - 1.0) / 2.0, -1.0, 1.0)))
    assert turned == pytest.approx(MAX_TURN_DEG, abs=1e-6)
    slide = samples(lambda t: sliding((1.0, 0.0, 0.0), t), every(50.0, 1600.0))
    capped = Camera.from_view(predict_view(slide, 5 * MAX_LEAD_MS), 60.0)
    assert capped.eye[0] == pytest.approx(1.6 + MAX_LEAD_MS / 1e3)
    for lead in (0.0, -50.0):
        np.testing.assert_array_equal(predict_view(slide, lead), slide[-1].view)
    np.testing.assert_array_equal(predict_view(slide[-1:], 100.0), slide[-1].view)
