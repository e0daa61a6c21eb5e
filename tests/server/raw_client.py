"""A websocket client over a plain socket that reads only when told to.

``websockets``' own clients read in the background, so they cannot play a client that stops
reading. ``RawClient`` drives the library's sans-I/O ``ClientProtocol`` over a blocking
socket with a small receive buffer: it does the handshake, then writes messages and never
reads unless ``read_close`` is called.
"""

from __future__ import annotations

import socket
import time

from websockets.client import ClientProtocol
from websockets.uri import parse_uri

from rwarp.common.protocol import Message, serialize


class RawClient:
    def __init__(self, url: str, receive_buffer: int = 4096) -> None:
        uri = parse_uri(url)
        self.protocol = ClientProtocol(uri, max_size=None)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # Set before connecting: the window the server sees is sized from it.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        self.sock.settimeout(10.0)
        self.sock.connect((uri.host, uri.port))
        self.protocol.send_request(self.protocol.connect())
        self._flush()
        while self.protocol.handshake_exc is None and not self._handshake_done():
            self.protocol.receive_data(self.sock.recv(65536))
        if self.protocol.handshake_exc is not None:
            raise self.protocol.handshake_exc

    def _handshake_done(self) -> bool:
        return any(True for _ in self.protocol.events_received())

    def _flush(self) -> None:
        for data in self.protocol.data_to_send():
            if data:
                self.sock.sendall(data)

    def send(self, message: Message | bytes) -> None:
        data = message if isinstance(message, bytes) else serialize(message)
        self.protocol.send_binary(data)
        self._flush()

    def closed_by_server(self, timeout_s: float) -> bool:
        """Read (and drop) everything until the server closes or drops the connection."""
        deadline = time.monotonic() + timeout_s
        self.sock.settimeout(0.5)
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(1 << 20)
            except TimeoutError:
                continue
            except (ConnectionResetError, BrokenPipeError):
                return True
            if not data:
                return True
            self.protocol.receive_data(data)
            self.protocol.events_received()
            if self.protocol.close_rcvd is not None:
                return True
        return False

    def close(self) -> None:
        self.sock.close()
