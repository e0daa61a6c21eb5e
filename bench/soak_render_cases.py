"""Cases of ``bench/soak.py`` on the render process and on time: its memory after a large
session, a render process stopped or killed under a session, and the soak itself."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from typing import Any

from bench.soak_clients import Streamer
from bench.soak_context import (
    Context,
    Outcome,
    attempt_session,
    case,
    mb,
    one_line,
    session_frame,
    streaming_session,
)
from bench.soak_server import ServerProcess, proc_state, rss_mb


@case(
    "render_memory",
    load=lambda p: f"one 1280x720 session, guard band 0.2, streaming {p.render_memory_s:g} s",
    target="render RSS 5 s after the close ≤ before + 50 MB",
    limit_s=lambda p: p.render_memory_s + 120,
)
async def render_memory(ctx: Context) -> Outcome:
    server = await ctx.server(fresh=True)
    warm = await session_frame(ctx, server, "thesis", timeout=60.0)  # scene loaded, compiled
    await ctx.wait_sessions(server, 0, 5.0)
    await asyncio.sleep(1.0)
    pid = server.render_pid()
    before, server_before = rss_mb(pid), rss_mb(server.pid)
    peer = await ctx.peer(server)
    await peer.hello(30.0, width=1280, height=720, guard_band=0.2)
    streamer = Streamer(peer)
    streamer.start()
    peak = before or 0.0
    end = time.monotonic() + ctx.plan.render_memory_s
    while time.monotonic() < end:
        peak = max(peak, rss_mb(pid) or 0.0)
        await asyncio.sleep(0.25)
    await streamer.stop()
    await ctx.wait_sessions(server, 0, 5.0)
    await asyncio.sleep(5.0)
    after, server_after = rss_mb(pid), rss_mb(server.pid)
    growth = (after or 0.0) - (before or 0.0)
    figure = (
        f"render RSS {mb(before)} → peak {peak:.0f} → {mb(after)} MB 5 s after the close "
        f"({growth:+.0f}); {len(streamer.frames)} frames; server RSS {mb(server_before)} → "
        f"{mb(server_after)} MB"
    )
    if server.render_pid() != pid:
        figure += "; the render process changed"
    details = {"before_mb": before, "peak_mb": peak, "after_mb": after, "warm_up": warm}
    return Outcome(figure, before is not None and after is not None and growth <= 50.0, details)


NO_RENDER_PROCESS = "no render process found among the server's children"


async def _streaming_render(ctx: Context) -> tuple[ServerProcess, Streamer, int | None]:
    """A fresh server (marked damaged: the case harms it), a session streaming from it, and
    its render process."""
    server = await ctx.server(fresh=True)
    server.dirty = True
    streamer = await streaming_session(ctx, server, 30.0)
    return server, streamer, server.render_pid()


@case(
    "hang",
    load=lambda p: "SIGSTOP of the render process while a 160x90 session streams",
    target='/health answers 503 "degraded" within 5 s',
    limit_s=lambda p: p.hang_limit_s + p.restart_wait_s + 90,
)
async def hang(ctx: Context) -> Outcome:
    server, streamer, pid = await _streaming_render(ctx)
    if pid is None:
        await streamer.stop()
        return Outcome(NO_RENDER_PROCESS, False)
    server.hold(pid)
    os.kill(pid, signal.SIGSTOP)
    start = time.monotonic()
    degraded: float | None = None
    last: tuple[Any, Any] = (None, None)
    while time.monotonic() - start < ctx.plan.hang_limit_s:
        code, body = await ctx.health(server, timeout=1.0)
        last = (code, body.get("status") if isinstance(body, dict) else one_line(body, 40))
        if code == 503 and last[1] == "degraded":
            degraded = time.monotonic() - start
            break
        await asyncio.sleep(0.1)
    replaced: float | None = None
    wait_end = time.monotonic() + ctx.plan.restart_wait_s
    while time.monotonic() < wait_end:
        new = server.render_pid()
        gone = proc_state(pid) in (None, "Z") and new not in (None, pid)
        if gone and (await ctx.health(server, timeout=1.0))[0] == 200:
            replaced = time.monotonic() - start
            break
        await asyncio.sleep(0.25)
    if proc_state(pid) not in (None, "Z"):
        os.kill(pid, signal.SIGCONT)
    await streamer.stop()
    seen = (
        f"503 degraded after {degraded:.1f} s"
        if degraded is not None
        else (f"no 503 within {ctx.plan.hang_limit_s:g} s (last: {last[0]} {last[1]!r})")
    )
    restart = f"replaced after {replaced:.1f} s" if replaced else "not replaced"
    session = streamer.end.label if streamer.end else "still open"
    figure = f"{seen}; stopped process {restart}; the session: {session}"
    details = {"degraded_s": degraded, "last_health": last, "replaced_s": replaced}
    return Outcome(figure, degraded is not None and degraded <= 5.0, details)


@case(
    "kill",
    load=lambda p: "SIGKILL of the render process while a 160x90 session streams",
    target="the session closed 1011 naming the render process; a new session's frame within "
    "10 s; no zombie",
    limit_s=lambda p: p.kill_limit_s + 90,
)
async def kill(ctx: Context) -> Outcome:
    server, streamer, pid = await _streaming_render(ctx)
    if pid is None:
        await streamer.stop()
        return Outcome(NO_RENDER_PROCESS, False)
    os.kill(pid, signal.SIGKILL)
    start = time.monotonic()

    async def state_later() -> str | None:
        await asyncio.sleep(3.0)
        return proc_state(pid)

    zombie_check = asyncio.create_task(state_later())
    while streamer.end is None and time.monotonic() - start < 5.0:
        await asyncio.sleep(0.05)
    closed = streamer.end
    recovered: float | None = None
    last = ""
    while recovered is None and time.monotonic() - start < ctx.plan.kill_limit_s:
        last = await session_frame(ctx, server, "thesis", timeout=2.0)
        if last == "frame":
            recovered = time.monotonic() - start
        else:
            await asyncio.sleep(0.5)
    state = await zombie_check
    await streamer.stop()
    dead = {None: "reaped", "Z": "a ZOMBIE"}.get(state, f"state {state}")
    session = closed.label if closed else "not closed within 5 s"
    again = (
        f"a new session's frame after {recovered:.1f} s"
        if recovered is not None
        else f"no new session's frame within {ctx.plan.kill_limit_s:g} s (last: {last})"
    )
    figure = f"session: {session}; {again}; the killed process 3 s later: {dead}"
    named = bool(closed and closed.code == 1011 and "render" in closed.reason.lower())
    passed = named and recovered is not None and recovered <= 10.0 and state != "Z"
    details = {"close": session, "recovered_s": recovered, "state_after_3s": state}
    return Outcome(figure, passed, details)


async def _soak_client(
    ctx: Context, server: ServerProcess, index: int, stop: asyncio.Event, stats: dict[str, Any]
) -> None:
    """One of the soak's clients: streams and pings until ``stop``, reconnecting if dropped."""
    while not stop.is_set():
        outcome, peer = await attempt_session(ctx, server, timeout=10.0)
        if peer is None:
            stats["refused"].append(outcome)
            await asyncio.sleep(1.0)
            continue
        streamer = Streamer(peer, phase=0.8 * index, ping_every_s=1.0)
        streamer.start()
        while not stop.is_set() and streamer.end is None:
            await asyncio.sleep(0.2)
        await streamer.stop()
        stats["frames"] += len(streamer.frames)
        stats["rtts_ms"] += streamer.rtts_ms
        if streamer.end is not None:
            stats["disconnects"].append(streamer.end.label)
            await asyncio.sleep(1.0)


@case(
    "soak",
    load=lambda p: (
        f"8 clients at 160x90 for {p.soak_s:g} s: camera at 30 Hz on an orbit, "
        "every frame read, a PING a second"
    ),
    target="server and render RSS growth ≤ 5 % after the warm-up; no disconnects",
    limit_s=lambda p: p.soak_s + 120,
)
async def soak(ctx: Context) -> Outcome:
    server = await ctx.server(fresh=True)
    stop = asyncio.Event()
    stats: list[dict[str, Any]] = [
        {"frames": 0, "rtts_ms": [], "disconnects": [], "refused": []} for _ in range(8)
    ]
    tasks = [
        asyncio.create_task(_soak_client(ctx, server, i, stop, s)) for i, s in enumerate(stats)
    ]
    samples: list[dict[str, Any]] = []
    start = time.monotonic()
    while True:
        elapsed = time.monotonic() - start
        render = rss_mb(server.render_pid())
        samples.append({"t": elapsed, "server_mb": rss_mb(server.pid), "render_mb": render})
        if elapsed >= ctx.plan.soak_s:
            break
        await asyncio.sleep(min(ctx.plan.soak_sample_s, ctx.plan.soak_s - elapsed))
    stop.set()
    await asyncio.gather(*tasks)
    warm = next(s for s in samples if s["t"] >= ctx.plan.soak_warmup_s)
    growth: dict[str, float] = {}
    for key in ("server_mb", "render_mb"):
        first, last = warm[key], samples[-1][key]
        growth[key] = 100.0 * (last - first) / first if first and last else float("nan")
    fps = sorted(s["frames"] / ctx.plan.soak_s for s in stats)
    rtts = sorted(rtt for s in stats for rtt in s["rtts_ms"])
    disconnects = [label for s in stats for label in s["disconnects"]]
    refused = [label for s in stats for label in s["refused"]]
    rtt = f"{rtts[len(rtts) // 2]:.1f} / {rtts[int(0.99 * (len(rtts) - 1))]:.1f}" if rtts else "?"
    figure = (
        f"RSS growth from {warm['t']:.0f} s: server {growth['server_mb']:+.1f} % "
        f"({mb(warm['server_mb'])} → {mb(samples[-1]['server_mb'])} MB), render "
        f"{growth['render_mb']:+.1f} % ({mb(warm['render_mb'])} → "
        f"{mb(samples[-1]['render_mb'])} MB); frames/s per client {fps[0]:.1f}..{fps[-1]:.1f}; "
        f"ping RTT median / p99 {rtt} ms; disconnects {len(disconnects)}, refused {len(refused)}"
    )
    details = {"rss_samples": samples, "warmup_s": ctx.plan.soak_warmup_s, "growth_pct": growth}
    details |= {"fps_per_client": fps, "disconnects": disconnects, "refused": refused}
    passed = all(g <= 5.0 for g in growth.values()) and not disconnects and not refused
    return Outcome(figure, passed, details)
