"""Two timeouts uvicorn does not have, added to its own protocol classes.

* **Header timeout** (``header_timeout_s``): uvicorn's keep-alive timer only runs between
  requests, so a socket that sends half a request header holds its file descriptor (and a
  slot of ``limit_concurrency``) for as long as the client likes. ``HeaderTimeoutProtocol``
  aborts a connection whose request header is not complete in time, or not within
  ``MAX_HEADER_BYTES``.
* **Send timeout** (``send_timeout_s``): a websocket client that stops reading fills its
  socket, uvicorn's ``send`` then waits for the transport to drain for ever, and even
  uvicorn's keepalive-ping timeout only *closes* the transport, which waits to flush data the
  client will never read. ``StallAbortingWebSocketProtocol`` aborts the connection when a send
  waited ``send_timeout_s``, when the keepalive ping got no pong, and when the app has
  returned but the transport still has not closed ``CLOSE_REPLY_TIMEOUT_S`` (plus 1 s)
  later. The session then sees an ordinary disconnect.

The websocket class also closes a text message that is not UTF-8 with 1007 in one log line
(uvicorn logs a traceback for each). Both are built per server by ``protocol_classes``
(uvicorn instantiates the classes itself).
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
from uvicorn.protocols.utils import ClientDisconnected
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

CLOSE_REPLY_TIMEOUT_S = 2.0
# A request header (with the websocket handshake's) is a few hundred bytes; httptools
# itself buffers headers without a bound.
MAX_HEADER_BYTES = 64 * 1024


class HeaderTimeoutProtocol(HttpToolsProtocol):
    header_timeout_s = 5.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._header_timer: asyncio.TimerHandle | None = None
        self._header_bytes = 0
        self._start_header_timer()

    def data_received(self, data: bytes) -> None:
        if self._header_timer is not None:  # still reading a request header
            self._header_bytes += len(data)
            if self._header_bytes > MAX_HEADER_BYTES:
                self.transport.abort()
                return
        super().data_received(data)

    def _start_header_timer(self) -> None:
        self._cancel_header_timer()
        self._header_bytes = 0
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_late)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_late(self) -> None:
        self._header_timer = None
        if not self.transport.is_closing():
            self.transport.abort()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._start_header_timer()  # each request on a kept-alive connection gets its own

    def on_headers_complete(self) -> None:
        self._cancel_header_timer()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)


class StallAbortingWebSocketProtocol(WebSocketsSansIOProtocol):
    send_timeout_s = 15.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # uvicorn waits 10 s for the client's close reply, reading (and dropping) whatever a
        # flooding client still sends meanwhile; a well-behaved client replies in a round trip.
        self.close_timeout = CLOSE_REPLY_TIMEOUT_S

    async def send(self, message: Any) -> None:
        if not self.writable.is_set():
            try:
                async with asyncio.timeout(self.send_timeout_s):
                    await self.writable.wait()
            except TimeoutError:
                self._abort()
                raise ClientDisconnected from None
        await super().send(message)

    def send_receive_event_to_app(self) -> None:
        # uvicorn logs a traceback for every text message that is not UTF-8; close with 1007
        # (RFC 6455 8.1) in one log line instead.
        if self.curr_msg_data_type == "text" and not self.close_sent:
            try:
                b"".join(self.frames).decode()
            except UnicodeDecodeError:
                self.frames = []
                self.logger.info("closed a websocket that sent a text message not in UTF-8")
                self.conn.fail(1007, "text message is not valid UTF-8")
                self.handle_parser_exception()
                return
        super().send_receive_event_to_app()

    def keepalive_timeout(self) -> None:
        super().keepalive_timeout()
        self._abort()

    async def run_asgi(self) -> None:
        await super().run_asgi()
        # A close frame (or a frame) the client never reads keeps ``transport.close()``
        # waiting to flush: give the closing handshake its time, then let go.
        self.loop.call_later(CLOSE_REPLY_TIMEOUT_S + 1.0, self._abort)

    def _abort(self) -> None:
        if not self.disconnected:
            self.transport.abort()


def protocol_classes(
    header_timeout_s: float, send_timeout_s: float
) -> tuple[type[HttpToolsProtocol], type[WebSocketsSansIOProtocol]]:
    """The HTTP and websocket protocol classes with these timeouts, for ``uvicorn.Config``."""
    http = type("HttpProtocol", (HeaderTimeoutProtocol,), {"header_timeout_s": header_timeout_s})
    ws = type(
        "WebSocketProtocol", (StallAbortingWebSocketProtocol,), {"send_timeout_s": send_timeout_s}
    )
    return http, ws
