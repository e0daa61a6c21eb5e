"""What a case of ``bench/soak.py`` is, and the ``Context`` it runs in.

A case gets a ``Context`` (servers, clients, the durations of the run) and returns an
``Outcome``: one line of figures for the table, whether the target was met, and the numbers
behind it. Cases never assert: a server that fails a target is a result, not an error.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.soak_clients import CONNECT_ERRORS, Peer, PeerClosedError, RawWs, Streamer
from bench.soak_messages import Msg, camera_bytes
from bench.soak_server import ServerProcess, ServerSpec, http_json


@dataclass(frozen=True)
class Plan:
    """How long and how hard each case runs: the full run, or ``--quick`` (about 3 minutes)."""

    quick: bool
    squatter_hellos: int
    non_reading_limit_s: float
    ping_flood_s: float
    flood_baseline_s: float
    flood_messages: int
    hang_limit_s: float
    restart_wait_s: float
    kill_limit_s: float
    half_header_checks_s: tuple[float, ...]
    render_memory_s: float
    fuzz_messages: int
    soak_s: float
    soak_warmup_s: float
    soak_sample_s: float


FULL = Plan(False, 30, 60, 20, 8, 10_000, 15, 15, 30, (5, 10, 20), 10, 10_000, 600, 60, 10)
QUICK = Plan(True, 10, 32, 6, 3, 10_000, 7, 4, 11, (5, 10), 6, 1_000, 60, 20, 5)


class Context:
    """Servers (from the runner's pool), clients, and everything to close when a case ends."""

    def __init__(
        self, plan: Plan, out_dir: Path, get_server: Callable[[ServerSpec, bool], ServerProcess]
    ) -> None:
        self.plan, self.out_dir = plan, out_dir
        self.servers: list[ServerProcess] = []
        self._get_server = get_server
        self._log_starts: dict[int, int] = {}
        self._peers: list[Peer] = []
        self._stack = ExitStack()

    async def server(self, spec: ServerSpec | None = None, fresh: bool = False) -> ServerProcess:
        """A running server for ``spec``; ``fresh``: one no other case has used."""
        server = await asyncio.to_thread(self._get_server, spec or ServerSpec(), fresh)
        self._log_starts[id(server)] = server.log_path.stat().st_size
        self.servers.append(server)
        return server

    def log(self, server: ServerProcess) -> str:
        """What the server wrote (stdout and stderr) since this case got it."""
        with server.log_path.open("rb") as handle:
            handle.seek(self._log_starts.get(id(server), 0))
            return handle.read().decode(errors="replace")

    def tracebacks(self, server: ServerProcess) -> int:
        return self.log(server).count("Traceback (most recent call last)")

    async def health(self, server: ServerProcess, timeout: float = 2.0) -> tuple[int | None, Any]:
        return await asyncio.to_thread(http_json, server.port, "/health", timeout)

    async def sessions(self, server: ServerProcess) -> int | None:
        body = (await self.health(server))[1]
        return body.get("sessions") if isinstance(body, dict) else None

    async def wait_sessions(self, server: ServerProcess, count: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while await self.sessions(server) != count:
            if time.monotonic() > deadline:
                return False
            await asyncio.sleep(0.1)
        return True

    async def peer(self, server: ServerProcess, query: str = "", timeout: float = 5.0) -> Peer:
        peer = await Peer.open(server.port, server.protocol_version, query, timeout)
        self._peers.append(peer)
        return peer

    def raw(self, server: ServerProcess, rcvbuf: int | None = None) -> RawWs:
        raw = RawWs(server.port, rcvbuf)
        self._stack.callback(raw.close)
        return raw

    def on_exit(self, function: Callable[..., Any], *args: Any) -> None:
        self._stack.callback(function, *args)

    def close_all(self) -> None:
        for peer in self._peers:
            peer.abort()
        self._stack.close()


async def attempt_session(
    ctx: Context, server: ServerProcess, timeout: float = 3.0, query: str = "", **hello: Any
) -> tuple[str, Peer | None]:
    """Connect and send HELLO: ("welcome", the peer), or (what happened instead, None)."""
    try:
        peer = await ctx.peer(server, query, timeout)
    except CONNECT_ERRORS as error:
        return f"connect failed ({type(error).__name__})", None
    try:
        await peer.hello(timeout, **hello)
        return "welcome", peer
    except PeerClosedError as closed:
        return f"closed {closed.label}", None
    except TimeoutError:
        peer.abort()
        return f"no answer within {timeout:g} s", None


async def session_frame(
    ctx: Context, server: ServerProcess, scene: str, timeout: float = 10.0
) -> str:
    """``"frame"`` when a new session for ``scene`` gets a frame for its camera, else why not."""
    outcome, peer = await attempt_session(ctx, server, timeout, scene=scene)
    if peer is None:
        return outcome
    try:
        await peer.send(camera_bytes(0, 0.0))
        await peer.until(Msg.FRAME, timeout)
        await peer.close()
        return "frame"
    except PeerClosedError as closed:
        return f"closed {closed.label} before a frame"
    except TimeoutError:
        peer.abort()
        return f"no frame within {timeout:g} s"


async def first_frames(streamer: Streamer, count: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while len(streamer.frames) < count and streamer.end is None:
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(0.05)
    return streamer.end is None


async def streaming_session(ctx: Context, server: ServerProcess, first_frame_s: float) -> Streamer:
    """A started ``Streamer`` on a new session, once it has its first frame (or after
    ``first_frame_s`` without one)."""
    streamer = Streamer(await ctx.peer(server))
    await streamer.peer.hello()
    streamer.start()
    await first_frames(streamer, 1, first_frame_s)
    return streamer


@dataclass
class Outcome:
    figure: str  # one line for the table
    passed: bool
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Case:
    name: str
    load: Callable[[Plan], str]
    target: str
    limit_s: Callable[[Plan], float]  # the runner stops the case after this long
    run: Callable[[Context], Awaitable[Outcome]]


def case(
    name: str, load: Callable[[Plan], str], target: str, limit_s: Callable[[Plan], float]
) -> Callable[[Callable[[Context], Awaitable[Outcome]]], Case]:
    """Make the decorated coroutine function a ``Case`` (``bench/soak.py`` lists them)."""

    def make(run: Callable[[Context], Awaitable[Outcome]]) -> Case:
        return Case(name, load, target, limit_s, run)

    return make


def mb(value: float | None) -> str:
    return "?" if value is None else f"{value:.0f}"


def one_line(text: object, limit: int = 160) -> str:
    return " ".join(str(text).split())[:limit]
