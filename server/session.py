"""One client session: the websocket conversation, from HELLO to close.

Order on the wire: the client sends ``Hello``; the server checks the token (``hmac``, before
anything else), the settings and the scene, and answers ``Welcome`` or ``ErrorMessage`` plus
a close. Then the client sends ``CameraUpdate``, ``SessionSettings`` and ``Ping`` at any time.
Every camera update becomes the session's newest render request at the render thread (an
older one still waiting is dropped); a settings change re-renders the last camera. Frames go
out one at a time: the next render starts only after the previous frame was written.

Two tasks run per session: the receive loop (parse, validate, hand over; it never waits on a
render or a send) and the send loop (``Pong`` and recoverable ``ErrorMessage``s first, then
the newest frame). A message that does not parse ends the session with the ``ProtocolError``'s
close code; a bad ``SessionSettings`` value or a camera the guard band cannot widen is
answered by an ``ErrorMessage`` and the session goes on.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from starlette.websockets import WebSocket, WebSocketDisconnect

from common.camera import Camera, eye_from_view, guard_band, guard_band_size
from common.protocol import (
    MAX_SCENES,
    PROTOCOL_VERSION,
    CameraUpdate,
    CloseCode,
    ErrorMessage,
    Hello,
    Message,
    Ping,
    Pong,
    ProtocolError,
    SessionSettings,
    Welcome,
    parse_client_message,
    serialize,
)
from server.render_worker import FrameRequest, RenderedFrame, RenderFailure
from server.scene_catalog import UnknownSceneError

if TYPE_CHECKING:
    from server.hub import SessionHub

logger = logging.getLogger("rwarp.server")

MAX_CLOSE_REASON_BYTES = 123  # RFC 6455: a close frame's payload is at most 125 bytes


class SessionEndError(Exception):
    """Ends the session with this close code; the reason is also sent as an ``ErrorMessage``."""

    def __init__(self, code: CloseCode, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class ClientGoneError(Exception):
    """The client closed the connection or it broke."""


class SettingsError(Exception):
    """Settings the server cannot run; ``code`` is the close code / error code to answer with."""

    def __init__(self, code: CloseCode, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class SessionConfig:
    """What a session renders; set by ``Hello`` and changed by ``SessionSettings``."""

    scene: str
    width: int
    height: int
    smooth_normals: str
    codec: str
    quality: int
    guard_band: float

    @classmethod
    def from_hello(cls, hello: Hello) -> SessionConfig:
        return cls(
            hello.scene,
            hello.width,
            hello.height,
            hello.smooth_normals,
            hello.codec,
            hello.quality,
            hello.guard_band,
        )

    def changed(self, settings: SessionSettings) -> SessionConfig:
        names = ("scene", "width", "height", "smooth_normals", "codec", "quality", "guard_band")
        changes = {name: getattr(settings, name) for name in names}
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    @property
    def reference_size(self) -> tuple[int, int]:
        """The rendered size, guard band included."""
        return guard_band_size(self.width, self.height, self.guard_band)


def camera_from_update(update: CameraUpdate) -> Camera:
    """The display camera of a (validated, rigid) world-to-camera matrix."""
    view = update.view
    eye = eye_from_view(view)
    back, up = view[2, :3], view[1, :3]
    return Camera(eye, eye - back, up, update.fov_y_deg, update.near, update.far)


def close_reason(text: str) -> str:
    """``text`` cut to what fits a close frame, at a character boundary."""
    return text.encode()[:MAX_CLOSE_REASON_BYTES].decode(errors="ignore")


class Session:
    def __init__(self, websocket: WebSocket, hub: SessionHub, session_id: str) -> None:
        self.websocket = websocket
        self.hub = hub
        self.id = session_id
        self.config: SessionConfig | None = None
        self.frames_sent = 0
        self._last_camera: CameraUpdate | None = None
        self._stop = asyncio.Event()
        self._wake = asyncio.Event()
        self._outbox: deque[bytes] = deque()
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
        while True:
            await self._handle(await self._receive())

    async def _receive_hello(self) -> Hello:
        timeout = self.hub.settings.hello_timeout_s
        try:
            async with asyncio.timeout(timeout):
                message = await self._receive()
        except TimeoutError:
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"no HELLO within {timeout:g} s of connecting"
            ) from None
        if not isinstance(message, Hello):
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR,
                f"the first message must be HELLO, got {message.TYPE.name}",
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

    async def _receive(self) -> Message:
        event = await self.websocket.receive()
        if event["type"] == "websocket.disconnect":
            raise ClientGoneError
        data = event.get("bytes")
        if data is None:
            raise SessionEndError(
                CloseCode.UNSUPPORTED, "text messages are not part of the protocol (binary msgpack)"
            )
        try:
            return parse_client_message(data)
        except ProtocolError as error:
            raise SessionEndError(error.close_code, str(error)) from None

    async def _handle(self, message: Message) -> None:
        assert self.config is not None
        if isinstance(message, CameraUpdate):
            self._camera(message, time.perf_counter())
        elif isinstance(message, SessionSettings):
            try:
                self.config = await self._checked(self.config.changed(message))
            except SettingsError as error:
                self._post(ErrorMessage(int(error.code), error.message))
                return
            if self._last_camera is not None:
                self._camera(self._last_camera, time.perf_counter())
        elif isinstance(message, Ping):
            self._post(Pong(message.client_time_ms, 1e3 * time.time()))
        else:
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR, f"{message.TYPE.name} is only valid as the first message"
            )

    def _camera(self, update: CameraUpdate, received_at: float) -> None:
        """Make ``update`` the newest render request (or answer why it cannot be rendered)."""
        assert self.config is not None
        try:
            request = self._request(update, self.config, received_at)
        except ValueError as error:
            self._post(ErrorMessage(int(CloseCode.INVALID_DATA), f"CameraUpdate: {error}"))
            return
        self._last_camera = update
        self.hub.worker.submit(self.id, request)

    @staticmethod
    def _request(update: CameraUpdate, config: SessionConfig, received_at: float) -> FrameRequest:
        camera, width, height = guard_band(
            camera_from_update(update), config.width, config.height, config.guard_band
        )
        return FrameRequest(
            scene=config.scene,
            camera=camera,
            width=width,
            height=height,
            smooth_normals=config.smooth_normals,
            codec=config.codec,
            quality=config.quality,
            seq=update.seq,
            client_time_ms=update.client_time_ms,
            received_at=received_at,
        )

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
                self._request(self._last_camera, config, 0.0)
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
        except Exception:
            logger.exception("session %s: scene %s could not be loaded", self.id, name)
            raise SettingsError(
                CloseCode.INTERNAL_ERROR, f"scene {name!r} could not be loaded (see the server log)"
            ) from None

    def _post(self, message: Message) -> None:
        self._outbox.append(serialize(message))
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
                raise SessionEndError(
                    CloseCode.INTERNAL_ERROR, "rendering failed (see the server log)"
                )
            if result is not None:
                await self._send(result.data)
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
            await self.websocket.send_bytes(serialize(ErrorMessage(int(end.code), end.reason)))
            await self.websocket.close(int(end.code), close_reason(end.reason))
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the client left first


def _leaves(group: BaseExceptionGroup[BaseException]) -> Iterator[BaseException]:
    for error in group.exceptions:
        if isinstance(error, BaseExceptionGroup):
            yield from _leaves(error)
        else:
            yield error
