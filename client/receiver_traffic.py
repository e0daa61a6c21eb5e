"""What one websocket session of ``Receiver`` (``rwarp.client.receiver``) sends and receives.

``SessionTraffic`` holds the coroutines of a connection: the handshake (``Hello`` with every
setting asked for so far, then ``Welcome``), the sender (queued settings in order, then the
newest camera), the pinger (the round trip; a silent server ends the session), the reader
(frames to the in-order decoder, ``Unchanged``, ``Pong``, ``ErrorMessage``) and the decoder's
side (each frame acknowledged once decoded or found undecodable). ``Receiver`` owns the state
they share, under its lock, and runs them, one session at a time, on its thread.
"""

from __future__ import annotations

import asyncio
import collections
import threading

import websockets
from websockets.asyncio.client import ClientConnection, connect

from rwarp.client.decoding import DamagedFrameError, InOrderDecoder, acknowledgement
from rwarp.client.newest_frame import NewestFrame
from rwarp.client.session_rules import (
    SETTINGS_REFUSALS,
    HeardConnection,
    SilentServerError,
    as_bytes,
    hello_refusal,
    merged,
    raise_if_final,
    raise_if_final_code,
    silence_limit_s,
)
from rwarp.client.stats import ConnectionState, RateMeter, RoundTrips, now_ms
from rwarp.common.control_messages import ErrorMessage, Ping, Pong, Unchanged
from rwarp.common.latest import Latest
from rwarp.common.protocol import (
    CameraUpdate,
    Frame,
    Hello,
    Welcome,
    parse_server_message,
    serialize,
)
from rwarp.common.protocol_checks import ProtocolError
from rwarp.common.session_params import SessionSettings

MAX_FRAME_BYTES = 256 * 1024 * 1024


class SessionTraffic:
    """One session's coroutines; the state they share is ``Receiver``'s (set in its
    ``__init__``)."""

    url: str
    ping_interval_s: float
    silence_timeout_s: float
    _lock: threading.Lock
    _changed: threading.Condition
    _hello: Hello
    _asked: list[SessionSettings]
    _settings: list[SessionSettings]
    _camera: CameraUpdate | None
    _unsent_camera: Latest[CameraUpdate]
    _newest: NewestFrame
    _decoding: InOrderDecoder
    _rates: RateMeter
    _counts: collections.Counter[str]
    _round_trips: RoundTrips
    _session_rtt_ms: float
    _decode_ms: float | None
    _welcome: Welcome | None
    _state: ConnectionState
    _error: str | None
    _wake: asyncio.Event | None

    async def _session(self, open_timeout_s: float) -> None:
        async with connect(
            self.url,
            max_size=MAX_FRAME_BYTES,
            compression=None,  # frames are entropy-coded already
            open_timeout=open_timeout_s,
            ping_interval=None,  # Ping/Pong messages measure the round trip instead
            create_connection=HeardConnection,
        ) as socket:
            try:
                await self._handshake(socket)
                tasks = [
                    asyncio.ensure_future(job)
                    for job in (self._send(socket), self._ping(socket), self._receive(socket))
                ]
                tasks.append(asyncio.ensure_future(self._decode(socket)))
                try:
                    done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    for task in tasks:
                        task.cancel()
                    await asyncio.gather(*tasks, return_exceptions=True)
                for task in done:
                    task.result()
            except SilentServerError:
                socket.transport.abort()  # a closing handshake would wait for it in vain
                raise
            except websockets.ConnectionClosed as closed:
                raise_if_final(closed)
                raise
            raise_if_final_code(socket.close_code, socket.close_reason)

    async def _handshake(self, socket: ClientConnection) -> None:
        with self._lock:
            hello = self._hello = merged(self._hello, self._asked)
            self._asked, self._settings = [], []  # the Hello carries them
            self._newest.new_session()
            self._decoding.new_session()
            if self._camera is not None and not self._unsent_camera:  # a new session needs one
                self._unsent_camera.put(self._camera)
        await socket.send(serialize(hello))
        asked_ms = now_ms()
        reply = parse_server_message(as_bytes(await socket.recv()))
        self._session_rtt_ms = now_ms() - asked_ms  # a round trip (and the scene's loading)
        if isinstance(reply, ErrorMessage):
            raise hello_refusal(reply)  # busy (1013), shutting down (1001), 1011: retried
        if not isinstance(reply, Welcome):
            raise ProtocolError(f"expected Welcome, got {reply.TYPE.name}")
        with self._changed:
            self._welcome = reply
            self._counts["connections"] += 1
            self._state = ConnectionState.CONNECTED
            self._error = None
            self._changed.notify_all()
        assert self._wake is not None
        self._wake.set()

    async def _send(self, socket: ClientConnection) -> None:
        assert self._wake is not None
        while True:
            await self._wake.wait()
            self._wake.clear()
            with self._lock:
                settings, self._settings = self._settings, []
                camera = self._unsent_camera.take()
            for message in settings:
                await socket.send(serialize(message))
            if camera is not None:
                await socket.send(serialize(camera))
                with self._lock:
                    self._counts["cameras_sent"] += 1

    async def _ping(self, socket: ClientConnection) -> None:
        """Ping for the round trip; a server silent for ``silence_limit_s`` is gone."""
        assert isinstance(socket, HeardConnection)  # ``_session`` connects with it
        while True:
            silent_s = socket.silent_s()
            if silent_s > silence_limit_s(self.silence_timeout_s, self._session_rtt_ms):
                raise SilentServerError(f"the server has not answered for {silent_s:.1f} s")
            await socket.send(serialize(Ping(client_time_ms=now_ms())))
            await asyncio.sleep(self.ping_interval_s)

    async def _receive(self, socket: ClientConnection) -> None:
        async for data in socket:
            received = now_ms()
            message = parse_server_message(as_bytes(data))
            with self._lock:
                self._rates.add(received, len(data))
                self._counts["bytes_received"] += len(data)
                if isinstance(message, Frame):
                    self._counts["frames_received"] += 1
                    self._decoding.offer(message, len(data), received)
                elif isinstance(message, Unchanged):  # may name a frame still decoding
                    self._newest.answered(message)
                    self._changed.notify_all()
                elif isinstance(message, Pong):
                    self._session_rtt_ms = received - message.client_time_ms
                    self._round_trips.add(self._session_rtt_ms)
                elif isinstance(message, ErrorMessage):
                    self._error = f"server error {message.code}: {message.message}"
                    if message.code in SETTINGS_REFUSALS and self._asked:
                        self._asked.pop()  # not asked for again on a reconnect

    async def _decode(self, socket: ClientConnection) -> None:
        while True:
            try:
                received = await self._decoding.next()
            except DamagedFrameError as error:  # skip it, keep the session
                with self._lock:
                    self._error = str(error)
                    self._counts["frames_undecoded"] += 1
                await self._acknowledge(socket, error.frame_number, False, error.received_ms)
                continue
            with self._changed:
                self._counts["frames_decoded"] = received.number
                self._newest.decoded(received)
                self._decode_ms = received.decode_ms
                self._changed.notify_all()
            await self._acknowledge(
                socket, received.header.frame_number, True, received.received_ms
            )

    async def _acknowledge(
        self, socket: ClientConnection, frame_number: int, decoded: bool, received_ms: float
    ) -> None:
        with self._lock:
            rtt_ms = self._round_trips.smallest_ms()
        await socket.send(serialize(acknowledgement(frame_number, decoded, received_ms, rtt_ms)))
