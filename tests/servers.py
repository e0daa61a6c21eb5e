"""The test suite's servers, made in one place: a real ``rwarp serve`` on a loopback port.

* ``ServerUnderTest``: the product's ``ThreadedServer`` (a ``Daemon`` in a thread on a
  pre-bound loopback socket, ready once ``GET /health`` answers; leaving the block shuts it
  down the way SIGTERM does; it can be started again on its port), with no token and no
  scene folder unless a test asks (``RWARP_*`` in the environment never leak in), and the
  HTTP look-ups the tests make.
* ``served_process``: ``rwarp serve`` in a process of its own.
* ``free_port``: a port for a server in another process, or for nothing to listen on.

Both wait for ``/health`` with the product's ``wait_healthy``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rwarp.server.threaded_server import ThreadedServer, wait_healthy

TOKEN = "test-token-7f3a"
TIMEOUT_S = 20.0
POLL_S = 0.02


def free_port() -> int:
    """A loopback port nobody listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def get_json(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=TIMEOUT_S) as response:
        return json.loads(response.read())


class ServerUnderTest(ThreadedServer):
    """``with ServerUnderTest(**settings) as server:`` (``settings`` as for ``serve``)."""

    def __init__(self, port: int = 0, **settings: Any) -> None:
        defaults: dict[str, Any] = {"token": None, "scene_dir": None}
        super().__init__(port, **{**defaults, **settings})

    @property
    def ws_url(self) -> str:
        return self.url

    def get(self, path: str) -> Any:
        return get_json(self.http_url + path)

    def health_status(self) -> tuple[int, Any]:
        """``GET /health``: its HTTP status and body, 503 (degraded) included."""
        try:
            with urllib.request.urlopen(self.http_url + "/health", timeout=TIMEOUT_S) as response:
                return response.status, json.loads(response.read())
        except urllib.error.HTTPError as error:
            return error.code, json.loads(error.read())

    def wait_health(self, status: str, timeout_s: float = 30.0) -> Any:
        """Poll /health until its status is ``status``; its body then."""
        deadline = time.monotonic() + timeout_s
        while (health := self.health_status()[1])["status"] != status:
            if time.monotonic() > deadline:
                raise TimeoutError(f"/health did not become {status!r}: {health}")
            time.sleep(POLL_S)
        return health

    def wait_sessions(self, count: int) -> None:
        """Poll /health until the server counts ``count`` open sessions."""
        deadline = time.monotonic() + TIMEOUT_S
        while self.get("/health")["sessions"] != count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the server did not reach {count} session(s)")
            time.sleep(POLL_S)


@contextmanager
def served_process(log_path: Path, *args: str, token: str = TOKEN) -> Iterator[tuple[int, Any]]:
    """``rwarp serve ARGS`` in a process of its own, its output in ``log_path``: yields the
    port and the ``subprocess.Popen``; killed on leaving if it still runs."""
    port = free_port()
    env = {**os.environ, "RWARP_PORT": str(port), "RWARP_TOKEN": token}
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "rwarp", "serve", *args],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            wait_healthy(f"http://127.0.0.1:{port}", lambda: process.poll() is None, 60.0)
            yield port, process
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
