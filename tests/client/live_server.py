"""A real ``rwarp serve`` on a loopback port, in a thread, for the client's integration tests:
the product's own ``ThreadedServer``, which can be stopped and started again on its port."""

from __future__ import annotations

from typing import Any

from rwarp.server.threaded_server import ThreadedServer, free_port

__all__ = ["LiveServer", "free_port"]


class LiveServer(ThreadedServer):
    """Start, stop and start again a daemon on one port (``settings`` as for ``serve``)."""

    def __init__(self, port: int | None = None, **settings: Any) -> None:
        super().__init__(port or 0, **settings)
