"""What the sessions of one server share: settings, scene catalog, render process, roster.

The hub admits websocket connections in two steps. A new connection is *pending* until its
``Hello`` passed the token check: at most ``max_pending`` of them (the next is closed with
``TRY_AGAIN_LATER``), each with ``hello_timeout_s`` to speak, and none holds a session
slot, so idle or token-less sockets cannot lock out a client that has the token. Then it
takes one of the ``max_sessions`` slots (``TRY_AGAIN_LATER`` when none is free). The hub
has the supervised render process (``rwarp.server.render_supervisor``) load the scenes the
sessions ask for, and closes them all on shutdown (``GOING_AWAY``).
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading
from typing import TYPE_CHECKING

from starlette.websockets import WebSocket, WebSocketDisconnect

from rwarp.common.protocol import CloseCode, ErrorMessage, serialize
from rwarp.server.metrics import ServerMetrics, SessionLink
from rwarp.server.render_supervisor import RenderSupervisor
from rwarp.server.scene_catalog import BrokenSceneError, SceneCatalog, UnknownSceneError
from rwarp.server.session import Session
from rwarp.server.session_errors import SessionEndError
from rwarp.server.session_state import close_reason
from rwarp.server.settings import ServerSettings

if TYPE_CHECKING:
    from pathlib import Path

logger = logging.getLogger("rwarp.server")

SHUTDOWN_TIMEOUT_S = 5.0


class SessionHub:
    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.metrics = ServerMetrics()
        self.catalog = SceneCatalog(settings.scene_dir)
        self.renderer: RenderSupervisor = RenderSupervisor(
            settings.scene_dir,
            settings.log_level,
            settings.hang_timeout_s,
            settings.scene_timeout_s,
            self.metrics,
        )
        self.sessions: dict[str, Session] = {}
        self.pending = 0  # connections whose HELLO has not passed the token check yet
        self.stopping = False
        self._started = False
        self._start_lock = threading.Lock()
        self._all_closed: asyncio.Event | None = None
        self.metrics.sessions.set_function(lambda: len(self.sessions))
        self.metrics.pending.set_function(lambda: self.pending)
        self.metrics.watch(lambda: self.renderer.alive)
        self.metrics.watch_sessions(self._links)

    def start(self) -> None:
        """Check the scene files and start the render process (once); raises ``GLError``
        where it gets no GL context."""
        with self._start_lock:
            if not self._started:
                self.catalog.check()  # logs each broken file once, at start-up
                self.renderer.start()
                self._started = True

    def stop(self) -> None:
        """Stop the render process (blocks until it has released GL and exited)."""
        self.renderer.stop()

    async def serve(self, websocket: WebSocket) -> None:
        """Run one websocket connection from accept to close."""
        await websocket.accept()
        if self.stopping:
            await self._refuse(websocket, CloseCode.GOING_AWAY, "server shutting down")
            return
        if self.pending >= self.settings.max_pending:
            await self._refuse(
                websocket,
                CloseCode.TRY_AGAIN_LATER,
                f"try again later: {self.pending} connections are waiting to send HELLO",
            )
            return
        session = Session(websocket, self, secrets.token_hex(8))
        self.pending += 1
        try:
            await session.run()
        finally:
            if session.admitted:
                del self.sessions[session.id]
            else:
                self.pending -= 1
            if not self.sessions and self._all_closed is not None:
                self._all_closed.set()

    def admit(self, session: Session) -> None:
        """Give ``session`` (its token checked) a session slot, or ``SessionEndError``."""
        if len(self.sessions) >= self.settings.max_sessions:
            raise SessionEndError(
                CloseCode.TRY_AGAIN_LATER,
                f"try again later: the server has its maximum of "
                f"{self.settings.max_sessions} sessions",
            )
        self.pending -= 1
        self.sessions[session.id] = session
        session.admitted = True

    def _links(self) -> list[SessionLink]:
        """The open sessions' flow control, for ``/metrics`` (read at a scrape)."""
        return [link for session in list(self.sessions.values()) if (link := session.link())]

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
        """Have the render process load scene ``name`` and build its raytracer (once per
        version of its file).

        Raises ``UnknownSceneError`` for a name not in the catalog, ``BrokenSceneError`` for
        a file that does not load, ``TimeoutError`` after ``scene_timeout_s`` and
        ``RuntimeError`` when the render process fails it.
        """
        listing = await asyncio.to_thread(self.catalog.check)
        if name not in listing.names:
            if name in listing.broken:
                error = public_error(listing.broken[name], self.settings.scene_dir)
                raise BrokenSceneError(f"scene {name!r} does not load: {error}")
            raise UnknownSceneError(f"unknown scene {name!r}")
        timeout = self.settings.scene_timeout_s
        async with asyncio.timeout(timeout):
            for attempt in range(2):
                if not await asyncio.to_thread(self.renderer.wait_running, timeout):
                    raise TimeoutError
                try:
                    # Shielded: a timeout must not cancel the shared future other sessions
                    # (and the render process's reader) still hold.
                    await asyncio.shield(asyncio.wrap_future(self.renderer.add_scene(name)))
                    return
                except RuntimeError:
                    if attempt or self.renderer.alive:
                        raise
                    # The process died meanwhile (a client reconnecting after a crash gets
                    # here first): prepare the scene again on the one that replaces it.

    async def _refuse(self, websocket: WebSocket, code: CloseCode, reason: str) -> None:
        logger.info("refused a connection: %d %s", code, reason)
        self.metrics.closed(code)
        try:
            await websocket.send_bytes(serialize(ErrorMessage(int(code), reason)))
            await websocket.close(int(code), close_reason(reason))
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the client left first


def public_error(error: str, scene_dir: Path | None) -> str:
    """A scene file's error as clients see it: paths relative to the scene dir."""
    if scene_dir is None:
        return error
    return error.replace(f"{scene_dir.resolve()}/", "").replace(f"{scene_dir}/", "")
