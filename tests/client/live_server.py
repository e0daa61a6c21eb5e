"""A real ``rwarp serve`` (``server.daemon.Daemon``) on a loopback port, in a thread, for the
client's integration tests. Readiness is ``GET /health`` answering 200, never a fixed sleep.
"""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request
from typing import Any

from rwarp.server.daemon import Daemon
from rwarp.server.settings import ServerSettings

READY_TIMEOUT_S = 120.0  # the render thread compiles its shaders before /health answers


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


class LiveServer:
    """Start, stop and start again a daemon on one port (``settings`` as for ``serve``)."""

    def __init__(self, port: int | None = None, **settings: Any) -> None:
        self.port = port or free_port()
        self.settings = ServerSettings(
            host="127.0.0.1", port=self.port, log_level="warning", **settings
        )
        self._daemon: Daemon | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def start(self) -> None:
        assert self._daemon is None, "already running"
        self._daemon = Daemon(self.settings)
        self._thread = threading.Thread(target=self._daemon.run, name="live-server", daemon=True)
        self._thread.start()
        self.wait_ready()

    def health(self) -> dict[str, Any]:
        address = f"http://127.0.0.1:{self.port}/health"
        with urllib.request.urlopen(address, timeout=5) as response:
            body: dict[str, Any] = json.loads(response.read())
            return body

    def wait_ready(self) -> None:
        """Poll /health until it answers; fail at once if the server thread died."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            assert self._thread is not None and self._thread.is_alive(), "the server died"
            try:
                self.health()
                return
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                time.sleep(0.05)  # between polls; readiness is /health answering
        raise TimeoutError(f"the server on port {self.port} was not ready in time")

    def stop(self) -> None:
        if self._daemon is None:
            return
        self._daemon.should_exit = True
        assert self._thread is not None
        self._thread.join(30.0)
        assert not self._thread.is_alive(), "the server did not stop"
        self._daemon, self._thread = None, None

    def __enter__(self) -> LiveServer:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
