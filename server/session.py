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
``max_pings_per_s`` and an outbox over its bounds (``server.connection_budget``) end the
session with 1008; other messages over ``OTHER_MESSAGES_PER_S`` are read more slowly, which
pushes back on the client through TCP. A message that does not parse ends the session with
the ``ProtocolError``'s close code, except a bad ``SessionSettings`` value, which (like a
camera the guard band cannot widen) is answered by an ``ErrorMessage`` while the session
goes on.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import time
from collections.abc import Iterator
from typing import Protocol

import msgpack
from starlette.websockets import WebSocket, WebSocketDisconnect

from rwarp.common.protocol import (
    MAX_SCENES,
    PROTOCOL_VERSION,
    CameraUpdate,
    CloseCode,
    ErrorMessage,
    Hello,
    Message,
    MessageType,
    Ping,
    Pong,
    ProtocolError,
    SessionSettings,
    Welcome,
    parse_client_message,
    serialize,
)
from rwarp.server.connection_budget import Outbox, OutboxFullError, TokenBucket
from rwarp.server.metrics import ServerMetrics
from rwarp.server.render_supervisor import RenderSupervisor
from rwarp.server.render_worker import RenderedFrame, RenderFailure
from rwarp.server.scene_catalog import BrokenSceneError, SceneCatalog, UnknownSceneError
from rwarp.server.session_config import SessionConfig, close_reason, frame_request
from rwarp.server.session_errors import ClientGoneError, SessionEndError, SettingsError
from rwarp.server.settings import ServerSettings

logger = logging.getLogger("rwarp.server")

# SessionSettings (and anything else that is neither a camera nor a PING) beyond this rate
# are read more slowly: each may make the render process look at a scene.
OTHER_MESSAGES_PER_S = 50.0
# Camera updates are validated at most this often per session (above any display's rate);
# the ones in between are superseded by the newest unparsed.
CAMERAS_PER_S = 240.0
# The closing ErrorMessage and close frame get this long; a client that does not read them
# is dropped by the websocket layer (``server.connection_timeouts``).
CLOSE_TIMEOUT_S = 2.0


class SessionHost(Protocol):
    """What a session needs of the hub that runs it (``server.hub.SessionHub``)."""

    settings: ServerSettings
    metrics: ServerMetrics
    worker: RenderSupervisor
    catalog: SceneCatalog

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
        self.config: SessionConfig | None = None
        self.admitted = False  # holds a session slot (its HELLO passed the token check)
        self.frames_sent = 0
        self._last_camera: CameraUpdate | None = None
        self._newest_camera: tuple[bytes, float] | None = None  # not parsed yet
        self._camera_ready = asyncio.Event()
        self._stop = asyncio.Event()
        self._wake = asyncio.Event()
        self._outbox = Outbox()
        ping_rate = hub.settings.max_pings_per_s
        self._pings = TokenBucket(ping_rate, 2.0 * ping_rate)
        self._others = TokenBucket(OTHER_MESSAGES_PER_S, 2.0 * OTHER_MESSAGES_PER_S)
        self._result: RenderedFrame | RenderFailure | None = None
        self._loop = asyncio.get_running_loop()
        self._client = (
            f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"
        )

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
            end = self._end_of(group)
        finally:
            self.hub.worker.close_session(self.id)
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

    def _end_of(self, group: ExceptionGroup) -> SessionEndError | None:
        errors = list(_leaves(group))
        for error in errors:
            if isinstance(error, SessionEndError):
                return error
        unexpected = [error for error in errors if not isinstance(error, ClientGoneError)]
        if not unexpected:
            return None
        logger.error("session %s failed", self.id, exc_info=unexpected[0])
        return SessionEndError(CloseCode.INTERNAL_ERROR, "internal server error")

    async def _watch_stop(self) -> None:
        await self._stop.wait()
        raise SessionEndError(CloseCode.GOING_AWAY, "server shutting down")

    async def _converse(self, tasks: asyncio.TaskGroup) -> None:
        hello = await self._receive_hello()
        self._check_token(hello)
        self.hub.admit(self)
        try:
            config = await self._checked(SessionConfig.from_hello(hello))
        except SettingsError as error:
            raise SessionEndError(error.code, error.message) from None
        self.config = config
        self.hub.worker.open_session(self.id, self._deliver_threadsafe)
        width, height = config.reference_size
        welcome = Welcome(
            version=PROTOCOL_VERSION,
            session_id=self.id,
            scene=config.scene,
            width=config.width,
            height=config.height,
            reference_width=width,
            reference_height=height,
            smooth_normals=config.smooth_normals,
            codec=config.codec,
            quality=config.quality,
            guard_band=config.guard_band,
            scenes=(await asyncio.to_thread(self.hub.catalog.names))[:MAX_SCENES],
        )
        await self._send(serialize(welcome))
        logger.info("session %s (%s) started: %s", self.id, self._client, config)
        tasks.create_task(self._send_loop())
        tasks.create_task(self._camera_loop())
        while True:
            data = await self._receive_bytes()
            await asyncio.sleep(0)  # a flooding client must not starve the other sessions
            if message_type(data) == MessageType.CAMERA:
                if self._newest_camera is not None:
                    self.hub.metrics.cameras.labels("superseded").inc()
                self._newest_camera = (data, time.perf_counter())
                self._camera_ready.set()
                continue
            message = self._parse(data)
            if message is not None:
                await self._handle(message)

    async def _receive_hello(self) -> Hello:
        timeout = self.hub.settings.hello_timeout_s
        try:
            async with asyncio.timeout(timeout):
                message = self._parse(await self._receive_bytes())
        except TimeoutError:
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"no HELLO within {timeout:g} s of connecting"
            ) from None
        if not isinstance(message, Hello):
            name = "an invalid SESSION_SETTINGS" if message is None else message.TYPE.name
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"the first message must be HELLO, got {name}"
            )
        return message

    def _check_token(self, hello: Hello) -> None:
        expected = self.hub.settings.token_bytes()
        if expected is None:
            return
        given = (hello.token or "").encode()
        if not hmac.compare_digest(given, expected):
            reason = "missing token" if hello.token is None else "wrong token"
            raise SessionEndError(CloseCode.POLICY_VIOLATION, reason)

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
        try:
            return parse_client_message(data)
        except ProtocolError as error:
            settings = error.message_type == MessageType.SETTINGS
            if settings and error.close_code == CloseCode.INVALID_DATA:
                self._post(ErrorMessage(int(CloseCode.INVALID_DATA), str(error)))
                return None
            raise SessionEndError(error.close_code, str(error)) from None

    async def _handle(self, message: Message) -> None:
        assert self.config is not None
        if isinstance(message, Ping):
            if self._pings.take() > 0.0:
                rate = self.hub.settings.max_pings_per_s
                raise SessionEndError(
                    CloseCode.POLICY_VIOLATION, f"more than {rate:g} PINGs a second"
                )
            self._post(Pong(message.client_time_ms, 1e3 * time.time()))
            return
        if (delay := self._others.take()) > 0.0:
            await asyncio.sleep(delay)
        if isinstance(message, SessionSettings):
            try:
                self.config = await self._checked(self.config.changed(message))
            except SettingsError as error:
                self._post(ErrorMessage(int(error.code), error.message))
                return
            if self._last_camera is not None:
                self._camera(self._last_camera, time.perf_counter())
        else:
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"{message.TYPE.name} is only valid as the first message"
            )

    async def _camera_loop(self) -> None:
        while True:
            await self._camera_ready.wait()
            self._camera_ready.clear()
            if self._newest_camera is None:
                continue
            (data, received_at), self._newest_camera = self._newest_camera, None
            message = self._parse(data)
            assert isinstance(message, CameraUpdate)  # its type was CAMERA and it parsed
            self.hub.metrics.cameras.labels("used").inc()
            self._camera(message, received_at)
            await asyncio.sleep(1.0 / CAMERAS_PER_S)

    def _camera(self, update: CameraUpdate, received_at: float) -> None:
        """Make ``update`` the newest render request (or answer why it cannot be rendered)."""
        assert self.config is not None
        try:
            request = frame_request(update, self.config, received_at)
        except ValueError as error:
            self._post(ErrorMessage(int(CloseCode.INVALID_DATA), f"CameraUpdate: {error}"))
            return
        self._last_camera = update
        self.hub.worker.submit(self.id, request)

    async def _checked(self, config: SessionConfig) -> SessionConfig:
        """``config`` if the server can run it (its scene loaded), else ``SettingsError``."""
        width, height = config.reference_size
        limit = self.hub.settings.max_pixels
        if width * height > limit:
            raise SettingsError(
                CloseCode.INVALID_DATA,
                f"resolution {config.width}x{config.height} with guard band {config.guard_band:g}"
                f" renders {width}x{height} pixels, more than this server's limit of {limit}",
            )
        if self._last_camera is not None:
            try:
                frame_request(self._last_camera, config, 0.0)
            except ValueError as error:
                raise SettingsError(CloseCode.INVALID_DATA, str(error)) from None
        await self._prepare_scene(config.scene)
        return config

    async def _prepare_scene(self, name: str) -> None:
        try:
            await self.hub.prepare_scene(name)
        except UnknownSceneError:
            raise SettingsError(
                CloseCode.INVALID_DATA, f"unknown scene {name!r} (GET /scenes lists them)"
            ) from None
        except BrokenSceneError as error:
            raise SettingsError(CloseCode.INVALID_DATA, str(error)) from None
        except TimeoutError:
            timeout = self.hub.settings.scene_timeout_s
            raise SettingsError(
                CloseCode.INTERNAL_ERROR, f"scene {name!r} was not ready within {timeout:g} s"
            ) from None
        except RuntimeError as error:  # the render process failed it (reason in the log)
            logger.error("session %s: scene %s could not be prepared: %s", self.id, name, error)
            raise SettingsError(
                CloseCode.INTERNAL_ERROR, f"scene {name!r} could not be prepared: {error}"
            ) from None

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
        self._result = result
        self._wake.set()

    async def _send_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._outbox:
                await self._send(self._outbox.popleft())
            result, self._result = self._result, None
            if isinstance(result, RenderFailure):
                raise SessionEndError(CloseCode.INTERNAL_ERROR, result.message)
            if result is not None:
                start = time.perf_counter()
                await self._send(result.data)
                self.hub.metrics.observe_send(len(result.data), time.perf_counter() - start)
                self.frames_sent += 1
                self.hub.worker.frame_sent(self.id)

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
