"""Flow control and the quality choice without a socket (server/stream_control.py): the window,
the throughput estimate on a modelled link, forged acknowledgements, and what ``auto`` picks."""

from __future__ import annotations

import math

import pytest

from rwarp.common.protocol import FrameAck
from rwarp.common.session_params import SessionParams
from rwarp.server.stream_control import (
    MAX_WINDOW,
    Choice,
    FeedbackError,
    StreamControl,
)

PARAMS = SessionParams(scene="thesis", width=320, height=180, guard_band=0.2, codec="auto")
PIXELS = 384 * 216


class Link:
    """One FIFO bottleneck of ``mbps`` with ``one_way_s`` of delay each way (the model of
    docs/network-simulation.md without jitter): when a frame's acknowledgement arrives."""

    def __init__(self, mbps: float, one_way_s: float) -> None:
        self.rate_bps, self.one_way_s = mbps * 1e6, one_way_s
        self.free_s = -math.inf

    def ack_time(self, sent_s: float, nbytes: int, hold_s: float) -> float:
        start = max(sent_s + self.one_way_s, self.free_s)
        self.free_s = start + 8.0 * nbytes / self.rate_bps
        return self.free_s + hold_s + self.one_way_s


def stream(
    control: StreamControl,
    link: Link,
    frame_bytes: int,
    render_s: float,
    frames: int,
    rtt_ms: float | None,
    hold_s: float = 0.0,
) -> float:
    """Send ``frames`` frames as the session does: a render of ``render_s`` starts when the
    window has room (one at a time); returns the time the last acknowledgement arrived."""
    now, render_done, number = 0.0, 0.0, 0
    acks: list[tuple[float, int]] = []  # (arrival, frame number), sorted
    while number < frames or acks:
        if number < frames and control.may_render(now) and render_done <= now:
            render_done = now + render_s
            control.rendered(render_s)
            control.sent(number, frame_bytes, PIXELS, "lossless", render_done)
            acks.append((link.ack_time(render_done, frame_bytes, hold_s), number))
            acks.sort()
            number += 1
            now = render_done
            continue
        if not acks:  # held back by max_mbps' pacing
            now = max(now, control.paced_until_s)
            continue
        arrival, acked = acks.pop(0)
        now = max(now, arrival)
        control.acked(FrameAck(acked, True, 1e3 * hold_s, rtt_ms), arrival)
    return now


def test_one_frame_in_flight_until_the_first_acknowledgement() -> None:
    control = StreamControl(PARAMS)
    assert control.window() == 1 and control.may_render(0.0)
    control.sent(0, 10_000, PIXELS, "lossy", 0.0)
    assert not control.may_render(0.0)
    control.acked(FrameAck(0, True, 1.0, 2.0), 0.05)
    assert control.in_flight == 0 and control.may_render(0.05)


@pytest.mark.parametrize(("mbps", "one_way_ms"), [(5.0, 0.0), (5.0, 25.0), (50.0, 10.0)])
def test_the_throughput_estimate_finds_the_bottleneck(mbps: float, one_way_ms: float) -> None:
    control = StreamControl(SessionParams(**{**vars(PARAMS), "codec": "lossless"}))
    link = Link(mbps, 1e-3 * one_way_ms)
    stream(control, link, 40_000, 0.01, 40, 2.0 * one_way_ms)
    estimate = control.throughput_bps()
    assert estimate == pytest.approx(mbps * 1e6, rel=0.03)


def test_a_round_trip_inflated_by_the_queue_does_not_inflate_the_estimate() -> None:
    """While frames queue behind each other the transfer is measured between acknowledgements:
    a round trip reported 40 ms too long (pings that waited behind frames) changes nothing."""
    estimates = []
    for reported_ms in (20.0, 60.0):
        control = StreamControl(SessionParams(**{**vars(PARAMS), "codec": "lossless"}))
        control._holds.clear()
        stream(control, Link(5.0, 0.01), 60_000, 0.005, 40, reported_ms)
        estimates.append(control.throughput_bps())
    assert estimates[0] == pytest.approx(5e6, rel=0.03)
    assert estimates[1] == pytest.approx(5e6, rel=0.03)


def test_the_window_covers_a_cycle_of_render_and_round_trip() -> None:
    """A fast link 25 ms away each way and a 20 ms render: a frame's cycle is 70 ms, so four
    frames are in flight and the renderer never waits; a bottleneck lets one frame queue."""
    control = StreamControl(SessionParams(**{**vars(PARAMS), "codec": "lossless"}))
    end = stream(control, Link(10_000.0, 0.025), 30_000, 0.02, 100, 50.0)
    assert control.window() == 4
    assert end == pytest.approx(100 * 0.02 + 0.05, rel=0.05)  # render-limited throughout
    thin = StreamControl(SessionParams(**{**vars(PARAMS), "codec": "lossless"}))
    stream(thin, Link(5.0, 0.025), 50_000, 0.02, 40, 50.0)  # 80 ms a frame on the link
    # cycle 20 + 80 + 50 ms at one frame per 80 ms: two frames in flight
    assert thin.window() == 2
    assert 1 <= thin.window() <= MAX_WINDOW


def test_forged_acknowledgements_are_refused() -> None:
    control = StreamControl(PARAMS)
    with pytest.raises(FeedbackError, match=r"frame_number 0 was never sent \(.*none yet\)"):
        control.acked(FrameAck(0, True), 0.0)
    control.sent(0, 1000, PIXELS, "lossy", 1.0)
    with pytest.raises(
        FeedbackError, match=r"frame_number 5 was never sent .*newest frame sent: 0"
    ):
        control.acked(FrameAck(5, True), 1.1)
    with pytest.raises(FeedbackError, match="hold_ms 500 is longer than the frame has been sent"):
        control.acked(FrameAck(0, True, 500.0), 1.1)
    control.acked(FrameAck(0, True, 50.0), 1.1)
    with pytest.raises(FeedbackError, match="frame_number 0 is acknowledged twice"):
        control.acked(FrameAck(0, True), 1.2)


@pytest.mark.parametrize(
    ("mbps", "expected"),
    [
        # 80 % of the link over 30 frames a second: 100 kB lossless frames fit from 30 Mbit/s
        (40.0, Choice("lossless", 100, 1.0)),
        # lossy 384x216 at its prior 2.0 bit/px is 20.7 kB: at 30 frames a second it fits
        # from 6.2 Mbit/s; below that it runs at the floor of 2.5 frames a second rather than
        # lose density, down to 0.52 Mbit/s
        (10.0, Choice("lossy", 90, 1.0)),
        (0.6, Choice("lossy", 90, 1.0)),
        # below, the densest lower density that fits at the floor: 0.75 takes 2.0 / 0.75
        # bit/px on 0.5625 of the pixels, 15.6 kB (0.39 Mbit/s); 0.5 takes 10.4 kB (0.26)
        (0.45, Choice("lossy", 90, 0.75)),
        (0.3, Choice("lossy", 90, 0.5)),
        (0.2, Choice("lossy", 90, 0.5)),  # nothing fits: the thinnest
    ],
)
def test_auto_picks_the_best_step_the_link_carries(mbps: float, expected: Choice) -> None:
    control = StreamControl(PARAMS)
    stream(control, Link(mbps, 0.001), 100_000, 0.01, 12, 2.0)  # 100 kB lossless frames
    assert control.choose() == expected
    assert control.choose(refine=True) == Choice("lossless", 100, 1.0)  # a still view


def test_auto_starts_thin_and_waits_for_a_clear_margin_to_step_up() -> None:
    control = StreamControl(PARAMS)
    assert control.choose() == Choice("lossy", 90, 1.0)  # nothing measured yet
    stream(control, Link(0.3, 0.001), 100_000, 0.01, 12, 2.0)
    assert control.choose() == Choice("lossy", 90, 0.5)
    # 0.45 Mbit/s: 0.75 (15.6 kB) fits 80 % of it at 2.5 frames a second, not 65 %: it waits
    stream(control, Link(0.45, 0.001), 100_000, 0.01, 12, 2.0)
    assert control.choose() == Choice("lossy", 90, 0.5)
    stream(control, Link(0.5, 0.001), 100_000, 0.01, 12, 2.0)  # 65 % of 0.5 Mbit/s: 16.3 kB
    assert control.choose() == Choice("lossy", 90, 0.75)


def test_a_fixed_codec_is_kept_and_max_mbps_bounds_auto() -> None:
    fixed = StreamControl(SessionParams(**{**vars(PARAMS), "codec": "lossy", "quality": 70}))
    assert fixed.choose() == Choice("lossy", 70, 1.0)
    bounded = StreamControl(SessionParams(**{**vars(PARAMS), "max_mbps": 5.0}))
    stream(bounded, Link(500.0, 0.001), 100_000, 0.01, 20, 2.0)
    assert bounded.choose().codec == "lossy"  # the link carries lossless, the bound does not
    # Pacing: a 100 kB frame at 5 Mbit/s holds the next render back by 160 ms.
    bounded.sent(20, 100_000, PIXELS, "lossy", 10.0)
    assert bounded.paced_until_s == pytest.approx(10.16)


def test_acknowledgements_held_up_in_pairs_do_not_inflate_the_estimate() -> None:
    """On a queue both directions share (a shaped loopback, an ADSL uplink behind the
    frames), the acknowledgement of every other frame waits behind the next frame and
    arrives just before the next one's: alone, one transfer looks twice as long and the next
    almost free. Frames of 30 kB back to back at 5 Mbit/s, each 48 ms on the link."""
    control = StreamControl(PARAMS)
    transfer_s = 30_000 * 8 / 5e6
    for number in range(24):
        control.sent(number, 30_000, PIXELS, "lossy", number * transfer_s - 0.010)
    for number in range(24):
        ready = (number + 1) * transfer_s
        if number % 2 == 0:  # held up until just before the next frame's acknowledgement
            ready += transfer_s - 0.001
        control.acked(FrameAck(number, True, 0.0, 2.0), ready)
    estimate = control.throughput_bps()
    assert estimate is not None and estimate == pytest.approx(5e6, rel=0.05)


def test_a_step_the_link_refused_is_held_and_held_longer_when_it_fails_again() -> None:
    """Small frames pass in a bottleneck's burst and make the link look fast; the lossless
    frame that estimate draws does not pass. The step is then held, not probed again at
    once: 2 s, doubled while it keeps failing within 5 s of being taken."""
    control = StreamControl(PARAMS)
    fast, slow = Link(100.0, 0.001), Link(2.0, 0.001)
    stream(control, slow, 20_000, 0.01, 12, 2.0)
    assert control.choose(now_s=0.0).codec == "lossy"
    stream(control, fast, 20_000, 0.01, 12, 2.0)  # the estimate says lossless fits
    assert control.choose(now_s=0.1).codec == "lossless"
    stream(control, slow, 100_000, 0.01, 12, 2.0)  # it did not
    assert control.choose(now_s=1.0).codec == "lossy"
    stream(control, fast, 20_000, 0.01, 12, 2.0)
    assert control.choose(now_s=2.9).codec == "lossy"  # held until 3.0
    assert control.choose(now_s=3.1).codec == "lossless"  # probed again
    stream(control, slow, 100_000, 0.01, 12, 2.0)
    assert control.choose(now_s=4.0).codec == "lossy"  # failed again: held 4 s
    stream(control, fast, 20_000, 0.01, 12, 2.0)
    assert control.choose(now_s=7.9).codec == "lossy"
    assert control.choose(now_s=8.1).codec == "lossless"
    # without times (a caller that keeps none) nothing is held
    free = StreamControl(PARAMS)
    stream(free, slow, 20_000, 0.01, 12, 2.0)
    free.choose()
    stream(free, fast, 20_000, 0.01, 12, 2.0)
    assert free.choose().codec == "lossless"
