"""``DelayProxy``: a websocket relay that holds each message for the network model of
``rwarp.harness.netsim`` on the wall clock (``docs/network-simulation.md``), in front of a
real ``rwarp serve``; the harness's ``--realtime`` mode and the tests run through it.
"""

from __future__ import annotations

import asyncio
import math
import random
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from typing import Any
from urllib.parse import urlsplit

import msgpack
from websockets.asyncio.client import connect
from websockets.asyncio.connection import Connection
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.typing import Data

from rwarp.common.protocol import CloseCode, Frame, MessageType, parse_server_message, serialize
from rwarp.harness.netsim import Link, NetworkProfile, frame_lost

BAD_GATEWAY = 1014  # close code of a proxy whose upstream does not answer


def message_type(data: bytes | str) -> int | None:
    """The ``"type"`` of a protocol message without decoding the rest (``None``: not one).

    The server writes ``"type"`` as the first key (``rwarp.common.protocol.serialize``); any other
    layout falls back to decoding the whole map.
    """
    if not isinstance(data, bytes) or not data:
        return None
    first = data[0]
    offset = 1 if 0x80 <= first <= 0x8F else 3 if first == 0xDE else 5 if first == 0xDF else 0
    key_end = offset + len(_TYPE_KEY)
    tag = data[key_end] if offset and len(data) > key_end else 0xFF
    if data[offset:key_end] == _TYPE_KEY and tag < 0x80:
        return tag  # a positive fixint: every MessageType
    try:
        body = msgpack.unpackb(data, raw=False)
    except Exception:  # msgpack raises many types for corrupt input
        return None
    value = body.get("type") if isinstance(body, dict) else None
    return value if isinstance(value, int) and not isinstance(value, bool) else None


_TYPE_KEY = msgpack.packb("type")


@dataclass
class LinkStats:
    """Counts of one direction of a ``DelayProxy``, over all its connections."""

    received: int = 0  # messages read from the sender
    received_bytes: int = 0
    delivered: int = 0  # messages written to the receiver
    delivered_bytes: int = 0
    dropped: int = 0  # FRAME messages lost (delivered damaged; down only)
    dropped_bytes: int = 0
    frames_received: int = 0  # FRAME messages among ``received``
    delay_ms_total: float = 0.0  # sum over delivered messages of (arrival - received)
    delay_ms_max: float = 0.0

    @property
    def delay_ms_mean(self) -> float:
        return self.delay_ms_total / self.delivered if self.delivered else math.nan


@dataclass
class ProxyStats:
    connections: int = 0
    up: LinkStats = field(default_factory=LinkStats)  # client -> server
    down: LinkStats = field(default_factory=LinkStats)  # server -> client

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready counts (for the harness report)."""
        values = asdict(self)
        for name in ("up", "down"):
            mean = getattr(self, name).delay_ms_mean
            values[name]["delay_ms_mean"] = None if math.isnan(mean) else mean
        return values


@dataclass(frozen=True)
class _Close:
    code: int
    reason: str


def _close_of(closed: ConnectionClosed) -> _Close:
    """The close to pass on for a connection the sender closed (or lost)."""
    if closed.rcvd is None:
        return _Close(CloseCode.INTERNAL_ERROR, "the peer's connection was lost")
    if closed.rcvd.code == 1005:  # a close frame without a code
        return _Close(CloseCode.NORMAL, "")
    return _Close(closed.rcvd.code, closed.rcvd.reason)


def damaged(message: Data) -> Data:
    """``message`` (a FRAME) with every blob of its payload cut to one byte: still a valid
    message, but one the client cannot decode."""
    frame = parse_server_message(message if isinstance(message, bytes) else message.encode())
    assert isinstance(frame, Frame)
    layers = {name: blob[:1] for name, blob in frame.payload.layers.items()}
    return serialize(replace(frame, payload=replace(frame.payload, layers=layers)))


class DelayProxy:
    """A websocket relay on 127.0.0.1 (free port) that applies ``profile`` to every message.

    Each connection to ``url`` opens one to ``upstream_url``; messages both ways are held
    until their ``delivery_time`` (per-direction FIFO queue, link and rng; the clock starts
    at 0 when the connection opens), server -> client FRAMEs are *lost* with probability
    ``profile.loss``: delivered with their payload damaged, so that the client acknowledges
    them undecoded (over TCP a frame cannot vanish, and a server that waits for every
    frame's acknowledgement must hear of it; the simulation counts loss the same way), and a
    close (code and reason) is passed on after the same delay.
    ``async with DelayProxy(url, profile) as proxy:`` or, from another thread,
    ``start()`` (returns ``url``) and ``stop()``; ``stats`` counts messages, bytes and drops.
    """

    def __init__(self, upstream_url: str, profile: NetworkProfile) -> None:
        self.upstream_url = upstream_url
        self.profile = profile
        self.stats = ProxyStats()
        self._changed = threading.Condition()
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self._thread_loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread_error: BaseException | None = None

    @property
    def url(self) -> str:
        if self._server is None:
            raise RuntimeError("the proxy is not running")
        port = self._server.sockets[0].getsockname()[1]
        return f"ws://127.0.0.1:{port}{urlsplit(self.upstream_url).path or '/'}"

    async def __aenter__(self) -> DelayProxy:
        if self._server is not None:
            raise RuntimeError("the proxy is already running")
        self._server = await serve(
            self._relay, "127.0.0.1", 0, max_size=None, compression=None, ping_interval=None
        )
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None

    def start(self, timeout_s: float = 10.0) -> str:
        """Run the proxy on its own event loop in a background thread; returns ``url``."""
        if self._thread is not None:
            raise RuntimeError("the proxy is already running")
        ready = threading.Event()
        self._thread = threading.Thread(
            target=lambda: asyncio.run(self._run_in_thread(ready)), name="delay-proxy", daemon=True
        )
        self._thread.start()
        if not ready.wait(timeout_s) or self._thread_error is not None:
            self.stop()
            raise RuntimeError(f"the proxy did not start: {self._thread_error!r}")
        return self.url

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close every relayed connection (1001) and end the background thread."""
        thread, loop, stop = self._thread, self._thread_loop, self._stop
        if thread is None:
            return
        if loop is not None and stop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stop.set)
        thread.join(timeout_s)
        self._thread = self._thread_loop = self._stop = None

    def __enter__(self) -> DelayProxy:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def wait_for(self, predicate: Callable[[ProxyStats], bool], timeout_s: float) -> bool:
        """Block until ``predicate(stats)`` holds (checked on every change); False on timeout."""
        with self._changed:
            return self._changed.wait_for(lambda: predicate(self.stats), timeout_s)

    async def _run_in_thread(self, ready: threading.Event) -> None:
        self._thread_loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        try:
            async with self:
                ready.set()
                await self._stop.wait()
        except Exception as error:  # reported by start(), never left unhandled in a thread
            self._thread_error = error
            ready.set()

    @contextmanager
    def _counting(self) -> Iterator[None]:
        """Around every change of ``stats``: wakes ``wait_for``."""
        with self._changed:
            yield
            self._changed.notify_all()

    async def _relay(self, client: ServerConnection) -> None:
        with self._counting():
            self.stats.connections += 1
        try:
            upstream = await connect(
                self.upstream_url, max_size=None, compression=None, ping_interval=None
            )
        except (OSError, InvalidHandshake, TimeoutError) as error:
            await client.close(BAD_GATEWAY, f"upstream: {error}"[:120])
            return
        loop = asyncio.get_running_loop()
        origin = loop.time()

        def clock() -> float:  # seconds since the connection opened: the profile's clock
            return loop.time() - origin

        loss_rng = self.profile.rng("loss")
        async with upstream:
            await asyncio.gather(
                self._pipe(client, upstream, Link(self.profile, "up"), self.stats.up, None, clock),
                self._pipe(
                    upstream, client, Link(self.profile, "down"), self.stats.down, loss_rng, clock
                ),
            )

    async def _pipe(
        self,
        source: Connection,
        target: Connection,
        link: Link,
        stats: LinkStats,
        loss_rng: random.Random | None,
        clock: Callable[[], float],
    ) -> None:
        """One direction: read, schedule, wait, write; ends with the close it passes on."""
        queue: asyncio.Queue[tuple[float, float, Data | _Close]] = asyncio.Queue()

        async def read() -> None:
            while True:
                try:
                    message = await source.recv()
                except ConnectionClosed as closed:
                    close = _close_of(closed)
                    now = clock()
                    queue.put_nowait((now, link.send(now, 2 + len(close.reason.encode())), close))
                    return
                now = clock()
                size = len(message) if isinstance(message, bytes) else len(message.encode())
                frame = loss_rng is not None and message_type(message) == MessageType.FRAME
                arrival = link.send(now, size)  # a lost frame was sent: it holds the link
                lost = frame and loss_rng is not None and frame_lost(self.profile, loss_rng)
                with self._counting():
                    stats.received += 1
                    stats.received_bytes += size
                    stats.frames_received += frame
                    stats.dropped += lost
                    stats.dropped_bytes += size if lost else 0
                queue.put_nowait((now, arrival, damaged(message) if lost else message))

        async def write() -> None:
            while True:
                sent, arrival, item = await queue.get()
                wait = arrival - clock()
                if wait > 0.0:
                    await asyncio.sleep(wait)
                if isinstance(item, _Close):
                    await target.close(item.code, item.reason)
                    return
                try:
                    await target.send(item)
                except ConnectionClosed:
                    return  # the receiver went away; its own close travels the other way
                size = len(item) if isinstance(item, bytes) else len(item.encode())
                delay_ms = (clock() - sent) * 1000.0
                with self._counting():
                    stats.delivered += 1
                    stats.delivered_bytes += size
                    stats.delay_ms_total += delay_ms
                    stats.delay_ms_max = max(stats.delay_ms_max, delay_ms)

        await asyncio.gather(read(), write())
