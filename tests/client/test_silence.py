"""A server that stops answering is left within seconds, and one that is only slow is not:
a hung real server (SIGSTOP), a link with a long round trip, and a slow link whose large
frames take longer to cross than the silence timeout."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Coroutine, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

from rwarp.client.display import camera_update
from rwarp.client.session_rules import SILENCE_ROUND_TRIPS, SILENCE_TIMEOUT_S
from rwarp.client.stats import ConnectionState
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.proxy import DelayProxy
from tests.client.test_receiver import START, WAIT_S, options
from tests.servers import TOKEN, ServerUnderTest, served_process

T = TypeVar("T")


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest() as live:
        yield live


def test_a_hung_server_is_left_and_reconnected_when_it_answers(tmp_path: Path) -> None:
    """A server process that stops (SIGSTOP: its kernel still holds the connection open and
    would complete new ones) sends nothing: the receiver takes it for gone after
    ``SILENCE_TIMEOUT_S`` with the default settings, not after a keepalive of 10 s or more,
    and comes back once it answers again."""
    with served_process(tmp_path / "serve.log") as (port, process):
        url = f"ws://127.0.0.1:{port}/ws"
        receiver = options(url, token=TOKEN).receiver()
        receiver.backoff_initial_s = receiver.backoff_max_s = 1.0  # long enough to see
        receiver.start()
        try:
            assert receiver.wait_for(ConnectionState.CONNECTED, WAIT_S), receiver.stats()
            receiver.send_camera(camera_update(1, START))
            assert receiver.wait_for("frame", WAIT_S)
            os.kill(process.pid, signal.SIGSTOP)
            hung = time.monotonic()
            try:
                assert receiver.wait_for(ConnectionState.DISCONNECTED, 4.0 * SILENCE_TIMEOUT_S)
                noticed_s = time.monotonic() - hung
                error = receiver.stats().error
            finally:
                os.kill(process.pid, signal.SIGCONT)
            assert error is not None and "has not answered for" in error
            assert noticed_s >= SILENCE_TIMEOUT_S - 0.5  # (not something else that failed)
            assert receiver.wait_for(ConnectionState.CONNECTED, WAIT_S), receiver.stats()
            stats = receiver.stats()
        finally:
            receiver.stop()
    assert stats.connections == 2


def test_a_link_slower_than_the_silence_timeout_is_not_taken_for_a_hung_server(
    server: ServerUnderTest,
) -> None:
    """A round trip of 2 s (over ``SILENCE_TIMEOUT_S``): the first PONG comes later than the
    silence timeout after the Welcome, yet the session stays (the bound grows to round
    trips of the link: the Hello's, then the PONGs')."""
    one_way_ms = 1000.0
    assert 2e-3 * one_way_ms > SILENCE_TIMEOUT_S and SILENCE_ROUND_TRIPS >= 1.0
    with DelayProxy(server.ws_url, NetworkProfile(latency_ms=one_way_ms)) as proxy:
        receiver = options(proxy.url).receiver()
        receiver.start()
        try:
            assert receiver.wait_for(ConnectionState.CONNECTED, WAIT_S), receiver.stats()
            receiver.send_camera(camera_update(1, START))
            assert receiver.wait_for("frame", WAIT_S)
            time.sleep(3.0 * SILENCE_TIMEOUT_S)  # a PONG every 0.5 s, each 2 s late
            stats = receiver.stats()
        finally:
            receiver.stop()
    assert stats.connections == 1 and stats.state == ConnectionState.CONNECTED, stats


class ThrottledRelay:
    """A TCP relay (in a thread) whose server-to-client direction carries ``bits_per_s`` in
    segments, as a real bottleneck does: a large frame's bytes trickle in, and the PONGs
    sent after it wait behind it."""

    SEGMENT = 1460

    def __init__(self, upstream_port: int, bits_per_s: float) -> None:
        self.upstream_port, self.bits_per_s = upstream_port, bits_per_s
        self.loop = asyncio.new_event_loop()
        self.port = 0
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def __enter__(self) -> ThrottledRelay:
        self._thread.start()
        self._server = self._run(asyncio.start_server(self._relay, "127.0.0.1", 0))
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._run(self._close())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()

    def _run(self, job: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(job, self.loop).result(10)

    async def _close(self) -> None:
        assert self._server is not None
        self._server.close()
        for writer in self._writers:
            writer.close()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await self._server.wait_closed()

    async def _relay(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        self._writers += [writer, up_writer]

        async def pipe(
            source: asyncio.StreamReader, sink: asyncio.StreamWriter, rate: float
        ) -> None:
            while data := await source.read(self.SEGMENT):
                sink.write(data)
                await sink.drain()
                if rate:
                    await asyncio.sleep(8.0 * len(data) / rate)
            sink.close()

        await asyncio.gather(
            pipe(reader, up_writer, 0.0),
            pipe(up_reader, writer, self.bits_per_s),
            return_exceptions=True,
        )


def test_a_frame_slower_to_cross_than_the_silence_timeout_keeps_the_session(
    server: ServerUnderTest,
) -> None:
    """A lossless 320x180 frame (about 120 kB) at 250 kbit/s takes about 4 s to cross, more than
    twice the silence timeout, and nothing else comes meanwhile; the bytes arriving are what
    keeps the server heard (counting whole messages, the session was dropped before its
    first frame had crossed, again and again)."""
    from dataclasses import replace

    with ThrottledRelay(server.port, 250e3) as relay:
        url = f"ws://127.0.0.1:{relay.port}/ws"
        client = options(url)
        session = replace(client.session, width=320, height=180, codec="lossless")
        client = replace(client, session=session)
        receiver = client.receiver()
        receiver.start()
        try:
            assert receiver.wait_for(ConnectionState.CONNECTED, WAIT_S), receiver.stats()
            receiver.send_camera(camera_update(1, START))
            assert receiver.wait_for("frame", WAIT_S), receiver.stats()
            stats = receiver.stats()
        finally:
            receiver.stop()
    assert stats.connections == 1, stats
    assert 8.0 * stats.bytes_received / 250e3 > 2.0 * SILENCE_TIMEOUT_S  # took that long
