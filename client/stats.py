"""The client clock and what the client reports: connection state, receiver statistics.

``now_ms()`` is the clock of every client time: camera updates carry it (the server echoes
it in the frame rendered for them) and frame ages are measured on it.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from enum import StrEnum

from rwarp.common.protocol import Welcome


def now_ms() -> float:
    """Monotonic milliseconds."""
    return time.monotonic() * 1e3


class ConnectionState(StrEnum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    REFUSED = "refused"  # the server closed for a reason a retry would meet again
    FAILED = "failed"  # no session within the connect timeout: the receiver gave up
    STOPPED = "stopped"


# States in which the receiver has stopped trying: nothing more will arrive.
GAVE_UP_STATES = frozenset({ConnectionState.REFUSED, ConnectionState.FAILED})


@dataclass(frozen=True)
class ReceiverStats:
    state: ConnectionState
    rtt_ms: float | None  # the latest ping's round trip
    min_rtt_ms: float | None  # the smallest of the recent ones (sent in every FrameAck)
    mbit_per_s: float  # received, over the last rate window
    frames_per_s: float  # frames received over the last rate window
    decode_ms: float | None  # the latest decode
    frames_received: int
    frames_decoded: int
    frames_undecoded: int  # received but not decoded (damaged, or coded against a missing base)
    bytes_received: int  # of every message from the server, all sessions
    cameras_sent: int
    cameras_dropped: int  # replaced by a newer camera before they were sent
    connections: int  # successful handshakes so far
    welcome: Welcome | None
    error: str | None  # the latest error or close reason


class RateMeter:
    """Events and bytes over a sliding window (milliseconds on the client clock)."""

    def __init__(self, window_ms: float) -> None:
        self.window_ms = window_ms
        self._events: collections.deque[tuple[float, int]] = collections.deque()

    def add(self, time_ms: float, nbytes: int = 0) -> None:
        self._events.append((time_ms, nbytes))

    def rates(self, time_ms: float) -> tuple[float, float]:
        """(events per second, bytes per second) over the window ending at ``time_ms``."""
        while self._events and self._events[0][0] < time_ms - self.window_ms:
            self._events.popleft()
        seconds = self.window_ms / 1e3
        return len(self._events) / seconds, sum(n for _, n in self._events) / seconds


class RoundTrips:
    """PING round trips: the latest, and the smallest of the last ``samples`` (8 s at the
    default interval: what a frame acknowledgement reports, queueing left out)."""

    def __init__(self, samples: int = 16) -> None:
        self.latest_ms: float | None = None
        self._recent: collections.deque[float] = collections.deque(maxlen=samples)

    def add(self, rtt_ms: float) -> None:
        self.latest_ms = rtt_ms
        self._recent.append(rtt_ms)

    def smallest_ms(self) -> float | None:
        return min(self._recent) if self._recent else None
