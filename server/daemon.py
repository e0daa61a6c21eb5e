"""Runs the app under uvicorn: what ``rwarp serve`` and the integration tests start.

``Daemon`` is a ``uvicorn.Server`` that closes every session with ``GOING_AWAY`` (1001)
when it shuts down (SIGTERM, SIGINT, or ``should_exit`` set by a test) before uvicorn drops
the remaining connections, which it would otherwise answer with 1012. Client messages above
``MAX_CLIENT_MESSAGE_BYTES`` are refused by the websocket layer itself (close 1009) before
they are buffered whole, and per-message deflate is off: frames are compressed already.
"""

from __future__ import annotations

import copy
import socket
from typing import Any

import uvicorn
from uvicorn.config import LOGGING_CONFIG

from common.protocol import MAX_CLIENT_MESSAGE_BYTES
from server.app import create_app
from server.hub import SessionHub
from server.settings import ServerSettings

GRACEFUL_SHUTDOWN_S = 5


def logging_config(level: str) -> dict[str, Any]:
    """uvicorn's logging, with the ``rwarp`` loggers on its default handler."""
    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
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
        config = uvicorn.Config(
            create_app(settings, self.hub),
            host=settings.host,
            port=settings.port,
            ws="websockets-sansio",
            ws_max_size=MAX_CLIENT_MESSAGE_BYTES,
            ws_per_message_deflate=False,
            lifespan="on",
            log_level=settings.log_level,
            log_config=logging_config(settings.log_level),
            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        )
        super().__init__(config)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        await self.hub.close_all()
        await super().shutdown(sockets)
