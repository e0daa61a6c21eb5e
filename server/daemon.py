"""Runs the app under uvicorn: what ``rwarp serve`` and the integration tests start.

``Daemon`` is a ``uvicorn.Server`` that closes every session with ``GOING_AWAY`` (1001)
when it shuts down (SIGTERM, SIGINT, or ``should_exit`` set by a test) before uvicorn drops
the remaining connections, which it would otherwise answer with 1012. Client messages above
``MAX_CLIENT_MESSAGE_BYTES`` are refused by the websocket layer itself (close 1009) before
they are buffered whole, and per-message deflate is off: frames are compressed already.
Connections are bounded by websocket keepalive pings and by the header and send timeouts of
``rwarp.server.connection_timeouts`` (sessions and pending connections by the hub's caps); query
strings (where a client may put its token) are cut from uvicorn's log lines.
"""

from __future__ import annotations

import copy
import logging
import re
import socket
from typing import Any

import uvicorn
from uvicorn.config import LOGGING_CONFIG

from rwarp.common.protocol import MAX_CLIENT_MESSAGE_BYTES
from rwarp.server.app import create_app
from rwarp.server.connection_timeouts import protocol_classes
from rwarp.server.hub import SessionHub
from rwarp.server.settings import ServerSettings

GRACEFUL_SHUTDOWN_S = 5
# Websocket keepalive: a client whose socket stops answering pings is dropped after
# WS_PING_INTERVAL_S + WS_PING_TIMEOUT_S. The ping also means that a live server sends a
# byte on every connection twice a second, even to a client that never sends PING and
# looks at a still view: a balancer tells a hung server by 1.5 s of silence
# (docker/nginx.conf, proxy_read_timeout), and must not take an idle one for hung.
WS_PING_INTERVAL_S = 0.5
WS_PING_TIMEOUT_S = 10.0
# A query string in a request line, and the scope's query_string in uvicorn's trace lines.
QUERY = re.compile(r"\?(?!<redacted>)[^\s\"']+|(?<='query_string': )b'[^']*'")


class QueryRedactor(logging.Filter):
    """Drops query strings from uvicorn's log lines: a client may put a token there."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.name.startswith("uvicorn"):
            return True
        if isinstance(record.args, tuple):  # the access formatter needs its five arguments
            record.args = tuple(
                QUERY.sub("?<redacted>", arg) if isinstance(arg, str) else arg
                for arg in record.args
            )
        message = record.getMessage()
        if QUERY.search(message):  # in a dict argument (a scope, at log level trace)
            record.msg, record.args = QUERY.sub("?<redacted>", message), ()
        return True


def logging_config(level: str) -> dict[str, Any]:
    """uvicorn's logging, with the ``rwarp`` loggers on its default handler."""
    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_queries"] = {"()": QueryRedactor}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact_queries")
    config["loggers"]["rwarp"] = {
        "handlers": ["default"],
        "level": "DEBUG" if level == "trace" else level.upper(),
        "propagate": False,
    }
    return config


class Daemon(uvicorn.Server):
    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.hub = SessionHub(settings)
        http, ws = protocol_classes(settings.header_timeout_s, settings.send_timeout_s)
        config = uvicorn.Config(
            create_app(settings, self.hub),
            host=settings.host,
            port=settings.port,
            http=http,
            ws=ws,
            ws_max_size=MAX_CLIENT_MESSAGE_BYTES,
            ws_per_message_deflate=False,
            ws_ping_interval=WS_PING_INTERVAL_S,
            ws_ping_timeout=WS_PING_TIMEOUT_S,
            # No limit_concurrency: it counts connections still sending their header, so a
            # flood of half-open sockets made /health answer 503 (measured: 1,000 sockets, 5 s)
            # and a container health check would restart a working server. The header
            # timeout bounds those sockets; sessions and pending ones have caps of their own.
            lifespan="on",
            log_level=settings.log_level,
            log_config=logging_config(settings.log_level),
            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        )
        super().__init__(config)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        await self.hub.close_all()
        await super().shutdown(sockets)
