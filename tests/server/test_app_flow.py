"""Flow control on a real server (loopback): a still camera costs nothing after one exact
frame, a client that does not acknowledge gets no more than its window and stalls no one, and
forged acknowledgements close the session with 1007."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator

import pytest
from websockets.exceptions import ConnectionClosed

from rwarp.common.protocol import CloseCode, Frame, FrameAck, Unchanged
from tests.server.app_harness import Client, check_serves, look_at
from tests.server.test_render_supervision import metric
from tests.servers import TOKEN, ServerUnderTest

STILL = look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0))


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest(token=TOKEN) as running:
        yield running


def test_a_still_camera_gets_at_most_one_more_frame(server: ServerUnderTest) -> None:
    """30 cameras a second for 3 s at the view of the first frame: at most one more frame
    (the exact one, when the first was thinner), the rest are answered ``Unchanged``."""
    with Client(server.ws_url) as client:
        client.hello(codec="auto")
        client.camera(1, STILL)
        first = client.frame()
        frames, unchanged = [first], []
        end = time.monotonic() + 3.0
        seq = 1
        while time.monotonic() < end:
            seq += 1
            client.camera(seq, STILL)
            time.sleep(1 / 30)
            while True:
                try:
                    message = client.receive(timeout=0.0)
                except TimeoutError:
                    break
                if isinstance(message, Frame):
                    frames.append(message)
                    client.send(FrameAck(message.frame_number, decoded=True))
                elif isinstance(message, Unchanged):
                    unchanged.append(message)
        assert len(frames) <= 2, [f.payload.codec for f in frames]
        assert frames[-1].payload.codec == "lossless"  # the last one is exact for the view
        assert len(unchanged) >= 60  # the others were answered, naming that frame
        assert {u.frame_number for u in unchanged} == {frames[-1].frame_number}


def test_a_client_that_never_acknowledges_gets_only_its_window(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as silent:
        silent.hello()
        got = 0
        for seq in range(1, 40):
            silent.camera(seq, look_at((0.05 * seq, 4.0, 8.0), (0.0, 1.0, -1.0)))
            time.sleep(0.02)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            try:
                message = silent.receive(timeout=0.1)
            except TimeoutError:
                continue
            got += isinstance(message, Frame)
        assert got == 1  # no acknowledgement yet: a window of one frame
        check_serves(server)  # the others are served meanwhile


@pytest.mark.parametrize(
    ("ack", "reason"),
    [
        (FrameAck(9, True), "FrameAck.frame_number 9 was never sent (the newest frame sent: 0)"),
        (FrameAck(0, True, hold_ms=30_000.0), "FrameAck.hold_ms 30000 is longer than"),
    ],
)
def test_forged_acknowledgements_close_with_invalid_data(
    server: ServerUnderTest, ack: FrameAck, reason: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="rwarp.server")
    with Client(server.ws_url) as client:
        client.hello()
        client.camera(1, STILL)
        client.frame(ack=False)
        client.send(ack)
        code, close_reason, errors = client.closed()
    assert code == CloseCode.INVALID_DATA
    assert close_reason.startswith(reason[:60]) and errors[0].message.startswith(reason)
    ended = [r.getMessage() for r in caplog.records if "ended: 1007" in r.getMessage()]
    assert len(ended) == 1 and reason in ended[0]


def test_a_flood_of_acknowledgements_is_closed_at_the_first_surplus(
    server: ServerUnderTest,
) -> None:
    with Client(server.ws_url) as client:
        client.hello()
        client.camera(1, STILL)
        frame = client.frame(ack=False)
        with contextlib.suppress(ConnectionClosed):  # closed at the second
            for _ in range(50):
                client.send(FrameAck(frame.frame_number, True))
        code, close_reason, _ = client.closed()
    assert (code, close_reason) == (
        CloseCode.INVALID_DATA,
        f"FrameAck.frame_number {frame.frame_number} is acknowledged twice",
    )


def test_metrics_show_each_sessions_link_and_quality(server: ServerUnderTest) -> None:
    """``/metrics`` has the session's window, throughput estimate and quality while it runs,
    and counts its acknowledgements; its series go when it closes."""
    decoded_before = metric(server, "rwarp_frame_acks_total", decoded="true")
    with Client(server.ws_url) as client:
        welcome = client.hello(codec="lossy", quality=70)
        for seq in range(3):
            client.camera(seq, look_at((0.5 + 0.05 * seq, 4.0, 8.0), (0.0, 1.0, -1.0)))
            client.frame()
        client.ping()  # the last acknowledgement was read before this answer
        session = {"session": welcome.session_id}
        assert metric(server, "rwarp_session_quality", **session) == 70.0
        assert metric(server, "rwarp_session_window", **session) >= 1.0
        assert metric(server, "rwarp_session_link_mbps", **session) > 0.0
    assert metric(server, "rwarp_frame_acks_total", decoded="true") == decoded_before + 3
    server.wait_sessions(0)
    with pytest.raises(KeyError):
        metric(server, "rwarp_session_window", **session)
