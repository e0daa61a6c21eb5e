"""Test harness for the server daemon: a real uvicorn on a free loopback port, real clients.

The servers come from ``tests.servers``; ``Client`` is a blocking ``websockets`` client
speaking ``rwarp.common.protocol``.
"""

from __future__ import annotations

from contextlib import ExitStack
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
from tests.servers import TIMEOUT_S, TOKEN, ServerUnderTest

WIDTH, HEIGHT = 64, 36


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


def check_serves(server: ServerUnderTest) -> Frame:
    """A good client still gets a frame for its camera."""
    with Client(server.ws_url) as client:
        client.hello()
        camera = look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0))
        client.camera(7, camera)
        frame = client.frame()
        assert frame.seq == 7
        np.testing.assert_allclose(frame.view, camera.view(), atol=1e-9)
        return frame
