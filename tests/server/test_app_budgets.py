"""What one connection may cost the server: pending connections, readers that stop, floods.

Real server on loopback. Each test plays one misbehaving client and checks that it is
bounded (closed with its code, or dropped) while a client with the token is still served.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator

import pytest
from websockets.exceptions import ConnectionClosed

from rwarp.common.camera import Camera
from rwarp.common.protocol import PROTOCOL_VERSION, CameraUpdate, CloseCode, Hello, Ping, serialize
from tests.server.app_harness import HEIGHT, WIDTH, Client, check_serves, look_at
from tests.server.raw_client import RawClient
from tests.server.test_render_supervision import metric
from tests.servers import TOKEN, ServerUnderTest

SQUATTERS = 10
MAX_SESSIONS = 2
MAX_PENDING = 12
MAX_PINGS_PER_S = 20.0


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest(
        token=TOKEN,
        max_sessions=MAX_SESSIONS,
        max_pending=MAX_PENDING,
        hello_timeout_s=2.0,
        header_timeout_s=1.0,
        send_timeout_s=1.0,
        max_pings_per_s=MAX_PINGS_PER_S,
    ) as running:
        yield running


def test_connections_without_hello_never_lock_out_a_token_holder(server: ServerUnderTest) -> None:
    squatters = [Client(server.ws_url) for _ in range(SQUATTERS)]
    try:
        for _ in range(3):
            with Client(server.ws_url) as client:
                client.hello()
        # The pending connections have a cap of their own.
        extra = [Client(server.ws_url) for _ in range(MAX_PENDING - SQUATTERS)]
        with Client(server.ws_url) as refused:
            code, reason, _ = refused.closed()
        assert code == CloseCode.TRY_AGAIN_LATER and "waiting to send HELLO" in reason
        for client in extra:
            client.close()
    finally:
        for client in squatters:
            client.close()
    check_serves(server)


def test_a_client_that_stops_reading_is_dropped(server: ServerUnderTest) -> None:
    server.wait_sessions(0)
    raw = RawClient(server.ws_url)
    try:
        raw.send(
            Hello(version=PROTOCOL_VERSION, token=TOKEN, scene="thesis", width=320, height=180)
        )
        camera = look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0))
        deadline = time.monotonic() + 60.0
        seq = 0
        # Frames of ~0.1 MB each fill the socket buffers within a few dozen cameras.
        while server.get("/health")["sessions"] > 0:
            assert time.monotonic() < deadline, "a client that reads nothing kept its session"
            seq += 1
            try:
                raw.send(camera_message(seq, camera))
            except OSError:
                break  # dropped while writing
            time.sleep(0.03)
        server.wait_sessions(0)
    finally:
        raw.close()
    check_serves(server)


def camera_message(seq: int, camera: Camera) -> bytes:
    return serialize(CameraUpdate(seq, float(seq), camera.view(), 60.0))


def test_a_ping_flood_without_reading_is_closed(server: ServerUnderTest) -> None:
    server.wait_sessions(0)
    raw = RawClient(server.ws_url)
    try:
        raw.send(
            Hello(version=PROTOCOL_VERSION, token=TOKEN, scene="thesis", width=WIDTH, height=HEIGHT)
        )
        server.wait_sessions(1)
        # The session ends at once (1008); the connection is dropped a few seconds later,
        # once the close frame has waited for a reply: the flood must end in a send error.
        deadline = time.monotonic() + 60.0
        number = 0
        with pytest.raises(OSError):
            while time.monotonic() < deadline:
                number += 1
                raw.send(Ping(float(number)))
        server.wait_sessions(0)
    finally:
        raw.close()
    check_serves(server)


def test_too_many_pings_close_the_session_with_policy_violation(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello()
        with contextlib.suppress(ConnectionClosed):
            for number in range(int(10 * MAX_PINGS_PER_S)):
                client.send(Ping(float(number)))
        code, reason, _ = client.closed()
    assert code == CloseCode.POLICY_VIOLATION and "PINGs a second" in reason
    with Client(server.ws_url) as client:  # a client at the limit is fine
        client.hello()
        for _ in range(5):
            assert client.ping() == []
            time.sleep(1.0 / MAX_PINGS_PER_S)


def test_a_camera_burst_is_coalesced_before_parsing(server: ServerUnderTest) -> None:
    superseded = metric(server, "rwarp_camera_updates_total", outcome="superseded")
    used = metric(server, "rwarp_camera_updates_total", outcome="used")
    burst = 2000
    cameras = [look_at((0.001 * i, 4.0, 8.0), (0.0, 1.0, -1.0)) for i in range(burst)]
    with Client(server.ws_url) as client:
        client.hello()
        for seq, camera in enumerate(cameras):
            client.ws.send(camera_message(seq, camera))
        frame, _ = client.frame_with_seq(burst - 1)
        assert frame.seq == burst - 1
    parsed = metric(server, "rwarp_camera_updates_total", outcome="used") - used
    dropped = metric(server, "rwarp_camera_updates_total", outcome="superseded") - superseded
    assert parsed + dropped == burst
    assert dropped > burst // 2, f"only {dropped} of {burst} cameras were coalesced"


def test_half_sent_request_headers_are_dropped(server: ServerUnderTest) -> None:
    sockets = []
    for _ in range(5 * (MAX_SESSIONS + MAX_PENDING)):
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=10.0)
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\n")  # no blank line: never complete
        sockets.append(sock)
    try:
        # They must not make the server look down meanwhile (a health check would restart it).
        assert server.health_status()[0] == 200
        for sock in sockets:
            assert dropped(sock), "a half-sent request header must not hold its connection"
    finally:
        for sock in sockets:
            sock.close()
    assert server.get("/health")["status"] == "ok"


def test_an_endless_request_header_is_cut_off() -> None:
    # A header timeout far beyond the socket's: only the size limit can drop it in time.
    with (
        ServerUnderTest(header_timeout_s=120.0) as server,
        socket.create_connection(("127.0.0.1", server.port), timeout=10.0) as sock,
    ):
        sock.sendall(b"GET /health HTTP/1.1\r\n")
        line = b"X-Padding: " + b"p" * 1000 + b"\r\n"
        with contextlib.suppress(ConnectionResetError, BrokenPipeError):
            for _ in range(100):  # 100 kB of header, more than MAX_HEADER_BYTES
                sock.sendall(line)
        assert dropped(sock)
        assert server.get("/health")["status"] == "ok"


def dropped(sock: socket.socket) -> bool:
    try:
        return sock.recv(1024) == b""
    except ConnectionResetError:
        return True  # aborted


def test_metrics_count_what_a_session_received(server: ServerUnderTest) -> None:
    names = ("rwarp_frames_sent_total", "rwarp_frame_bytes_sent_total")
    before = [metric(server, name) for name in names]
    received = []
    with Client(server.ws_url) as client:
        client.hello()
        for seq in range(3):
            client.camera(seq, look_at((0.2 * seq, 4.0, 8.0), (0.0, 1.0, -1.0)))
            data = client.ws.recv(20.0)
            assert isinstance(data, bytes)
            received.append(len(data))
            client.acknowledge(data)
    after = [metric(server, name) for name in names]
    assert after[0] - before[0] == len(received)
    assert after[1] - before[1] == sum(received)
    for stage in ("queue", "render", "encode", "send"):
        assert metric(server, "rwarp_stage_seconds_count", stage=stage) >= len(received)
    assert metric(server, "rwarp_sessions") == 0.0
    assert metric(server, "rwarp_render_process_up") == 1.0
