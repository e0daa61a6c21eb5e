"""The harness's event simulation: which camera the server renders when, what arrives, what the
display shows, and the stream's flow control as the simulated server applies it."""

from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from rwarp.harness.defaults import HARNESS_SESSION
from rwarp.harness.events import camera_arrivals, shown_reference, simulate
from rwarp.harness.netsim import NetworkProfile
from rwarp.server.stream_control import MAX_WINDOW, Choice

LOSSLESS = replace(HARNESS_SESSION, codec="lossless")
HZ = 60.0


def test_event_simulation_renders_the_newest_camera_and_shows_the_newest_arrival() -> None:
    profile = NetworkProfile(latency_ms=40.0, loss=0.2, seed=3)
    frames = 60
    rendered: list[int] = []

    def render(frame: int, choice: Choice) -> tuple[float, int, int]:
        rendered.append(frame)
        return 0.05, 10_000, 1000

    references = list(simulate(profile, frames, HZ, render, LOSSLESS))
    assert [r.camera_frame for r in references] == rendered
    # the start-up frame: shown at 0 and acknowledged then, 40 + 40 ms after it was sent
    first = references[0]
    assert (first.index, first.camera_frame, first.arrival_s) == (0, 0, 0.0)
    assert first.sent_s == pytest.approx(-0.08) and first.start_s == pytest.approx(-0.13)
    assert (first.nbytes, first.choice) == (10_000, Choice("lossless", 100))
    # One at a time, each at the newest camera there when the server was free.
    arrivals = camera_arrivals(profile, frames, HZ)
    for earlier, later in itertools.pairwise(references):
        assert later.start_s >= earlier.sent_s - 1e-12
        assert later.camera_frame > earlier.camera_frame
        assert arrivals[later.camera_frame] <= later.start_s  # the camera had arrived
        if later.camera_frame + 1 < frames:
            assert arrivals[later.camera_frame + 1] >= later.start_s  # and no newer one
    arrived = [r.arrival_s for r in references if r.arrival_s is not None]
    assert arrived == sorted(arrived)
    assert any(r.arrival_s is None for r in references)  # loss 0.2 drops some
    for k in range(frames):
        shown = shown_reference(references, k / HZ)
        assert shown.arrival_s is not None and shown.arrival_s <= k / HZ
        assert shown.camera_frame <= k


def test_the_simulated_server_keeps_no_more_than_its_window_in_flight() -> None:
    """5 Mbit/s and 60 kB frames (96 ms each on the link), rendered in 20 ms: without flow
    control the frames queue and their age grows; with it, they are rendered only when the
    window has room, so each waits for at most about one frame ahead of it."""
    profile = NetworkProfile(latency_ms=25.0, bandwidth_mbps=5.0)
    references = list(
        simulate(profile, 180, HZ, lambda frame, choice: (0.02, 60_000, 384 * 216), LOSSLESS)
    )[1:]
    transfer_s = 60_000 * 8 / 5e6
    for reference in references:
        assert reference.arrival_s is not None
        in_flight = [
            r
            for r in references
            if r.sent_s <= reference.sent_s
            and r.arrival_s is not None
            # acknowledged once its acknowledgement is back up the link (25 ms)
            and r.arrival_s + 0.025 > reference.sent_s
        ]
        assert len(in_flight) <= MAX_WINDOW
        assert reference.arrival_s - reference.sent_s <= 0.025 + 2 * transfer_s + 1e-9
    ages = [r.arrival_s - r.camera_frame / HZ for r in references if r.arrival_s is not None]
    third = len(ages) // 3
    assert max(ages[-third:]) <= max(ages[:third]) + 0.01  # not growing
    assert len(references) >= 0.9 * 3.0 / transfer_s - 2  # and the link stays busy


def test_a_still_view_gets_one_best_reference_and_then_none() -> None:
    """Frames 30 on show one view: auto starts thin; the first reference of the still view is
    chosen for the link, then it is refined once at the best step, and nothing more."""
    profile = NetworkProfile(latency_ms=10.0, bandwidth_mbps=10.0)
    references = list(
        simulate(
            profile,
            120,
            HZ,
            lambda frame, choice: (0.01, 10_000, 1000),
            replace(HARNESS_SESSION, codec="auto"),
            lambda a, b: min(a, 30) == min(b, 30),
        )
    )
    still = [r for r in references if r.camera_frame >= 30]
    assert len(still) == 2 and still[-1].choice == Choice("lossless", 100, 1.0)
    assert still[0].choice != still[-1].choice
    assert references[0].choice is not None and references[0].choice.codec == "lossy"
