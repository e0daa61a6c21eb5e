"""What one connection may cost the server: a message rate and a bounded outbox.

A session's receive loop takes every message off the socket as fast as it comes (camera
updates are only peeked at, see ``rwarp.server.session``), so these bounds are what keeps one
client's flood from growing memory or starving the other sessions of the event loop.
"""

from __future__ import annotations

import time
from collections import deque

# Pongs and error messages waiting to be written. A client that reads nothing fills this in
# a few seconds at the PING limit and is closed instead of growing the server's memory.
MAX_OUTBOX_MESSAGES = 64
MAX_OUTBOX_BYTES = 256 * 1024


class OutboxFullError(Exception):
    """More messages wait for a client than ``MAX_OUTBOX_MESSAGES`` or ``MAX_OUTBOX_BYTES``."""


class TokenBucket:
    """``rate`` events a second on average, ``burst`` at once."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self._tokens = burst
        self._at = time.monotonic()

    def take(self) -> float:
        """Spend one token: 0.0 if there was one, else the seconds until there is one."""
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return 0.0
        return (1.0 - self._tokens) / self.rate


class Outbox:
    """Serialised messages waiting for the send loop, bounded in count and bytes."""

    def __init__(
        self, max_messages: int = MAX_OUTBOX_MESSAGES, max_bytes: int = MAX_OUTBOX_BYTES
    ) -> None:
        self.max_messages = max_messages
        self.max_bytes = max_bytes
        self._queue: deque[bytes] = deque()
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self._queue)

    def append(self, data: bytes) -> None:
        if len(self._queue) >= self.max_messages or self.nbytes + len(data) > self.max_bytes:
            raise OutboxFullError(
                f"the client reads too slowly: {len(self._queue)} messages "
                f"({self.nbytes} bytes) are still waiting to be sent"
            )
        self._queue.append(data)
        self.nbytes += len(data)

    def popleft(self) -> bytes:
        data = self._queue.popleft()
        self.nbytes -= len(data)
        return data
