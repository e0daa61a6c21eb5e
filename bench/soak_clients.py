"""The clients of ``bench/soak.py``: websocket sessions with the ``websockets`` library
(``Peer``, and ``Streamer`` on top of it), and websockets spoken by hand over plain sockets
(``RawWs``, for clients that never read)."""

from __future__ import annotations

import asyncio
import base64
import itertools
import os
import socket
import time
from collections.abc import Callable
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from bench.soak_messages import Msg, camera_bytes, decode, hello_bytes, ping_bytes

CAMERA_HZ = 30.0
CONNECT_ERRORS = (OSError, TimeoutError, InvalidHandshake)


class PeerClosedError(Exception):
    """The server closed the connection: its close code (None: no close frame) and reason."""

    def __init__(self, code: int | None, reason: str) -> None:
        self.code, self.reason = code, reason
        text = "aborted (no close frame)" if code is None else str(code)
        self.label = f"{text} {reason[:90]!r}" if reason else text
        super().__init__(self.label)

    @classmethod
    def of(cls, error: ConnectionClosed) -> PeerClosedError:
        received = error.rcvd
        return cls(received.code, received.reason) if received else cls(None, "")


class Peer:
    """A websocket session with the ``websockets`` library: bytes out, (type, map) in."""

    def __init__(self, ws: ClientConnection, version: int) -> None:
        self.ws, self.version = ws, version
        self.errors: list[tuple[Any, str]] = []  # ErrorMessages received: (code, message)

    @classmethod
    async def open(cls, port: int, version: int, query: str = "", timeout: float = 5.0) -> Peer:
        ws = await connect(
            f"ws://127.0.0.1:{port}/ws{query}", max_size=None, compression=None,
            open_timeout=timeout, ping_interval=None, close_timeout=2.0, proxy=None,
        )  # fmt: skip
        return cls(ws, version)

    async def send(self, data: bytes, text: bool = False) -> None:
        try:
            await self.ws.send(data, text=True) if text else await self.ws.send(data)
        except ConnectionClosed as error:
            raise PeerClosedError.of(error) from None

    async def next(self, timeout: float | None = None) -> tuple[int, dict[Any, Any]]:
        """The next message; ``PeerClosedError`` once closed, ``TimeoutError`` after ``timeout``."""
        try:
            async with asyncio.timeout(timeout):
                data = await self.ws.recv()
        except ConnectionClosed as error:
            raise PeerClosedError.of(error) from None
        kind, body = decode(data)
        if kind == Msg.ERROR:
            self.errors.append((body.get("code"), str(body.get("message"))))
        return kind, body

    async def until(
        self, kind: Msg, timeout: float, where: Callable[[dict[Any, Any]], bool] | None = None
    ) -> dict[Any, Any]:
        async with asyncio.timeout(timeout):
            while True:
                got, body = await self.next()
                if got == kind and (where is None or where(body)):
                    return body

    async def hello(self, timeout: float = 5.0, **fields: Any) -> dict[Any, Any]:
        await self.send(hello_bytes(self.version, **fields))
        return await self.until(Msg.WELCOME, timeout)

    async def until_closed(self, timeout: float | None) -> PeerClosedError:
        try:
            async with asyncio.timeout(timeout):
                while True:
                    await self.next()
        except PeerClosedError as closed:
            return closed

    async def collect(self, seconds: float) -> tuple[int, PeerClosedError | None]:
        """Read for ``seconds`` or until closed: (frames received, how it closed)."""
        frames, deadline = 0, time.monotonic() + seconds
        try:
            while (left := deadline - time.monotonic()) > 0:
                frames += (await self.next(left))[0] == Msg.FRAME
        except TimeoutError:
            pass
        except PeerClosedError as closed:
            return frames, closed
        return frames, None

    async def close(self) -> None:
        try:
            await asyncio.wait_for(self.ws.close(), 3.0)
        except (TimeoutError, OSError):
            self.abort()

    def abort(self) -> None:
        if self.ws.transport is not None:
            self.ws.transport.abort()


class Streamer:
    """A session that moves its camera along an orbit at 30 Hz and reads every frame;
    ``ping_every_s`` adds a PING that often (round trips in ``rtts_ms``)."""

    def __init__(self, peer: Peer, phase: float = 0.0, ping_every_s: float | None = None):
        self.peer, self.phase, self.ping_every_s = peer, phase, ping_every_s
        self.frames: list[float] = []  # monotonic arrival times
        self.rtts_ms: list[float] = []
        self.end: PeerClosedError | None = None  # set when the server ended it
        self._stopping = False
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        self._stopping = True
        if self._task is not None:
            await self._task

    async def _run(self) -> None:
        receiver = asyncio.create_task(self._receive())
        start = next_camera = next_ping = time.monotonic()
        seq = 0
        try:
            while not self._stopping and not receiver.done():
                now = time.monotonic()
                await self.peer.send(camera_bytes(seq, now - start, self.phase))
                seq += 1
                if self.ping_every_s and now >= next_ping:
                    await self.peer.send(ping_bytes(1e3 * now))
                    next_ping = max(next_ping + self.ping_every_s, now)
                next_camera = max(next_camera + 1.0 / CAMERA_HZ, now)  # late: no catching up
                await asyncio.sleep(next_camera - now)
        except PeerClosedError:
            pass
        finally:
            if self._stopping:
                await self.peer.close()
            await asyncio.wait([receiver], timeout=5.0)
            receiver.cancel()
            self.peer.abort()

    async def _receive(self) -> None:
        try:
            while True:
                kind, body = await self.peer.next()
                if kind == Msg.FRAME:
                    self.frames.append(time.monotonic())
                elif kind == Msg.PONG and isinstance(body.get("client_time_ms"), float):
                    self.rtts_ms.append(1e3 * time.monotonic() - body["client_time_ms"])
        except PeerClosedError as closed:
            if not self._stopping:
                self.end = closed


def frame_rate(times: list[float], start: float, end: float) -> float:
    return sum(start <= t <= end for t in times) / (end - start) if end > start else 0.0


def longest_gap(times: list[float], start: float, end: float) -> float:
    points = [start, *(t for t in times if start <= t <= end), end]
    return max(b - a for a, b in itertools.pairwise(points))


class RawWs:
    """A websocket client written by hand on a plain socket, for clients that never read.

    A ``websockets`` client reads its socket in the background; this one reads nothing
    unless ``drain`` is called, and its receive buffer can be made tiny (``rcvbuf``), so the
    server's frames pile up on the server's side. Frames go out masked, from ``pending``.
    """

    def __init__(self, port: int, rcvbuf: int | None = None, timeout: float = 5.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.pending = bytearray()
        self.sent_bytes = 0
        try:
            if rcvbuf is not None:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            self.sock.settimeout(timeout)
            self.sock.connect(("127.0.0.1", port))
            key = base64.b64encode(os.urandom(16)).decode()
            self.sock.sendall(
                f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n".encode()
            )
            reply = b""
            while b"\r\n\r\n" not in reply:
                chunk = self.sock.recv(4096)
                if not chunk:
                    raise ConnectionError("closed during the websocket handshake")
                reply += chunk
            if not reply.startswith(b"HTTP/1.1 101"):
                raise ConnectionError(f"handshake refused: {reply.splitlines()[0]!r}")
        except BaseException:
            self.sock.close()
            raise

    @staticmethod
    def frame(payload: bytes, opcode: int = 0x2) -> bytes:
        size = len(payload)
        header = bytes([0x80 | opcode])
        if size < 126:
            header += bytes([0x80 | size])
        elif size < 1 << 16:
            header += bytes([0x80 | 126]) + size.to_bytes(2, "big")
        else:
            header += bytes([0x80 | 127]) + size.to_bytes(8, "big")
        mask = os.urandom(4)
        masked = bytes(byte ^ mask[i % 4] for i, byte in enumerate(payload))
        return header + mask + masked

    def queue(self, data: bytes, limit: int = 1 << 20) -> bool:
        """Add ``data`` to what goes out, unless over ``limit`` bytes are waiting already."""
        if len(self.pending) > limit:
            return False
        self.pending += data
        return True

    def flush(self, wait_s: float) -> None:
        """Send what the socket takes within ``wait_s``; ``ConnectionError`` once closed."""
        if not self.pending:
            return
        self.sock.settimeout(wait_s)
        try:
            sent = self.sock.send(self.pending)
        except (BlockingIOError, TimeoutError):
            return
        del self.pending[:sent]
        self.sent_bytes += sent

    def drain(self, seconds: float) -> tuple[bytes, str]:
        """Read what came: (bytes, "EOF" | "RST" | "open" after ``seconds``)."""
        data, deadline = bytearray(), time.monotonic() + seconds
        self.sock.settimeout(0.2)
        while time.monotonic() < deadline:
            try:
                chunk = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return bytes(data), "RST"
            if not chunk:
                return bytes(data), "EOF"
            data += chunk
        return bytes(data), "open"

    def close(self) -> None:
        self.sock.close()


def close_frame_in(data: bytes) -> tuple[int | None, str] | None:
    """The code and reason of the close frame in a server's byte stream, if it holds one."""
    at = 0
    while at + 2 <= len(data):
        opcode, size = data[at] & 0x0F, data[at + 1] & 0x7F
        at += 2
        if size >= 126:
            width = 2 if size == 126 else 8
            size, at = int.from_bytes(data[at : at + width], "big"), at + width
        payload, at = data[at : at + size], at + size
        if len(payload) < size:
            return None
        if opcode == 0x8:
            code = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else None
            return code, payload[2:].decode(errors="replace")
    return None
