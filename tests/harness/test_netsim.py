"""The network model (``rwarp.harness.netsim``): ``delivery_time`` properties, and
``DelayProxy`` between a real server and a real websocket client on loopback.

Delays through the proxy are measured against the same exchange made directly; the only
waiting is on messages (and, for dropped frames, on the proxy's counters), never a sleep.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import random
import statistics
import time
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve

from rwarp.common.camera import Camera
from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    ErrorMessage,
    Frame,
    FrameAck,
    Hello,
    MessageType,
    Ping,
    Pong,
    ProtocolError,
    SessionSettings,
    parse_server_message,
    serialize,
)
from rwarp.harness.netsim import Link, NetworkProfile, delivery_time, frame_lost
from rwarp.harness.proxy import DelayProxy, message_type
from tests.common.codec_cases import decode_frame
from tests.server.app_harness import Client, look_at
from tests.servers import TOKEN, ServerUnderTest, free_port

CAMERA = look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0))
SLACK_S = 0.002  # the event loop may wake this much early
LOADED_S = 0.06  # how much later than the model a busy test machine may deliver

latencies = st.floats(0.0, 500.0)
jitters = st.floats(0.0, 50.0)
bandwidths = st.none() | st.floats(0.1, 1000.0)
spikes = st.none() | st.tuples(st.floats(0.0, 5.0), st.floats(0.01, 2.0), st.floats(0.0, 500.0))
profiles = st.builds(
    NetworkProfile,
    latency_ms=latencies,
    jitter_ms=jitters,
    bandwidth_mbps=bandwidths,
    seed=st.integers(0, 2**32),
    spike=spikes,
)
# (gap since the previous send in s, size in bytes) per message
traffic = st.lists(st.tuples(st.floats(0.0, 0.2), st.integers(0, 2_000_000)), max_size=40)


def run(profile: NetworkProfile, messages: list[tuple[float, int]]) -> list[tuple[float, float]]:
    """(send time, arrival) of each message on one link."""
    link, now, out = Link(profile, "down"), 0.0, []
    for gap, size in messages:
        now += gap
        out.append((now, link.send(now, size)))
    return out


@given(profiles, traffic)
def test_fifo_and_never_early(profile: NetworkProfile, messages: list[tuple[float, int]]) -> None:
    arrivals = run(profile, messages)
    for (sent, arrival), (_, size) in zip(arrivals, messages, strict=True):
        lowest = sent + profile.transmission_s(size) + profile.min_delay_ms() / 1000.0
        assert arrival >= lowest - 1e-9
    assert all(a <= b for (_, a), (_, b) in itertools.pairwise(arrivals))


@given(latencies, st.floats(0.1, 1000.0), traffic)
def test_bandwidth_queueing_is_exact(
    latency_ms: float, mbps: float, messages: list[tuple[float, int]]
) -> None:
    """Without jitter: arrival = max(send, link free) + 8 b / bandwidth + latency."""
    profile = NetworkProfile(latency_ms=latency_ms, bandwidth_mbps=mbps)
    free, rng = -math.inf, random.Random(0)
    now = 0.0
    for gap, size in messages:
        now += gap
        arrival, new_free = delivery_time(profile, now, size, rng, free)
        expected_free = max(now, free) + size * 8 / (mbps * 1e6)
        assert new_free == pytest.approx(expected_free, rel=1e-12, abs=1e-12)
        assert arrival == pytest.approx(expected_free + latency_ms / 1000.0, abs=1e-12)
        free = new_free


@given(latencies, st.floats(0.01, 50.0), st.integers(0, 1000))
def test_jitter_is_bounded_and_centred(latency_ms: float, jitter_ms: float, seed: int) -> None:
    profile = NetworkProfile(latency_ms=latency_ms, jitter_ms=jitter_ms, seed=seed)
    rng = profile.rng("up")
    delays = [delivery_time(profile, 10.0, 0, rng, -math.inf)[0] - 10.0 for _ in range(300)]
    low = max(0.0, latency_ms - 3 * jitter_ms) / 1000.0
    assert min(delays) >= low - 1e-12
    assert max(delays) <= (latency_ms + 3 * jitter_ms) / 1000.0 + 1e-12
    if latency_ms > 3 * jitter_ms:  # no clipping at 0: the mean is the latency
        assert statistics.fmean(delays) * 1000 == pytest.approx(latency_ms, abs=jitter_ms / 3)


@given(latencies, st.floats(0.0, 5.0), st.floats(0.01, 2.0), st.floats(0.0, 500.0), st.floats(0, 8))
def test_spike_only_inside_its_window(
    latency_ms: float, start: float, duration: float, spike_ms: float, send: float
) -> None:
    profile = NetworkProfile(latency_ms=latency_ms, spike=(start, duration, spike_ms))
    arrival, _ = delivery_time(profile, send, 1000, random.Random(0), -math.inf)
    inside = start <= send < start + duration
    assert arrival - send == pytest.approx((spike_ms if inside else latency_ms) / 1000.0)


@settings(max_examples=30)
@given(profiles, traffic)
def test_deterministic_per_seed(profile: NetworkProfile, messages: list[tuple[float, int]]) -> None:
    assert run(profile, messages) == run(profile, messages)
    loss = NetworkProfile(loss=0.3, seed=profile.seed)
    rngs = loss.rng("loss"), loss.rng("loss")
    assert [frame_lost(loss, rngs[0]) for _ in range(50)] == [
        frame_lost(loss, rngs[1]) for _ in range(50)
    ]


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"latency_ms": -1.0}, "latency_ms"),
        ({"latency_ms": math.inf}, "latency_ms"),
        ({"jitter_ms": -0.5}, "jitter_ms"),
        ({"bandwidth_mbps": 0.0}, "bandwidth_mbps"),
        ({"bandwidth_mbps": math.nan}, "bandwidth_mbps"),
        ({"loss": 1.0}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"seed": True}, "seed"),
        ({"spike": (1.0, 0.0, 300.0)}, "spike duration_s"),
        ({"spike": (-1.0, 1.0, 300.0)}, "spike start_s"),
        ({"spike": (1.0, 1.0)}, "spike"),
    ],
)
def test_profile_rejects_bad_values(values: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=f"^NetworkProfile.{field} ") as error:
        NetworkProfile(**values)  # type: ignore[arg-type]
    assert "\n" not in str(error.value)


def test_profile_round_trips_through_json() -> None:
    profile = NetworkProfile(latency_ms=20, jitter_ms=5, bandwidth_mbps=50, spike=(1, 1, 300))
    assert profile.spike == (1.0, 1.0, 300.0)
    assert NetworkProfile(**json.loads(json.dumps(profile.as_dict()))) == profile


def test_message_type_reads_the_type_key_only() -> None:
    assert message_type(serialize(Ping(client_time_ms=1.0))) == MessageType.PING
    assert message_type(serialize(ErrorMessage(code=1008, message="x"))) == MessageType.ERROR
    assert message_type(b"\x81\xa1x\x05") is None  # a map without "type"
    assert message_type(b"\xc1") is None and message_type("text") is None


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest(token=TOKEN) as running:
        yield running


def ping_rtt(client: Client) -> float:
    start = time.monotonic()
    assert client.ping() == []
    return time.monotonic() - start


def camera_at(seq: int) -> Camera:
    """A camera of its own for each ``seq`` (a camera that stands still gets no new frame)."""
    return look_at((0.5 + 0.01 * seq, 4.0, 8.0), (0.0, 1.0, -1.0))


def frame_one_way(client: Client, seq: int) -> tuple[float, int]:
    """Server send (its Unix clock) to client receipt of a frame, and the frame's size."""
    client.camera(seq, camera_at(seq))
    data = client.ws.recv(20.0)
    received = time.time()
    assert isinstance(data, bytes)
    frame = parse_server_message(data)
    assert isinstance(frame, Frame) and frame.seq == seq
    client.acknowledge(data)
    return received - frame.server_time_ms / 1000.0, len(data)


def test_proxy_adds_the_one_way_delay_both_ways(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello()
        direct = statistics.median(ping_rtt(client) for _ in range(5))
        direct_frame = min(frame_one_way(client, seq)[0] for seq in range(3))
    profile = NetworkProfile(latency_ms=40.0)
    with DelayProxy(server.ws_url, profile) as proxy, Client(proxy.url) as client:
        client.hello()
        proxied = statistics.median(ping_rtt(client) for _ in range(5))
        proxied_frame = min(frame_one_way(client, seq)[0] for seq in range(3))
    assert 0.080 - SLACK_S <= proxied - direct <= 0.080 + LOADED_S, (direct, proxied)
    assert 0.040 - SLACK_S <= proxied_frame - direct_frame <= 0.040 + LOADED_S
    assert proxy.stats.up.delivered >= 6 and proxy.stats.down.delivered >= 9


def test_proxy_caps_the_bandwidth(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello()
        _, size = frame_one_way(client, 0)
    mbps = size * 8 / 0.1 / 1e6  # a frame takes 100 ms to transmit
    profile = NetworkProfile(latency_ms=0.0, bandwidth_mbps=mbps)
    with DelayProxy(server.ws_url, profile) as proxy, Client(proxy.url) as client:
        client.hello()
        measured = [frame_one_way(client, seq) for seq in range(1, 4)]
    # each frame's own transmit time (their cameras differ a little, and so do their sizes)
    beyond = min(delay - proxied * 8 / (mbps * 1e6) for delay, proxied in measured)
    assert all(abs(proxied - size) < 0.05 * size for _, proxied in measured)
    assert -SLACK_S <= beyond <= LOADED_S


def test_proxy_damages_lost_frames_never_control_messages(server: ServerUnderTest) -> None:
    """A lost frame arrives undecodable (every blob cut); the client says so in its
    acknowledgement and the server renders that camera again."""
    profile = NetworkProfile(latency_ms=0.0, loss=0.5, seed=3)
    damaged, count = 0, 30
    with DelayProxy(server.ws_url, profile) as proxy, Client(proxy.url) as client:
        client.hello()  # the WELCOME is never lost
        for seq in range(count):
            client.camera(seq, camera_at(seq))
            while True:
                frame = client.frame(ack=False)
                assert frame.seq == seq
                intact = all(len(blob) > 1 for blob in frame.payload.layers.values())
                client.send(FrameAck(frame.frame_number, decoded=intact))
                if intact:
                    break
                damaged += 1
                with pytest.raises(ProtocolError, match="payload"):
                    decode_frame(frame.payload)
            assert client.ping() == []  # a PONG every time, and no frame left behind
        client.send(SessionSettings(scene="no-such-scene"))
        assert isinstance(client.receive(), ErrorMessage)
    stats = proxy.stats.down
    assert stats.dropped == damaged and stats.frames_received == count + damaged
    assert 0.3 < damaged / stats.frames_received < 0.7
    assert stats.delivered == stats.received  # damaged, not dropped


def test_proxy_passes_the_close_code_on(server: ServerUnderTest) -> None:
    profile = NetworkProfile(latency_ms=20.0)
    with DelayProxy(server.ws_url, profile) as proxy, Client(proxy.url) as client:
        client.send(
            Hello(version=PROTOCOL_VERSION, token="wrong", scene="thesis", width=64, height=36)
        )
        code, reason, errors = client.closed()
    assert (code, reason) == (1008, "wrong token")
    assert [error.code for error in errors] == [1008]


def test_async_proxy_and_client_close(server: ServerUnderTest) -> None:
    """``async with``; a client's close (code and reason) reaches the server's side."""

    async def session() -> tuple[float, int | None]:
        profile = NetworkProfile(latency_ms=30.0)
        async with DelayProxy(server.ws_url, profile) as proxy:
            async with connect(proxy.url, max_size=None) as ws:
                hello = Hello(
                    version=PROTOCOL_VERSION, token=TOKEN, scene="thesis", width=64, height=36
                )
                await ws.send(serialize(hello))
                assert message_type(await ws.recv()) == MessageType.WELCOME
                start = time.monotonic()
                await ws.send(serialize(Ping(client_time_ms=1.0)))
                pong = await ws.recv()
                assert isinstance(pong, bytes) and isinstance(parse_server_message(pong), Pong)
                rtt = time.monotonic() - start
                await ws.close(4001, "done")
            return rtt, ws.close_code

    rtt, code = asyncio.run(session())
    assert rtt >= 0.060 - SLACK_S and code == 4001
    server.wait_sessions(0)


def test_client_close_reaches_the_upstream_after_the_delay() -> None:
    async def session() -> tuple[int | None, str | None, float]:
        closes: asyncio.Queue[tuple[int | None, str | None, float]] = asyncio.Queue()

        async def upstream(ws: ServerConnection) -> None:
            await ws.wait_closed()
            closes.put_nowait((ws.close_code, ws.close_reason, time.monotonic()))

        async with serve(upstream, "127.0.0.1", 0) as echo:
            port = echo.sockets[0].getsockname()[1]
            profile = NetworkProfile(latency_ms=50.0)
            async with DelayProxy(f"ws://127.0.0.1:{port}/ws", profile) as proxy:
                async with connect(proxy.url) as ws:
                    start = time.monotonic()
                    await ws.close(4002, "bye")
                code, reason, at = await closes.get()
            return code, reason, at - start

    code, reason, delay = asyncio.run(session())
    assert (code, reason) == (4002, "bye")
    assert 0.050 - SLACK_S <= delay <= 0.050 + LOADED_S


def test_unreachable_upstream_is_a_bad_gateway() -> None:
    upstream = f"ws://127.0.0.1:{free_port()}/ws"
    with DelayProxy(upstream, NetworkProfile()) as proxy, Client(proxy.url) as client:
        code, _, errors = client.closed()
    assert code == 1014 and errors == [] and proxy.stats.connections == 1
