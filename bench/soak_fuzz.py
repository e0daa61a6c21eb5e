"""The fuzz case of ``bench/soak.py`` and its generator of broken messages."""

from __future__ import annotations

import asyncio
import random
import time
from collections import Counter
from functools import partial
from typing import Any

import numpy as np

from bench.soak_clients import PeerClosedError
from bench.soak_context import Context, Outcome, attempt_session, case, session_frame
from bench.soak_messages import (
    Msg,
    array_map,
    camera_bytes,
    decode,
    hello_bytes,
    pack,
    ping_bytes,
    pong_echoes,
)
from bench.soak_server import ServerSpec

FIELD_NAMES = [
    "type", "version", "token", "scene", "width", "height", "smooth_normals", "codec",
    "quality", "guard_band", "seq", "client_time_ms", "view", "fov_y_deg", "near", "far",
    "session_id", "scenes", "code", "message", "payload", "x", "",
]  # fmt: skip
SCALARS: list[Any] = [
    0, 1, -1, 16, 4096, 4097, 2**31, 2**63 - 1, -(2**63), 2**64 - 1, 0.0, -0.0, 1e308,
    float("nan"), float("inf"), float("-inf"), 5e-324, "", "thesis", "rough", "lossy", "aware",
    "../etc/passwd", "x" * 300, "\u00e9\u2603", "\x00", None, True, False, b"", b"\xff" * 64,
]  # fmt: skip


def _random_value(rng: random.Random, depth: int = 0) -> Any:
    pick = rng.randrange(8 if depth < 2 else 5)
    if pick == 0:
        return rng.choice(SCALARS)
    if pick == 1:
        return rng.uniform(-1e3, 1e3)
    if pick == 2:
        return rng.randbytes(rng.randrange(130))
    if pick == 3:
        return rng.randrange(-5, 5000)
    if pick == 4:
        dtype = rng.choice(["<f8", "<f4", ">f8", "<i4", "", "f8"])
        shape = rng.choice([[4, 4], [4.0, 4.0], [3], [4, 4, 1], [], [-4, -4], [True, 4]])
        data = rng.choice([rng.randbytes(128), rng.randbytes(64), b"", array_map(np.eye(4))])
        return {"dtype": dtype, "shape": shape, "data": data}
    if pick == 5:
        return [_random_value(rng, depth + 1) for _ in range(rng.randrange(5))]
    if pick == 6:
        return {rng.randrange(9): _random_value(rng, depth + 1)}  # a key that is no string
    return {rng.choice(FIELD_NAMES): _random_value(rng, depth + 1) for _ in range(3)}


def fuzz_message(rng: random.Random, version: int) -> tuple[str, bytes]:
    """(kind, bytes): random bytes, a valid message with bytes changed or cut off, a random
    map, a valid message with one field given a random value, or random bytes to be sent
    as a text frame (``kind`` "text frame", most of them not UTF-8)."""
    templates: list[dict[str, Any]] = [
        decode(camera_bytes(rng.randrange(1000), rng.random()))[1],
        {"type": Msg.SETTINGS, "width": 200, "height": 120, "codec": "lossy"},
        {"type": Msg.SETTINGS, "smooth_normals": "aware", "guard_band": 0.1},
        {"type": Msg.PING, "client_time_ms": 1.0},
        decode(hello_bytes(version))[1],
    ]
    template = rng.choice(templates)
    kinds = ["random bytes", "bytes changed", "cut off", "random map", "field value"]
    kind = rng.choice([*kinds, "text frame"] if rng.random() < 0.2 else kinds)
    try:
        if kind in ("random bytes", "text frame"):
            return kind, rng.randbytes(rng.randrange(300))
        if kind == "random map":
            body = {"type": rng.choice([*range(10), -1, 255, "3", 3.0, None, True])}
            body |= {rng.choice(FIELD_NAMES): _random_value(rng) for _ in range(rng.randrange(8))}
            return kind, pack(body)
        if kind == "field value":
            return kind, pack(template | {rng.choice(FIELD_NAMES): _random_value(rng)})
        data = bytearray(pack(template))
        if kind == "cut off":
            return kind, bytes(data[: rng.randrange(len(data))])
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        return kind, bytes(data)
    except (OverflowError, TypeError, ValueError):  # a value msgpack cannot pack
        return "random bytes", rng.randbytes(64)


class PingBudget:
    """PINGs at most ``rate`` a second with bursts of ``burst``: under the server's own limit,
    so that the marker PINGs after each fuzz message are not what closes a session."""

    def __init__(self, rate: float = 10.0, burst: float = 20.0) -> None:
        self.rate, self.burst, self.tokens, self.stamp = rate, burst, burst, time.monotonic()

    async def take(self) -> None:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens < 1.0:
            await asyncio.sleep((1.0 - self.tokens) / self.rate)
            self.tokens, self.stamp = 1.0, time.monotonic()
        self.tokens -= 1.0


@case(
    "fuzz",
    load=lambda p: (
        f"{p.fuzz_messages} fuzzed messages (binary, and text frames) after a HELLO, up to "
        "100 per connection, each followed by a PING; 6 connections at a time"
    ),
    target="0 crashes (/health and a good session still served), 0 tracebacks",
    limit_s=lambda p: 120 + p.fuzz_messages * 0.1,
)
async def fuzz(ctx: Context) -> Outcome:
    server = await ctx.server(ServerSpec(max_pixels=100_000), fresh=True)
    left = [ctx.plan.fuzz_messages]
    ends: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    errors: Counter[Any] = Counter()
    connections = [0]

    async def worker(seed: int) -> None:
        rng, markers = random.Random(seed), 0
        while left[0] > 0 and server.alive():
            outcome, peer = await attempt_session(ctx, server, timeout=10.0)
            connections[0] += 1
            if peer is None:
                ends[f"HELLO {outcome}"] += 1
                await asyncio.sleep(0.2)
                continue
            budget, end = PingBudget(), "open after 100 messages"
            try:
                for _ in range(100):
                    if left[0] <= 0:
                        end = "open at the end"
                        break
                    left[0] -= 1
                    kind, data = fuzz_message(rng, server.protocol_version)
                    kinds[kind] += 1
                    await peer.send(data, text=kind == "text frame")
                    await budget.take()
                    markers += 1
                    marker = seed * 1e6 + markers
                    await peer.send(ping_bytes(marker))
                    await peer.until(Msg.PONG, 10.0, partial(pong_echoes, marker))
            except PeerClosedError as closed:
                end = f"close {closed.code}"
            except TimeoutError:
                end = "no PONG within 10 s"
            ends[end] += 1
            errors.update(code for code, _ in peer.errors)
            await peer.close()

    await asyncio.gather(*(worker(1000 + i) for i in range(6)))
    health, body = await ctx.health(server, timeout=5.0)
    good = await session_frame(ctx, server, "thesis", timeout=30.0)
    await asyncio.sleep(0.5)
    tracebacks = ctx.tracebacks(server)
    alive = server.alive()
    sent = ctx.plan.fuzz_messages - left[0]
    top = ", ".join(f"{end}: {n}" for end, n in ends.most_common(6))
    figure = (
        f"{sent} messages over {connections[0]} connections; ends: {top}; server "
        f"{'alive' if alive else 'DEAD'}, /health {health}, good session: {good}; "
        f"tracebacks: {tracebacks}"
    )
    details = {"ends": ends, "kinds": kinds, "error_messages": errors, "tracebacks": tracebacks}
    passed = alive and health == 200 and good == "frame" and tracebacks == 0
    return Outcome(figure, passed, details | {"health": body})
