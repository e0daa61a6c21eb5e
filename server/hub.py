"""What the sessions of one server share: settings, scene catalog, render process, roster.

The hub admits websocket connections (refusing them with ``TRY_AGAIN_LATER`` above
``max_sessions`` and with ``GOING_AWAY`` while shutting down), runs one ``Session`` per
admitted connection, has the render process load the scenes they ask for, and closes them
all on shutdown.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading

from starlette.websockets import WebSocket, WebSocketDisconnect

from common.protocol import CloseCode, ErrorMessage, serialize
from server.render_process import RenderProcess
from server.scene_catalog import SceneCatalog, UnknownSceneError
from server.session import Session, close_reason
from server.settings import ServerSettings

logger = logging.getLogger("rwarp.server")

SHUTDOWN_TIMEOUT_S = 5.0


class SessionHub:
    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.catalog = SceneCatalog(settings.scene_dir)
        self.worker = RenderProcess(settings.scene_dir, settings.log_level)
        self.sessions: dict[str, Session] = {}
        self.stopping = False
        self._started = False
        self._start_lock = threading.Lock()
        self._all_closed: asyncio.Event | None = None

    def start(self) -> None:
        """Start the render process (once); raises ``GLError`` where it gets no GL context."""
        with self._start_lock:
            if not self._started:
                self.worker.start()
                self._started = True

    def stop(self) -> None:
        """Stop the render process (blocks until it has released GL and exited)."""
        self.worker.stop()

    async def serve(self, websocket: WebSocket) -> None:
        """Run one websocket connection from accept to close."""
        await websocket.accept()
        if self.stopping:
            await _refuse(websocket, CloseCode.GOING_AWAY, "server shutting down")
            return
        if len(self.sessions) >= self.settings.max_sessions:
            await _refuse(
                websocket,
                CloseCode.TRY_AGAIN_LATER,
                f"try again later: the server has its maximum of "
                f"{self.settings.max_sessions} sessions",
            )
            return
        session_id = secrets.token_hex(8)
        session = Session(websocket, self, session_id)
        self.sessions[session_id] = session
        try:
            await session.run()
        finally:
            del self.sessions[session_id]
            if not self.sessions and self._all_closed is not None:
                self._all_closed.set()

    async def close_all(self) -> None:
        """Refuse new sessions and close the open ones with ``GOING_AWAY`` (1001)."""
        self.stopping = True
        if not self.sessions:
            return
        self._all_closed = asyncio.Event()
        for session in list(self.sessions.values()):
            session.request_stop()
        try:
            async with asyncio.timeout(SHUTDOWN_TIMEOUT_S):
                await self._all_closed.wait()
        except TimeoutError:
            logger.warning("%d session(s) did not close in time", len(self.sessions))

    async def prepare_scene(self, name: str) -> None:
        """Have the render process load scene ``name`` and build its raytracer (once).

        Raises ``UnknownSceneError`` for a name not in the catalog, ``RuntimeError`` for a
        scene that does not load or compile.
        """
        if name not in await asyncio.to_thread(self.catalog.names):
            raise UnknownSceneError(f"unknown scene {name!r}")
        await asyncio.wrap_future(self.worker.add_scene(name))


async def _refuse(websocket: WebSocket, code: CloseCode, reason: str) -> None:
    logger.info("refused a connection: %d %s", code, reason)
    try:
        await websocket.send_bytes(serialize(ErrorMessage(int(code), reason)))
        await websocket.close(int(code), close_reason(reason))
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client left first
