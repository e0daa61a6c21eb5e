"""``rwarp serve`` in a thread of this process: what the harness, the tests and benches start.

``ThreadedServer`` binds its loopback socket itself before uvicorn runs (so no other process
can take the port between choosing and binding it), runs ``rwarp.server.daemon.Daemon`` on it in a
daemon thread, and counts as started once ``GET /health`` answers (never a fixed sleep).
Stopping it is what SIGTERM does: sessions are closed with 1001, then the render process
stops. It can be started again on the same port (a client's reconnect tests need that).
"""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from typing import Any, Self

from rwarp.server.daemon import Daemon
from rwarp.server.settings import ServerSettings

READY_TIMEOUT_S = 120.0  # the render process compiles its shaders before /health answers
STOP_TIMEOUT_S = 30.0
POLL_S = 0.02


def health(http_url: str) -> dict[str, Any]:
    """The body of ``GET http_url/health`` (``urllib.error.HTTPError`` when degraded)."""
    with urllib.request.urlopen(http_url + "/health", timeout=5) as response:
        body: dict[str, Any] = json.loads(response.read())
        return body


def wait_healthy(
    http_url: str, alive: Callable[[], bool], timeout_s: float = READY_TIMEOUT_S
) -> None:
    """Return once ``GET http_url/health`` answers ``ok``; ``RuntimeError`` when ``alive()``
    turns false (the server stopped) or after ``timeout_s``. The one wait for a server to
    come up: the harness's, the tests' and the benches' servers, in threads or processes."""
    deadline = time.monotonic() + timeout_s
    while True:
        if not alive():
            raise RuntimeError("rwarp serve stopped while starting")
        try:
            if health(http_url).get("status") == "ok":
                return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"rwarp serve was not ready in {timeout_s:g} s")
        time.sleep(POLL_S)


def listen_sockets(host: str, port: int) -> list[socket.socket]:
    """Listening sockets on every address ``host`` resolves to, as uvicorn binds them itself
    (IPv6 ones IPv6 only; port 0: one free port for all); ``OSError`` when an address cannot
    be had (in use, not this machine's, not allowed). ``rwarp serve`` binds with it before
    anything starts, and ``ThreadedServer`` to keep its port between restarts."""
    found = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    listeners: list[socket.socket] = []
    try:
        for family, kind, proto, _, found_address in dict.fromkeys(found):
            address: tuple[Any, ...] = tuple(found_address)
            listener = socket.socket(family, kind, proto)
            listeners.append(listener)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                listener.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            if port == 0 and len(listeners) > 1:  # the port the first one got
                address = (address[0], listeners[0].getsockname()[1], *address[2:])
            listener.bind(address)
            listener.listen(2048)
    except OSError:
        for opened in listeners:
            opened.close()
        raise
    return listeners


class ThreadedServer:
    """``with ThreadedServer(**settings) as server:`` serves on ``server.url`` until left."""

    def __init__(self, port: int = 0, **settings: Any) -> None:
        listener = self._bind(port)
        self._listener: socket.socket | None = listener
        self.port: int = listener.getsockname()[1]
        values: dict[str, Any] = {"host": "127.0.0.1", "log_level": "warning"}
        self.settings = ServerSettings(**{**values, **settings, "port": self.port})
        self.daemon: Daemon | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    @property
    def http_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        """Run the server; returns once ``/health`` answers. ``RuntimeError`` if it does not."""
        assert self.daemon is None, "already running"
        if self._listener is None:
            self._listener = self._bind(self.port)
        self.daemon = Daemon(self.settings)
        self._thread = threading.Thread(
            target=self.daemon.run, kwargs={"sockets": [self._listener]}, daemon=True
        )
        self._thread.start()
        wait_healthy(self.http_url, self._thread.is_alive)

    def health(self) -> dict[str, Any]:
        return health(self.http_url)

    def stop(self) -> None:
        """Shut down as SIGTERM does; the port is free again afterwards."""
        if self.daemon is None:
            return
        self.daemon.should_exit = True
        assert self._thread is not None
        self._thread.join(STOP_TIMEOUT_S)
        stopped = not self._thread.is_alive()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        self.daemon, self._thread = None, None
        if not stopped:
            raise RuntimeError("rwarp serve did not stop")

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @staticmethod
    def _bind(port: int) -> socket.socket:
        (listener,) = listen_sockets("127.0.0.1", port)
        return listener
