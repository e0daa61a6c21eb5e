"""The client's network side: a websocket session in a background thread, off the render loop.

``Receiver`` runs an asyncio event loop in its own thread. It connects, sends ``Hello``,
then the newest camera only (``send_camera`` overwrites an unsent one), ``SessionSettings``
in order, and a ``Ping`` every ``ping_interval_s``. Received frames are decoded in a worker
thread, in order (``rwarp.client.decoding``), into the layout of the warp's textures, and each is
acknowledged (``FrameAck``) once decoded or found undecodable: the server keeps no more than
a window of unacknowledged frames in flight. ``Unchanged`` (the camera stood still) makes
the newest frame current as of the camera it answers (``rwarp.client.newest_frame``). The render
loop reads ``latest()`` (a lock-protected slot; it never waits on the network) and ``stats()``.

When the connection is lost the last frame stays in the slot, the state turns
``disconnected`` and the receiver reconnects with exponential backoff (``backoff_max_s``),
re-sending ``Hello`` (with every setting asked for so far) and the newest camera. A close that
retrying cannot fix (bad token, protocol error) ends in the ``refused`` state instead. Before
the first session, retries stop after ``connect_timeout_s`` (state ``failed``), and each new
cause of failure is reported once through ``notify`` (``rwarp.client.session_rules``).

All times are on the client's clock, ``rwarp.client.stats.now_ms()``. What one connection
sends and receives is ``rwarp.client.receiver_traffic``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import threading
import time
from collections.abc import Callable

import websockets

from rwarp.client.decoding import InOrderDecoder
from rwarp.client.decoding import ReceivedFrame as ReceivedFrame
from rwarp.client.newest_frame import NewestFrame
from rwarp.client.receiver_traffic import SessionTraffic
from rwarp.client.session_rules import (
    SILENCE_TIMEOUT_S,
    FirstConnection,
    RefusedError,
    ServerError,
    check_server_url,
    describe,
    until_stopped,
)
from rwarp.client.stats import (
    GAVE_UP_STATES,
    ConnectionState,
    RateMeter,
    ReceiverStats,
    RoundTrips,
    now_ms,
)
from rwarp.common.control_messages import Unchanged
from rwarp.common.latest import Latest
from rwarp.common.protocol import CameraUpdate, Hello, Welcome
from rwarp.common.protocol_checks import ProtocolError
from rwarp.common.session_params import SessionSettings

# What a connection attempt may fail with and be tried again.
RETRIED = (OSError, ServerError, ProtocolError, websockets.WebSocketException)


class Receiver(SessionTraffic):
    """A background websocket session that keeps the newest decoded frame for the renderer."""

    def __init__(
        self,
        url: str,
        hello: Hello,
        *,
        ping_interval_s: float = 0.5,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        rate_window_s: float = 1.0,
        handshake_timeout_s: float = 10.0,
        silence_timeout_s: float = SILENCE_TIMEOUT_S,
        connect_timeout_s: float | None = None,
        notify: Callable[[str], None] | None = None,
    ) -> None:
        """``connect_timeout_s``: give up when no session came up within it from ``start()``
        (``None``: retry for ever); ``notify`` is called on the receiver's thread with each
        start-up notice (a new cause of failed attempts)."""
        check_server_url(url)
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.notify = notify
        self.silence_timeout_s = silence_timeout_s
        self._session_rtt_ms = 0.0  # this connection's: its latest PONG's, else its Hello's
        self.ping_interval_s = ping_interval_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.handshake_timeout_s = handshake_timeout_s
        self._hello = hello  # the last Hello sent (the first: as given)
        self._asked: list[SessionSettings] = []  # settings asked for since that Hello
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._camera: CameraUpdate | None = None  # the newest, sent or not: a new session needs it
        self._unsent_camera = Latest[CameraUpdate]()
        self._settings: list[SessionSettings] = []
        self._newest = NewestFrame()
        self._rates = RateMeter(1e3 * rate_window_s)
        self._counts = collections.Counter[str]()
        self._state = ConnectionState.STOPPED
        self._round_trips = RoundTrips()
        self._decode_ms: float | None = None
        self._welcome: Welcome | None = None
        self._error: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None  # something to send
        self._stopping: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._decoding = InOrderDecoder()

    # --- the render thread's side -------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("the receiver is already running")
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="receiver")
        self._thread.daemon = True
        self._thread.start()
        ready.wait()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close the session and end the thread (the last frame stays readable)."""
        if self._thread is None:
            return
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stopping.set)
        self._thread.join(timeout_s)
        self._thread = None
        self._decoding.shutdown()
        self._set_state(ConnectionState.STOPPED)

    def __enter__(self) -> Receiver:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def send_camera(self, update: CameraUpdate) -> None:
        """Queue ``update`` to send; an older camera not yet sent is dropped."""
        with self._lock:
            if self._unsent_camera.put(update):
                self._counts["cameras_dropped"] += 1
            self._camera = update
        self._wake_sender()

    def send_settings(self, settings: SessionSettings) -> None:
        """Ask the server for new session settings; they also hold for later reconnects.

        A setting the server refuses (an ``ErrorMessage`` while the session goes on) is
        taken to be the newest one asked for, and a reconnect no longer asks for it.
        """
        with self._lock:
            self._asked.append(settings)
            self._settings.append(settings)
        self._wake_sender()

    def latest(self) -> ReceivedFrame | None:
        with self._lock:
            return self._newest.frame

    def stats(self) -> ReceiverStats:
        with self._lock:
            frames_per_s, bytes_per_s = self._rates.rates(now_ms())
            return ReceiverStats(
                state=self._state,
                rtt_ms=self._round_trips.latest_ms,
                min_rtt_ms=self._round_trips.smallest_ms(),
                mbit_per_s=8.0 * bytes_per_s / 1e6,
                frames_per_s=frames_per_s,
                decode_ms=self._decode_ms,
                frames_received=self._counts["frames_received"],
                frames_decoded=self._counts["frames_decoded"],
                frames_undecoded=self._counts["frames_undecoded"],
                bytes_received=self._counts["bytes_received"],
                cameras_sent=self._counts["cameras_sent"],
                cameras_dropped=self._counts["cameras_dropped"],
                connections=self._counts["connections"],
                welcome=self._welcome,
                error=self._error,
            )

    def camera_time_ms(self, frame: ReceivedFrame) -> float:
        """The client time of the newest camera ``frame`` is exact for (``NewestFrame``)."""
        with self._lock:
            return self._newest.camera_time_ms(frame)

    def unchanged(self) -> Unchanged | None:
        """The newest ``Unchanged`` answer if it names the newest decoded frame."""
        with self._lock:
            return self._newest.unchanged()

    def wait_for(
        self, condition: str, timeout_s: float, after: int = 0, seq: int | None = None
    ) -> bool:
        """Block until ``condition`` holds, ``timeout_s`` passes or the receiver gives up
        (refused, failed); returns whether it holds. For start-up and tests.

        ``condition``: ``"frame"`` (a frame numbered above ``after`` was decoded, or, given
        ``seq``, camera ``seq`` was answered ``Unchanged``) or a ``ConnectionState`` value.
        The render loop itself never calls this.
        """

        def holds() -> bool:
            if condition == "frame":
                if seq is not None and self._newest.answers(seq):
                    return True
                frame = self._newest.frame
                return frame is not None and frame.number > after
            return self._state == condition

        with self._changed:
            self._changed.wait_for(lambda: holds() or self._state in GAVE_UP_STATES, timeout_s)
            return holds()

    # --- the receiver thread --------------------------------------------------------------

    def _set_state(self, state: ConnectionState, error: str | None = None) -> None:
        with self._changed:
            self._state = state
            if error is not None:
                self._error = error
            self._changed.notify_all()

    def _wake_sender(self) -> None:
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed in between
                loop.call_soon_threadsafe(wake.set)

    def _run(self, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._wake, self._stopping = asyncio.Event(), asyncio.Event()
        ready.set()
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _main(self) -> None:
        assert self._stopping is not None
        delay = self.backoff_initial_s
        first = FirstConnection(self.url, self.connect_timeout_s, time.monotonic())
        while not self._stopping.is_set():
            self._set_state(ConnectionState.CONNECTING)
            connections = self._counts["connections"]
            open_timeout = self.handshake_timeout_s
            if connections == 0:
                open_timeout = first.open_timeout_s(open_timeout, time.monotonic())
            try:
                await until_stopped(self._stopping, self._session(open_timeout))
            except RefusedError as error:
                self._set_state(ConnectionState.REFUSED, str(error))
                return
            except RETRIED as error:
                self._set_state(ConnectionState.DISCONNECTED, describe(error))
                if self._counts["connections"] == 0 and self._give_up(first, error):
                    return
            else:
                self._set_state(ConnectionState.DISCONNECTED)
            wait = delay
            if self._counts["connections"] > connections:
                wait = delay = self.backoff_initial_s  # it was up: retry soon
            elif self._counts["connections"] == 0:
                wait = first.wait_s(delay, time.monotonic())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), wait)
            delay = min(2.0 * delay, self.backoff_max_s)

    def _give_up(self, first: FirstConnection, error: BaseException) -> bool:
        """Before the first session: report a new cause once; ``True`` past the deadline."""
        if first.failed(error, time.monotonic()):
            self._set_state(ConnectionState.FAILED, first.gave_up())
            return True
        notice = first.notice()
        if notice is not None and self.notify is not None:
            self.notify(notice)
        return False
