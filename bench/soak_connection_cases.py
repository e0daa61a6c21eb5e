"""Cases of ``bench/soak.py`` on what one connection may cost: connections that never send
HELLO, floods beside a streaming session, a client that never reads, half HTTP headers,
and PINGs that are never read."""

from __future__ import annotations

import asyncio
import resource
import socket
import time
from collections import Counter
from functools import partial
from typing import Any

from bench.soak_clients import (
    CAMERA_HZ,
    CONNECT_ERRORS,
    PeerClosedError,
    RawWs,
    close_frame_in,
    frame_rate,
    longest_gap,
)
from bench.soak_context import (
    Context,
    Outcome,
    attempt_session,
    case,
    mb,
    one_line,
    streaming_session,
)
from bench.soak_messages import Msg, camera_bytes, hello_bytes, ping_bytes, pong_echoes
from bench.soak_server import ServerProcess, cpu_seconds, fd_count, http_json, rss_mb

HALF_HEADER = b"GET /health HTTP/1.1\r\nHost: x\r\n"


@case(
    "squatters",
    load=lambda p: (
        f"10 connections that never send HELLO (reopened when closed); "
        f"{p.squatter_hellos} HELLOs with the token"
    ),
    target="every HELLO welcomed, each within 1 s",
    limit_s=lambda p: 60 + 5 * p.squatter_hellos,
)
async def squatters(ctx: Context) -> Outcome:
    server = await ctx.server()
    closes: Counter[str] = Counter()

    async def squat() -> None:
        while True:
            try:
                peer = await ctx.peer(server, timeout=3.0)
                closes[(await peer.until_closed(None)).label] += 1
            except CONNECT_ERRORS as error:
                closes[f"connect failed ({type(error).__name__})"] += 1
            await asyncio.sleep(0.05)

    tasks = [asyncio.create_task(squat()) for _ in range(10)]
    outcomes: Counter[str] = Counter()
    times: list[float] = []
    try:
        await asyncio.sleep(1.0)
        for _ in range(ctx.plan.squatter_hellos):
            start = time.monotonic()
            outcome, peer = await attempt_session(ctx, server, timeout=3.0)
            elapsed = time.monotonic() - start
            if peer is not None:
                times.append(elapsed)
                outcome = "welcome within 1 s" if elapsed <= 1.0 else "welcome after 1 s"
                await peer.close()
            outcomes[outcome] += 1
            await asyncio.sleep(0.3)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    good = outcomes["welcome within 1 s"]
    slowest = f"slowest welcome {max(times):.2f} s" if times else "no welcome"
    others = {k: v for k, v in outcomes.items() if k != "welcome within 1 s"}
    figure = f"{good}/{ctx.plan.squatter_hellos} welcomed within 1 s ({slowest}); others: {others}"
    details = {"outcomes": outcomes, "welcome_s": times, "squatter_closes": closes}
    return Outcome(figure, good == ctx.plan.squatter_hellos, details)


async def _flood(ctx: Context, kind: str) -> Outcome:
    """A bystander streams alone, then beside a connection flooding ``kind`` messages."""
    server = await ctx.server()
    bystander = await streaming_session(ctx, server, 20.0)
    await asyncio.sleep(1.0)
    base_start = time.monotonic()
    await asyncio.sleep(ctx.plan.flood_baseline_s)
    base_end = time.monotonic()
    flooder = await ctx.peer(server)
    await flooder.hello()
    marker = -1.0

    async def read_flood() -> str:
        try:
            await flooder.until(Msg.PONG, 120.0, partial(pong_echoes, marker))
            return "all answered"
        except PeerClosedError as closed:
            return f"closed {closed.label}"

    flood = [
        camera_bytes(seq, seq * 1e-3) if kind == "camera" else ping_bytes(seq)
        for seq in range(ctx.plan.flood_messages)
    ]
    reader = asyncio.create_task(read_flood())
    start = time.monotonic()
    try:
        for message in flood:
            await flooder.send(message)
            await asyncio.sleep(0)  # a send need not yield: let the bystander read meanwhile
        await flooder.send(ping_bytes(marker))
    except PeerClosedError:
        pass
    sent = time.monotonic() - start
    flood_end = await reader
    done = time.monotonic() - start
    await asyncio.sleep(max(0.0, start + 2.0 - time.monotonic()))  # measure 2 s at least
    end = time.monotonic()
    flooder.abort()
    await bystander.stop()
    base = frame_rate(bystander.frames, base_start, base_end)
    during = frame_rate(bystander.frames, start, end)
    gap = longest_gap(bystander.frames, start, end)
    ratio = during / base if base else 0.0
    figure = (
        f"bystander {during:.1f} frames/s during the flood ({ratio:.0%} of {base:.1f} alone), "
        f"longest gap {gap:.2f} s; {ctx.plan.flood_messages} sent in {sent:.1f} s, "
        f"flooder: {flood_end} after {done:.1f} s"
    )
    if bystander.end is not None:
        figure += f"; bystander closed {bystander.end.label}"
    details: dict[str, Any] = {"baseline_fps": base, "flood_fps": during, "ratio": ratio}
    details |= {"gap_s": gap, "flood_s": done, "flooder": flood_end}
    passed = ratio >= 0.7 and gap <= 0.5 and bystander.end is None
    return Outcome(figure, passed, details)


FLOOD_TARGET = "bystander ≥ 70 % of its frames/s alone, no gap > 0.5 s"


@case(
    "camera_flood",
    load=lambda p: (
        f"{p.flood_messages} CameraUpdates as fast as possible (reading) beside a "
        "160x90 session at 30 Hz"
    ),
    target=FLOOD_TARGET,
    limit_s=lambda p: 180,
)
async def camera_flood(ctx: Context) -> Outcome:
    return await _flood(ctx, "camera")


@case(
    "ping_flood_reading",
    load=lambda p: (
        f"{p.flood_messages} PINGs as fast as possible (reading) beside a 160x90 session at 30 Hz"
    ),
    target=FLOOD_TARGET,
    limit_s=lambda p: 180,
)
async def ping_flood_reading(ctx: Context) -> Outcome:
    return await _flood(ctx, "ping")


async def _raw_session(ctx: Context, server: ServerProcess) -> RawWs:
    """A ``RawWs`` with a 4 KiB receive buffer that has sent HELLO (its session counted)."""
    raw = ctx.raw(server, rcvbuf=4096)
    raw.queue(RawWs.frame(hello_bytes(server.protocol_version)))
    raw.flush(2.0)
    await ctx.wait_sessions(server, 1, 5.0)
    return raw


@case(
    "non_reading",
    load=lambda p: "HELLO, then a camera at 30 Hz, never reading (4 KiB receive buffer)",
    target="the server drops it within 30 s",
    limit_s=lambda p: p.non_reading_limit_s + 60,
)
async def non_reading(ctx: Context) -> Outcome:
    server = await ctx.server()
    raw = await _raw_session(ctx, server)
    start = next_poll = time.monotonic()
    gone: float | None = None
    closed: float | None = None
    how, seq, skipped = "", 0, 0
    while (now := time.monotonic()) - start < ctx.plan.non_reading_limit_s:
        if closed is None:
            try:
                skipped += not raw.queue(RawWs.frame(camera_bytes(seq, now - start)))
                seq += 1
                raw.flush(0.0)
            except ConnectionError as error:
                closed, how = now - start, f"{type(error).__name__} on send"
        if gone is None and now >= next_poll:
            next_poll += 0.5
            if await ctx.sessions(server) == 0:
                gone = time.monotonic() - start
        if gone is not None and (closed is not None or now - start > gone + 3.0):
            break
        await asyncio.sleep(1.0 / CAMERA_HZ)
    data, end = raw.drain(2.0)  # now read what the server left, to see how it ended
    close = close_frame_in(data)
    if closed is None and end != "open":
        closed, how = time.monotonic() - start, f"{end} once read"
    code = f", close frame {close[0]} {close[1][:60]!r}" if close else ""
    limit = ctx.plan.non_reading_limit_s
    session = f"gone from /health after {gone:.1f} s" if gone else f"open after {limit:.0f} s"
    socket_end = f"{how} after {closed:.1f} s{code}" if closed else "still open"
    figure = f"session {session}; socket: {socket_end}; {seq} cameras sent, {skipped} not sent"
    details = {"session_gone_s": gone, "socket_closed_s": closed, "how": how, "close": close}
    return Outcome(figure, gone is not None and gone <= 30.0 and closed is not None, details)


@case(
    "half_headers",
    load=lambda p: "1,000 sockets sending half an HTTP request header",
    target="all closed by the server within ~10 s (≤ 12 s)",
    limit_s=lambda p: max(p.half_header_checks_s) + 90,
)
async def half_headers(ctx: Context) -> Outcome:
    server = await ctx.server()
    server.dirty = True
    count = 1000
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < count + 500:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(count + 500, hard), hard))
    fds = {"before": fd_count(server.pid)}
    sockets: list[socket.socket] = []
    connect_error = ""
    for _ in range(count):
        try:
            sock = socket.create_connection(("127.0.0.1", server.port), timeout=5.0)
        except OSError as error:
            connect_error = f"; connect failed after {len(sockets)}: {type(error).__name__}"
            break
        ctx.on_exit(sock.close)
        sock.sendall(HALF_HEADER)
        sock.setblocking(False)
        sockets.append(sock)
    sent = time.monotonic()
    fds["all open"] = fd_count(server.pid)
    health, body = await ctx.health(server, timeout=5.0)
    health_text = f"{health} {one_line(body, 70)}" if health != 200 else "200"
    still_open = set(sockets)
    closed_at: dict[float, int] = {}
    last_close: float | None = None
    checks = sorted(ctx.plan.half_header_checks_s)
    while checks:
        for sock in list(still_open):
            try:
                ended = sock.recv(4096) == b""  # data (an error reply) alone is not a close
            except BlockingIOError:
                ended = False
            except OSError:
                ended = True
            if ended:
                still_open.discard(sock)
                sock.close()
                last_close = time.monotonic() - sent
        elapsed = time.monotonic() - sent
        while checks and (elapsed >= checks[0] or not still_open):
            closed_at[checks.pop(0)] = len(sockets) - len(still_open)
            fds[f"at {elapsed:.0f} s"] = fd_count(server.pid)
        await asyncio.sleep(0.25)
    for sock in sockets:
        sock.close()
    await asyncio.sleep(1.0)
    fds["after closing ours"] = fd_count(server.pid)
    counts = ", ".join(f"{n}/{len(sockets)} at {t:g} s" for t, n in closed_at.items())
    last = f"last at {last_close:.1f} s" if last_close is not None else "none closed"
    figure = (
        f"closed by the server: {counts} ({last}); server fds {fds}; /health while open: "
        f"{health_text}{connect_error}"
    )
    passed = not still_open and len(sockets) == count and (last_close or 0.0) <= 12.0
    return Outcome(figure, passed, {"closed": closed_at, "last_close_s": last_close, "fds": fds})


@case(
    "ping_flood",
    load=lambda p: (
        f"PINGs as fast as the socket takes them for {p.ping_flood_s:g} s, never reading"
    ),
    target="server RSS growth ≤ 20 MB, and the server closes the client",
    limit_s=lambda p: p.ping_flood_s + 90,
)
async def ping_flood(ctx: Context) -> Outcome:
    server = await ctx.server(fresh=True)
    server.dirty = True
    raw = await _raw_session(ctx, server)
    ping = RawWs.frame(ping_bytes(1.0))
    batch = ping * 2000
    base, cpu_start = rss_mb(server.pid) or 0.0, cpu_seconds(server.pid)
    samples = [(0.0, base)]
    start = next_sample = time.monotonic()
    gone: float | None = None  # when its session left /health
    failed: tuple[float, str] | None = None  # when a send failed
    while (now := time.monotonic()) - start < ctx.plan.ping_flood_s:
        if len(raw.pending) < len(batch):
            raw.pending += batch
        try:
            raw.flush(0.1)
        except ConnectionError as error:
            failed = (now - start, type(error).__name__)
            break
        if now >= next_sample:
            samples.append((now - start, rss_mb(server.pid) or 0.0))
            next_sample += 0.5
            health = http_json(server.port, "/health", 1.0)[1]
            if gone is None and isinstance(health, dict) and health.get("sessions") == 0:
                gone = now - start
    flood_s = time.monotonic() - start
    cpu = (cpu_seconds(server.pid) - cpu_start) / flood_s
    samples.append((flood_s, rss_mb(server.pid) or 0.0))
    pings = raw.sent_bytes // len(ping)
    linger = 3.0 if ctx.plan.quick else 15.0
    data, end = raw.drain(linger)  # now read: a close frame, and whether the server hung up
    close = close_frame_in(data)
    raw.close()
    peak = max(rss for _, rss in samples)
    await asyncio.sleep(3.0)
    after = rss_mb(server.pid)
    left = f"session left /health after {gone:.1f} s" if gone is not None else "session stayed"
    if close is not None:
        client = f"close frame {close[0]} {close[1][:60]!r} found when read"
    elif failed is not None:
        client = f"aborted ({failed[1]} on send at {failed[0]:.1f} s)"
    else:
        client = "no close frame"
    tcp = {"open": f"TCP still open {linger:g} s later", "EOF": "TCP closed", "RST": "TCP reset"}
    figure = (
        f"server RSS {base:.0f} → peak {peak:.0f} MB (+{peak - base:.0f}), {mb(after)} MB 3 s "
        f"after; {pings} PINGs in {flood_s:.1f} s, server CPU {cpu:.0%}; {left}; {client}, "
        f"{tcp[end] if failed is None else 'TCP reset'}"
    )
    details = {"rss_samples": samples, "pings": pings, "session_gone_s": gone, "close": close}
    details |= {"tcp": end, "send_failed": failed, "after_mb": after, "server_cpu": cpu}
    closed = close is not None or failed is not None or end != "open"
    return Outcome(figure, peak - base <= 20.0 and closed, details)
