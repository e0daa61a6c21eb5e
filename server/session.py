"""One client session: the websocket conversation, from HELLO to close.

Order on the wire: the client sends ``Hello``; the server checks the token (``hmac``, before
anything else), then takes a session slot (until then the connection is one of the hub's
pending ones), checks the settings and the scene, and answers ``Welcome`` or
``ErrorMessage`` plus a close. Then the client sends ``CameraUpdate``, ``SessionSettings``
and ``Ping`` at any time. Frames go out one at a time: the next render starts only after the
previous frame was written.

Three tasks run per session. The receive loop takes every message off the socket and yields
to the event loop after each; a camera update is only peeked at (its msgpack type) and kept
as the newest, so a flood of them costs one cheap unpack each (latest wins before the
validation, ~0.3 ms a camera, piles up). The camera loop validates the newest camera (at
most ``CAMERAS_PER_S`` a second) and makes it the session's render request at the render
process. The send loop writes ``Pong``
and recoverable ``ErrorMessage``s first, then the newest frame. PINGs over
``max_pings_per_s`` and an outbox over its bounds (``rwarp.server.connection_budget``) end the
session with 1008; other messages over ``OTHER_MESSAGES_PER_S`` are read more slowly, which
pushes back on the client through TCP. A message that does not parse ends the session with
the ``ProtocolError``'s close code, except a bad ``SessionSettings`` value, which (like a
camera the guard band cannot widen) is answered by an ``ErrorMessage`` while the session
goes on.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterator
from typing import Protocol

import msgpack
from starlette.websockets import WebSocket, WebSocketDisconnect

from rwarp.common.control_messages import ErrorMessage, FrameAck, Ping, Unchanged
from rwarp.common.latest import Latest
from rwarp.common.protocol import CameraUpdate, Hello, Message, serialize
from rwarp.common.protocol_checks import CloseCode, MessageType
from rwarp.common.session_params import SessionParams, SessionSettings
from rwarp.server.connection_budget import Outbox, OutboxFullError, TokenBucket
from rwarp.server.metrics import ServerMetrics, SessionLink
from rwarp.server.render_jobs import FrameRequest, RenderedFrame, Renderer, RenderFailure
from rwarp.server.scene_catalog import SceneCatalog
from rwarp.server.session_errors import ClientGoneError, SessionEndError, SettingsError
from rwarp.server.session_state import SessionLimits, SessionState, close_reason, end_of
from rwarp.server.settings import ServerSettings

logger = logging.getLogger("rwarp.server")

# SessionSettings (and anything else that is neither a camera nor a PING) beyond this rate
# are read more slowly: each may make the render process look at a scene.
OTHER_MESSAGES_PER_S = 50.0
# Camera updates are validated at most this often per session (above any display's rate);
# the ones in between are superseded by the newest unparsed.
CAMERAS_PER_S = 240.0
# The closing ErrorMessage and close frame get this long; a client that does not read them
# is dropped by the websocket layer (``rwarp.server.connection_timeouts``).
CLOSE_TIMEOUT_S = 2.0


class SessionHost(Protocol):
    """What a session needs of the hub that runs it (``rwarp.server.hub.SessionHub``)."""

    settings: ServerSettings
    metrics: ServerMetrics
    catalog: SceneCatalog

    @property
    def renderer(self) -> Renderer: ...

    def admit(self, session: Session) -> None: ...

    async def prepare_scene(self, name: str) -> None: ...


def message_type(data: bytes) -> int | None:
    """The ``type`` field of a msgpack map, without validating anything else."""
    try:
        body = msgpack.unpackb(data)
    except Exception:  # anything that is not msgpack: the full parse says why
        return None
    kind = body.get("type") if isinstance(body, dict) else None
    return kind if isinstance(kind, int) and not isinstance(kind, bool) else None


class Session:
    def __init__(self, websocket: WebSocket, hub: SessionHost, session_id: str) -> None:
        self.websocket = websocket
        self.hub = hub
        self.id = session_id
        settings = hub.settings
        self.state = SessionState(
            session_id,
            SessionLimits(
                settings.token_bytes(),
                settings.max_pixels,
                settings.max_pings_per_s,
                settings.scene_timeout_s,
            ),
        )
        self.admitted = False  # holds a session slot (its HELLO passed the token check)
        self.frames_sent = 0
        self._newest_camera = Latest[tuple[bytes, float]]()  # not parsed yet
        self._camera_ready = asyncio.Event()
        self._stop = asyncio.Event()
        self._wake = asyncio.Event()
        self._outbox = Outbox()
        ping_rate = hub.settings.max_pings_per_s
        self._pings = TokenBucket(ping_rate, 2.0 * ping_rate)
        self._others = TokenBucket(OTHER_MESSAGES_PER_S, 2.0 * OTHER_MESSAGES_PER_S)
        self._result = Latest[RenderedFrame | RenderFailure]()  # not sent yet
        self._unchanged = Latest[Unchanged]()  # the newest still camera's answer, not sent yet
        self._pump_timer: asyncio.TimerHandle | None = None
        self._loop = asyncio.get_running_loop()
        self._client = (
            f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"
        )

    def link(self) -> SessionLink | None:
        """Its flow control as ``/metrics`` shows it (None before the session runs)."""
        stream = self.state.stream
        if stream is None:
            return None
        estimate, choice = stream.estimate(), self.state.last_choice
        quality = None if choice is None else choice.quality
        return (self.id, estimate.mbps, estimate.rtt_ms, estimate.window, quality)

    def request_stop(self) -> None:
        """Close the session with ``GOING_AWAY`` (server shutdown)."""
        self._stop.set()

    async def run(self) -> None:
        end: SessionEndError | None = None
        try:
            async with asyncio.TaskGroup() as tasks:
                tasks.create_task(self._watch_stop())
                tasks.create_task(self._converse(tasks))
        except ExceptionGroup as group:
            end, unexpected = end_of(_leaves(group))
            if unexpected is not None:
                logger.error("session %s failed", self.id, exc_info=unexpected)
        finally:
            self.hub.renderer.close_session(self.id)
        logger.info(
            "session %s (%s) ended: %s after %d frame(s)",
            self.id,
            self._client,
            f"{end.code} {end.reason}" if end else "client left",
            self.frames_sent,
        )
        if end is not None:
            self.hub.metrics.closed(end.code)
            await self._close(end)

    async def _watch_stop(self) -> None:
        await self._stop.wait()
        raise SessionEndError(CloseCode.GOING_AWAY, "server shutting down")

    async def _converse(self, tasks: asyncio.TaskGroup) -> None:
        hello = await self._receive_hello()
        self.hub.admit(self)
        try:
            params = await self._checked(hello.session_params())
        except SettingsError as error:
            raise SessionEndError(error.code, error.message) from None
        self.hub.renderer.open_session(self.id, self._deliver_threadsafe)
        scenes = await asyncio.to_thread(self.hub.catalog.names)
        await self._send(serialize(self.state.start(params, scenes)))
        logger.info("session %s (%s) started: %s", self.id, self._client, params)
        tasks.create_task(self._send_loop())
        tasks.create_task(self._camera_loop())
        while True:
            data = await self._receive_bytes()
            await asyncio.sleep(0)  # a flooding client must not starve the other sessions
            if message_type(data) == MessageType.CAMERA:
                if self._newest_camera.put((data, time.perf_counter())):
                    self.hub.metrics.cameras.labels("superseded").inc()
                self._camera_ready.set()
                continue
            message = self._parse(data)
            if message is not None:
                await self._handle(message)

    async def _receive_hello(self) -> Hello:
        """The first message, a HELLO whose token passed; the session ends otherwise."""
        timeout = self.hub.settings.hello_timeout_s
        try:
            async with asyncio.timeout(timeout):
                data = await self._receive_bytes()
        except TimeoutError:
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"no HELLO within {timeout:g} s of connecting"
            ) from None
        return self.state.hello(data)

    async def _receive_bytes(self) -> bytes:
        event = await self.websocket.receive()
        if event["type"] == "websocket.disconnect":
            raise ClientGoneError
        data = event.get("bytes")
        if data is None:
            raise SessionEndError(
                CloseCode.UNSUPPORTED, "text messages are not part of the protocol (binary msgpack)"
            )
        return bytes(data)

    def _parse(self, data: bytes) -> Message | None:
        """The message in ``data``; None for a bad SessionSettings value (answered)."""
        message = self.state.parse(data)
        if isinstance(message, ErrorMessage):
            self._post(message)
            return None
        return message

    async def _handle(self, message: Message) -> None:
        if isinstance(message, Ping):
            self._post(self.state.ping(message, self._pings.take(), 1e3 * time.time()))
            return
        if isinstance(message, FrameAck):  # at most one per frame sent: no budget of its own
            self.hub.metrics.frame_acks.labels("true" if message.decoded else "false").inc()
            self.state.acked(message, time.perf_counter())
            self._pump()
            return
        if (delay := self._others.take()) > 0.0:
            await asyncio.sleep(delay)
        if not isinstance(message, SessionSettings):
            self.state.other(message)
            return
        try:
            params = await self._checked(self.state.settings(message))
        except SettingsError as error:
            self._post(ErrorMessage(int(error.code), error.message))
            return
        self.state.apply(params, time.perf_counter())
        self._pump()

    async def _camera_loop(self) -> None:
        while True:
            await self._camera_ready.wait()
            self._camera_ready.clear()
            newest = self._newest_camera.take()
            if newest is None:
                continue
            data, received_at = newest
            message = self._parse(data)
            assert isinstance(message, CameraUpdate)  # its type was CAMERA and it parsed
            self.hub.metrics.cameras.labels("used").inc()
            self._submit(self.state.camera(message, received_at))
            await asyncio.sleep(1.0 / CAMERAS_PER_S)

    def _submit(self, answer: ErrorMessage | None) -> None:
        """Answer a camera that cannot be rendered, or go on with it."""
        if answer is not None:
            self._post(answer)
        self._pump()

    def _pump(self) -> None:
        """Start the waiting camera's render if no render runs and its frame fits the window
        (or answer that nothing changed); when only ``max_mbps``' pacing holds it back, try
        again once that has passed."""
        now = time.perf_counter()
        answer: FrameRequest | Unchanged | None = self.state.next_request(now)
        if isinstance(answer, Unchanged):
            self._unchanged.put(answer)
            self._wake.set()
            return
        if answer is not None:
            self.hub.renderer.submit(self.id, answer)
            return
        stream = self.state.stream
        if self.state.wanted is None or stream is None or self._pump_timer is not None:
            return
        wait_s = stream.paced_until_s - now
        if wait_s > 0.0 and self.state.rendering is None:

            def again() -> None:
                self._pump_timer = None
                self._pump()

            self._pump_timer = self._loop.call_later(wait_s, again)

    async def _checked(self, params: SessionParams) -> SessionParams:
        """``params`` if the server can run them (its scene loaded), else ``SettingsError``."""
        self.state.check(params)
        try:
            await self.hub.prepare_scene(params.scene)
        except Exception as error:
            refusal = self.state.scene_refusal(params.scene, error)
            if refusal.code == CloseCode.INTERNAL_ERROR and not isinstance(error, TimeoutError):
                logger.error(
                    "session %s: scene %s could not be prepared: %s", self.id, params.scene, error
                )
            raise refusal from None
        return params

    def _post(self, message: Message) -> None:
        try:
            self._outbox.append(serialize(message))
        except OutboxFullError as error:
            raise SessionEndError(CloseCode.POLICY_VIOLATION, str(error)) from None
        self._wake.set()

    def _deliver_threadsafe(self, result: RenderedFrame | RenderFailure) -> None:
        """Called from another thread (the render process's reader) with each finished frame."""
        self._loop.call_soon_threadsafe(self._take_result, result)

    def _take_result(self, result: RenderedFrame | RenderFailure) -> None:
        self._result.put(result)
        self._wake.set()

    async def _send_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._outbox:
                await self._send(self._outbox.popleft())
            unchanged = self._unchanged.take()
            if unchanged is not None:
                await self._send(serialize(unchanged))
            result = self._result.take()
            if isinstance(result, RenderFailure):
                raise SessionEndError(CloseCode.INTERNAL_ERROR, result.message)
            if result is not None:
                start = time.perf_counter()
                self.state.sending(result, start)
                await self._send(result.data)
                self.hub.metrics.observe_send(len(result.data), time.perf_counter() - start)
                self.frames_sent += 1
                self.hub.renderer.frame_sent(self.id)
                self._pump()

    async def _send(self, data: bytes) -> None:
        try:
            await self.websocket.send_bytes(data)
        except (WebSocketDisconnect, RuntimeError, OSError):
            raise ClientGoneError from None

    async def _close(self, end: SessionEndError) -> None:
        """Send the reason as an ``ErrorMessage``, then the close frame (if the client is there)."""
        try:
            async with asyncio.timeout(CLOSE_TIMEOUT_S):
                await self.websocket.send_bytes(serialize(ErrorMessage(int(end.code), end.reason)))
                await self.websocket.close(int(end.code), close_reason(end.reason))
        except (WebSocketDisconnect, RuntimeError, OSError, TimeoutError):
            pass  # the client left first, or does not read


def _leaves(group: BaseExceptionGroup[BaseException]) -> Iterator[BaseException]:
    for error in group.exceptions:
        if isinstance(error, BaseExceptionGroup):
            yield from _leaves(error)
        else:
            yield error
