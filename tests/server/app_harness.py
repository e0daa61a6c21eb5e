"""Test harness for the server daemon: a real uvicorn on a free loopback port, real clients.

``running_server`` starts the product's ``ThreadedServer`` (a ``Daemon`` in a thread on a
pre-bound loopback socket, ready once ``GET /health`` answers; leaving the block shuts it
down the way SIGTERM does). ``Client`` is a blocking ``websockets`` client speaking
``rwarp.common.protocol``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from rwarp.common.camera import Camera
from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    CameraUpdate,
    ErrorMessage,
    Frame,
    FrameAck,
    Hello,
    Message,
    Ping,
    Pong,
    Welcome,
    parse_server_message,
    serialize,
)
from rwarp.server.daemon import Daemon
from rwarp.server.threaded_server import ThreadedServer, free_port

TOKEN = "test-token-7f3a"
WIDTH, HEIGHT = 64, 36
TIMEOUT_S = 20.0
POLL_S = 0.02


@dataclass
class RunningServer:
    daemon: Daemon
    port: int

    @property
    def http_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def get(self, path: str) -> Any:
        return get_json(self.http_url + path)

    def health(self) -> tuple[int, Any]:
        """``GET /health``: its HTTP status and body, 503 (degraded) included."""
        try:
            with urllib.request.urlopen(self.http_url + "/health", timeout=TIMEOUT_S) as response:
                return response.status, json.loads(response.read())
        except urllib.error.HTTPError as error:
            return error.code, json.loads(error.read())

    def wait_health(self, status: str, timeout_s: float = 30.0) -> Any:
        """Poll /health until its status is ``status``; its body then."""
        deadline = time.monotonic() + timeout_s
        while (health := self.health()[1])["status"] != status:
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


def get_json(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=TIMEOUT_S) as response:
        return json.loads(response.read())


def wait_ready(url: str, alive: Any) -> None:
    """Poll ``url/health`` until it answers; ``alive()`` false means the server died."""
    deadline = time.monotonic() + 60.0
    while True:
        try:
            get_json(url + "/health")
            return
        except (urllib.error.URLError, ConnectionError):
            if not alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not become ready") from None
            time.sleep(POLL_S)


@contextmanager
def running_server(**settings: Any) -> Iterator[RunningServer]:
    """The product's ``ThreadedServer`` (``settings`` as for ``serve``, no token by default)."""
    values: dict[str, Any] = {"token": None, "scene_dir": None, "log_level": "warning"}
    with ThreadedServer(**{**values, **settings}) as server:
        assert server.daemon is not None
        yield RunningServer(server.daemon, server.port)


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
            wait_ready(f"http://127.0.0.1:{port}", lambda: process.poll() is None)
            yield port, process
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> Camera:
    return Camera.look_at(eye=np.array(eye), target=np.array(target), fov_y_deg=60.0)


class Client:
    """A blocking protocol client; ``with Client(url) as client:`` closes it."""

    def __init__(self, url: str) -> None:
        self._stack = ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(url, max_size=None, compression=None, open_timeout=TIMEOUT_S)
        )

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()

    def send(self, message: Message) -> None:
        self.ws.send(serialize(message))

    def receive(self, timeout: float = TIMEOUT_S) -> Message:
        data = self.ws.recv(timeout)
        assert isinstance(data, bytes), "the server sends binary messages only"
        return parse_server_message(data)

    def hello(self, token: str | None = TOKEN, **fields: Any) -> Welcome:
        values: dict[str, Any] = {"scene": "thesis", "width": WIDTH, "height": HEIGHT}
        self.send(Hello(version=PROTOCOL_VERSION, token=token, **{**values, **fields}))
        welcome = self.receive()
        assert isinstance(welcome, Welcome), welcome
        return welcome

    def camera(self, seq: int, camera: Camera) -> None:
        self.send(
            CameraUpdate(
                seq=seq,
                client_time_ms=1000.0 + seq,
                view=camera.view(),
                fov_y_deg=camera.fov_y_deg,
                near=camera.near,
                far=camera.far,
            )
        )

    def frame(self, timeout: float = TIMEOUT_S, ack: bool = True) -> Frame:
        """The next message, a frame; acknowledged (as decoded) unless ``ack`` is False."""
        message = self.receive(timeout)
        assert isinstance(message, Frame), message
        if ack:
            self.send(FrameAck(message.frame_number, decoded=True))
        return message

    def acknowledge(self, data: bytes) -> None:
        """Acknowledge the frame in ``data`` (a message read off ``ws`` directly)."""
        frame = parse_server_message(data)
        assert isinstance(frame, Frame), frame
        self.send(FrameAck(frame.frame_number, decoded=True))

    def frame_with_seq(self, seq: int) -> tuple[Frame, int]:
        """Frames up to the one rendered for ``seq``: that frame and how many came in all."""
        count = 0
        while True:
            frame = self.frame()
            count += 1
            if frame.seq == seq:
                return frame, count

    def ping(self) -> list[Message]:
        """Send a PING; the messages that arrive before its PONG."""
        self.send(Ping(client_time_ms=42.0))
        before: list[Message] = []
        while True:
            message = self.receive()
            if isinstance(message, Pong) and message.client_time_ms == 42.0:
                return before
            before.append(message)

    def closed(self) -> tuple[int, str, list[ErrorMessage]]:
        """Read until the server closes: (close code, reason, the ErrorMessages before it)."""
        errors: list[ErrorMessage] = []
        try:
            while True:
                message = self.receive()
                if isinstance(message, ErrorMessage):
                    errors.append(message)
        except ConnectionClosed as closed:
            assert closed.rcvd is not None, "the server dropped the connection without a close"
            return closed.rcvd.code, closed.rcvd.reason, errors


def check_serves(server: RunningServer) -> Frame:
    """A good client still gets a frame for its camera."""
    with Client(server.ws_url) as client:
        client.hello()
        camera = look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0))
        client.camera(7, camera)
        frame = client.frame()
        assert frame.seq == 7
        np.testing.assert_allclose(frame.view, camera.view(), atol=1e-9)
        return frame
