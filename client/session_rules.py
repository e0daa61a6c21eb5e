"""The client's session rules, without I/O: what a close or error means, what a failed
connection is called, and how long start-up keeps trying (``rwarp.client.receiver`` runs them).

* A close that the same ``Hello`` would meet again (``FINAL_CLOSE_CODES``) ends the session
  for good: ``RefusedError``. Anything else is retried.
* Before the first ``Welcome``, ``FirstConnection`` bounds the retries by a connect timeout
  and words the one notice per cause that tells the user what is going on.
* A server that has sent nothing for ``silence_limit_s`` is taken for gone
  (``SilentServerError``); ``HeardConnection`` notes when its last bytes arrived.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import socket
import time
from collections.abc import Coroutine
from dataclasses import dataclass
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection
from websockets.uri import parse_uri

from rwarp.common.protocol import CloseCode, ErrorMessage, Hello, ProtocolError, SessionSettings

# Error codes with which the server refuses a SessionSettings and keeps the session.
SETTINGS_REFUSALS = frozenset({CloseCode.INVALID_DATA, CloseCode.INTERNAL_ERROR})
# Closes that the same Hello would meet again: retrying cannot help.
FINAL_CLOSE_CODES = frozenset(
    {
        CloseCode.POLICY_VIOLATION,
        CloseCode.PROTOCOL_ERROR,
        CloseCode.UNSUPPORTED,
        CloseCode.INVALID_DATA,
        CloseCode.MESSAGE_TOO_BIG,
    }
)
# A server that has sent no byte this long (no frame, no PONG to the PINGs every 0.5 s) is
# taken for gone and the receiver reconnects: a hung server (paused, deadlocked) keeps its
# connection open and would otherwise freeze the view. Bytes, not messages: a large frame
# crossing a slow link keeps its bytes coming (a PONG behind it does not).
SILENCE_TIMEOUT_S = 1.5
SILENCE_ROUND_TRIPS = 3.0  # on a link slower than that, this many round trips instead
# The shortest opening handshake tried near the connect deadline: a loaded loopback server
# may take a moment to accept.
MIN_ATTEMPT_S = 0.5
REFUSED_CAUSE = "connection refused"


class RefusedError(Exception):
    """The server closed the session for good (see ``FINAL_CLOSE_CODES``)."""


class ServerError(Exception):
    """The server answered ``Hello`` with an error worth retrying (busy, shutting down,
    internal error)."""


def check_server_url(url: str) -> None:
    """``ValueError`` unless ``url`` is a ws:// or wss:// address."""
    try:
        parse_uri(url)
    except websockets.InvalidURI as error:
        raise ValueError(f"--server: {error}") from None


def hello_refusal(reply: ErrorMessage) -> Exception:
    """The exception for an ``ErrorMessage`` in place of ``Welcome``."""
    reason = f"server error {reply.code}: {reply.message}"
    return RefusedError(reason) if reply.code in FINAL_CLOSE_CODES else ServerError(reason)


def raise_if_final_code(code: int | None, reason: str | None) -> None:
    if code in FINAL_CLOSE_CODES:
        raise RefusedError(f"closed by the server ({code}): {reason or 'no reason given'}")


def raise_if_final(closed: websockets.ConnectionClosed) -> None:
    if closed.rcvd is not None:
        raise_if_final_code(closed.rcvd.code, closed.rcvd.reason)


def merged(hello: Hello, asked: list[SessionSettings]) -> Hello:
    """``hello`` with the settings asked for since applied in order (the next ``Hello``)."""
    for settings in asked:
        hello = settings.applied_to(hello)
    return hello


def describe(error: BaseException) -> str:
    """The receiver's ``error`` text for a lost or failed connection."""
    if isinstance(error, websockets.ConnectionClosed) and error.rcvd is not None:
        return f"connection closed ({error.rcvd.code}): {error.rcvd.reason or 'no reason'}"
    if isinstance(error, ServerError):
        return str(error)
    return f"{type(error).__name__}: {error}" if str(error) else type(error).__name__


@dataclass(frozen=True)
class Failure:
    """Why one connection attempt failed, in words for a user."""

    cause: str  # e.g. "connection refused", "server error 1011: internal server error"
    reached: bool  # whether something answered at the address


def failure_of(error: BaseException) -> Failure:
    """Name the cause of a failed attempt; ``reached``: a server answered at all."""
    if isinstance(error, ServerError):
        return Failure(str(error), reached=True)
    # TimeoutError and ConnectionRefusedError are OSErrors: test them first.
    if isinstance(error, TimeoutError):
        return Failure("timed out without an answer", reached=False)
    if isinstance(error, ConnectionRefusedError) or (
        # Several addresses (localhost: ::1 and 127.0.0.1) fail as one plain OSError.
        isinstance(error, OSError) and f"[Errno {errno.ECONNREFUSED}]" in str(error)
    ):
        return Failure(REFUSED_CAUSE, reached=False)
    if isinstance(error, socket.gaierror):
        return Failure(f"host not found: {error.strerror}", reached=False)
    if isinstance(error, OSError):
        return Failure(error.strerror or str(error) or type(error).__name__, reached=False)
    if isinstance(error, websockets.InvalidStatus):
        status = error.response.status_code
        return Failure(f"HTTP {status} instead of a websocket (not a rwarp /ws?)", reached=True)
    if isinstance(error, websockets.ConnectionClosed):
        if error.rcvd is None:
            return Failure("the connection dropped", reached=True)
        reason = error.rcvd.reason or "no reason given"
        return Failure(f"closed by the server ({error.rcvd.code}): {reason}", reached=True)
    if isinstance(error, ProtocolError | websockets.InvalidHandshake):
        return Failure(f"not a rwarp server ({error})", reached=True)
    return Failure(describe(error), reached=True)


class FirstConnection:
    """Start-up: keep retrying until the first ``Welcome`` or ``timeout_s`` after ``start_s``.

    ``failed`` takes each failed attempt and answers whether to give up; ``notice`` words
    a cause not yet reported (one line per distinct cause, so retries do not spam).
    Times are seconds on any monotonic clock; ``timeout_s=None`` retries for ever.
    """

    def __init__(self, url: str, timeout_s: float | None, start_s: float) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.deadline_s = None if timeout_s is None else start_s + timeout_s
        self.last: Failure | None = None
        self._reported: set[str] = set()

    def remaining_s(self, now_s: float) -> float | None:
        return None if self.deadline_s is None else self.deadline_s - now_s

    def wait_s(self, delay_s: float, now_s: float) -> float:
        """The backoff ``delay_s``, cut short so that the last try falls on the deadline."""
        remaining = self.remaining_s(now_s)
        return delay_s if remaining is None else min(delay_s, max(remaining, 0.0))

    def open_timeout_s(self, handshake_timeout_s: float, now_s: float) -> float:
        """How long the next opening handshake may take: not much past the deadline."""
        remaining = self.remaining_s(now_s)
        if remaining is None:
            return handshake_timeout_s
        return min(handshake_timeout_s, max(remaining, MIN_ATTEMPT_S))

    def failed(self, error: BaseException, now_s: float) -> bool:
        """Record a failed attempt; ``True`` when the deadline has passed: give up."""
        self.last = failure_of(error)
        remaining = self.remaining_s(now_s)
        return remaining is not None and remaining <= 0.0

    def notice(self) -> str | None:
        """A line about the latest failure the first time its cause is seen, else ``None``."""
        failure = self.last
        if failure is None or failure.cause in self._reported:
            return None
        self._reported.add(failure.cause)
        until = "" if self.timeout_s is None else f" for up to {self.timeout_s:g} s"
        if failure.reached:
            return f"{self.url}: {failure.cause}; retrying{until}"
        return f"no server at {self.url} yet ({failure.cause}); retrying{until}"

    def gave_up(self) -> str:
        """The one-line reason for giving up (after ``failed`` answered ``True``)."""
        assert self.last is not None and self.timeout_s is not None
        tried = f"tried for {self.timeout_s:g} s"
        if self.last.reached:
            return f"no session from {self.url}: {self.last.cause} ({tried})"
        if self.last.cause == REFUSED_CAUSE:  # the host is there, the server is not
            tried += '; is "rwarp serve" running?'
        return f"no server at {self.url}: {self.last.cause} ({tried})"


async def until_stopped(stopping: asyncio.Event, session: Coroutine[Any, Any, None]) -> None:
    """Run ``session`` until it ends or ``stopping`` is set (then it is cancelled)."""
    task = asyncio.ensure_future(session)
    stopper = asyncio.ensure_future(stopping.wait())
    await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
    stopper.cancel()
    if not task.done():
        task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def as_bytes(data: str | bytes) -> bytes:
    if isinstance(data, str):
        raise ProtocolError("the server sent a text message; rwarp messages are binary")
    return data


class SilentServerError(TimeoutError):
    """The server sent nothing for ``silence_limit_s`` (retried)."""


def silence_limit_s(timeout_s: float, round_trip_ms: float) -> float:
    """How long a server may send nothing: ``timeout_s``, or on a link with a longer round
    trip (the connection's latest PONG's, else its Hello's), ``SILENCE_ROUND_TRIPS`` of it."""
    return max(timeout_s, SILENCE_ROUND_TRIPS * round_trip_ms / 1e3)


class HeardConnection(ClientConnection):
    """A client connection that knows how long no byte has arrived (``silent_s``)."""

    heard_s = 0.0  # monotonic: when the connection opened or bytes last arrived

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.heard_s = time.monotonic()
        super().connection_made(transport)

    def data_received(self, data: bytes) -> None:
        self.heard_s = time.monotonic()
        super().data_received(data)

    def silent_s(self) -> float:
        return time.monotonic() - self.heard_s
