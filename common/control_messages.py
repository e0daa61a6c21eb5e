"""The small messages of a session: errors, PING/PONG, and those of flow control (protocol
version 4): the client's acknowledgement of each frame, and the server's answer to a camera
that needs no new frame (``rwarp.common.protocol`` frames and parses them all).

``FrameAck`` tells the server that a frame has left the link and the client's decoder, and
what the client measured: how long it held the frame before acknowledging it and its smallest
recent round trip. The server keeps at most a window of unacknowledged frames in flight, and
estimates the link's throughput from the acknowledgements (``rwarp.server.stream_control``).
``Unchanged`` says that the frame the client holds is already exact for a camera update (the
camera stood still), so nothing is rendered or sent again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from rwarp.common.protocol_checks import FieldChecks, MessageType

MAX_COUNTER = 2**63 - 1
MAX_TEXT_CHARS = 1024
MAX_FEEDBACK_MS = 60_000.0  # a hold or round trip longer than a minute is not a measurement


@dataclass(frozen=True)
class ErrorMessage(FieldChecks):
    """Server -> client: sent before a close (``code`` is the close code), or for a recoverable
    error such as a bad ``SessionSettings`` value, after which the session goes on."""

    TYPE: ClassVar[MessageType] = MessageType.ERROR
    code: int
    message: str

    def __post_init__(self) -> None:
        self._int("code", 1000, 4999)
        self._text("message", None, MAX_TEXT_CHARS)


@dataclass(frozen=True)
class Ping(FieldChecks):
    """Client -> server; answered by ``Pong`` echoing ``client_time_ms``."""

    TYPE: ClassVar[MessageType] = MessageType.PING
    client_time_ms: float

    def __post_init__(self) -> None:
        self._float("client_time_ms", -math.inf, math.inf)


@dataclass(frozen=True)
class Pong(FieldChecks):
    TYPE: ClassVar[MessageType] = MessageType.PONG
    client_time_ms: float
    server_time_ms: float

    def __post_init__(self) -> None:
        self._float("client_time_ms", -math.inf, math.inf)
        self._float("server_time_ms", -math.inf, math.inf)


@dataclass(frozen=True)
class FrameAck(FieldChecks):
    """Client -> server, once per frame received: it was decoded (and is kept as the base of
    later frames) or not (damaged, or its base was missing); ``hold_ms`` is the time from its
    arrival to this acknowledgement (decoding and waiting for the decoder); ``rtt_ms`` the
    client's smallest recent PING round trip (None before the first PONG)."""

    TYPE: ClassVar[MessageType] = MessageType.FRAME_ACK
    frame_number: int
    decoded: bool
    hold_ms: float = 0.0
    rtt_ms: float | None = None

    def __post_init__(self) -> None:
        self._int("frame_number", 0, MAX_COUNTER)
        self._bool("decoded")
        self._float("hold_ms", 0.0, MAX_FEEDBACK_MS)
        self._float("rtt_ms", 0.0, MAX_FEEDBACK_MS, optional=True)


@dataclass(frozen=True)
class Unchanged(FieldChecks):
    """Server -> client: the camera update ``seq`` (``client_time_ms`` echoed) shows exactly
    what frame ``frame_number`` already holds, so no frame is rendered for it."""

    TYPE: ClassVar[MessageType] = MessageType.UNCHANGED
    frame_number: int
    seq: int
    client_time_ms: float

    def __post_init__(self) -> None:
        self._int("frame_number", 0, MAX_COUNTER)
        self._int("seq", 0, MAX_COUNTER)
        self._float("client_time_ms", -math.inf, math.inf)
