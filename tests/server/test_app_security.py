"""Bad input and security: malformed and fuzzed messages, tokens, the session cap, SIGTERM.

Each bad client must get its close code (and an ``ErrorMessage`` saying why) without the
server going down or a good session next to it noticing; after each, a fresh good client is
still served.
"""

from __future__ import annotations

import contextlib
import math
import random
import signal
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed

from rwarp.common.protocol import (
    MAX_CLIENT_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    CameraUpdate,
    CloseCode,
    Hello,
    MessageType,
    Ping,
    serialize,
)
from tests.server.app_harness import HEIGHT, WIDTH, Client, check_serves, look_at
from tests.servers import TOKEN, ServerUnderTest, served_process

MAX_SESSIONS = 4
GOOD_VIEW = look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0)).view()


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest(
        token=TOKEN, max_sessions=MAX_SESSIONS, max_pixels=320 * 180, hello_timeout_s=1.0
    ) as running:
        yield running


def hello_body(**changes: object) -> dict[str, object]:
    body: dict[str, object] = {
        "type": int(MessageType.HELLO),
        "version": PROTOCOL_VERSION,
        "token": TOKEN,
        "scene": "thesis",
        "width": WIDTH,
        "height": HEIGHT,
    }
    return {**body, **changes}


def camera_body(view: list[float] | None = None, **changes: object) -> dict[str, object]:
    matrix = np.asarray(view if view is not None else GOOD_VIEW, "<f8")
    body: dict[str, object] = {
        "type": int(MessageType.CAMERA),
        "seq": 1,
        "client_time_ms": 0.0,
        "view": {"dtype": "<f8", "shape": [4, 4], "data": matrix.tobytes()},
        "fov_y_deg": 60.0,
    }
    return {**body, **changes}


def pack(body: object) -> bytes:
    data: bytes = msgpack.packb(body, use_bin_type=True)
    return data


def far_view(translation: tuple[float, float, float]) -> list[float]:
    view = np.eye(4)
    view[:3, 3] = translation
    return [float(value) for value in view.ravel()]


def float_shape_view() -> dict[str, object]:
    return {"dtype": "<f8", "shape": [4.0, 4.0], "data": np.asarray(GOOD_VIEW, "<f8").tobytes()}


GOOD_HELLO = pack(hello_body())
NAN_VIEW = [math.nan] * 16
# (what is sent, in order; the close code expected)
BAD_SESSIONS: dict[str, tuple[list[bytes | str], CloseCode]] = {
    "random bytes": ([bytes(range(7, 250, 3))], CloseCode.PROTOCOL_ERROR),
    "not a map": ([pack([1, 2, 3])], CloseCode.PROTOCOL_ERROR),
    "unknown type": ([pack({"type": 99})], CloseCode.PROTOCOL_ERROR),
    "unknown field": ([pack(hello_body(colour="red"))], CloseCode.PROTOCOL_ERROR),
    "text message": (["hello"], CloseCode.UNSUPPORTED),
    "other version": ([pack(hello_body(version=99))], CloseCode.UNSUPPORTED),
    "wrong type": ([pack(hello_body(width="64"))], CloseCode.INVALID_DATA),
    "huge resolution": ([pack(hello_body(width=10**9))], CloseCode.INVALID_DATA),
    "over max_pixels": ([pack(hello_body(width=4096, height=4096))], CloseCode.INVALID_DATA),
    "unknown scene": ([pack(hello_body(scene="nope"))], CloseCode.INVALID_DATA),
    "parent path": ([pack(hello_body(scene="../../etc/passwd"))], CloseCode.INVALID_DATA),
    "absolute path": ([pack(hello_body(scene="/tmp/scene.json"))], CloseCode.INVALID_DATA),
    "file name": ([pack(hello_body(scene="thesis.json"))], CloseCode.INVALID_DATA),
    "camera first": ([pack(camera_body())], CloseCode.PROTOCOL_ERROR),
    "server message": ([pack({"type": int(MessageType.PONG)})], CloseCode.PROTOCOL_ERROR),
    "nan view": ([GOOD_HELLO, pack(camera_body(NAN_VIEW))], CloseCode.INVALID_DATA),
    "not rigid": (
        [GOOD_HELLO, pack(camera_body(np.diag([2.0, 1.0, 1.0, 1.0]).ravel().tolist()))],
        CloseCode.INVALID_DATA,
    ),
    "inf fov": ([GOOD_HELLO, pack(camera_body(fov_y_deg=math.inf))], CloseCode.INVALID_DATA),
    "second hello": ([GOOD_HELLO, GOOD_HELLO], CloseCode.PROTOCOL_ERROR),
    "far camera": (
        [GOOD_HELLO, pack(camera_body(far_view((1e6, -1e6, 1e6))))],
        CloseCode.INVALID_DATA,
    ),
    "float shape": (
        [GOOD_HELLO, pack({**camera_body(), "view": float_shape_view()})],
        CloseCode.INVALID_DATA,
    ),
    "welcome from a client": (
        [pack({"type": int(MessageType.WELCOME), "version": PROTOCOL_VERSION})],
        CloseCode.PROTOCOL_ERROR,
    ),
    "invalid utf-8 text": ([b"\xff\xfe not text"], CloseCode.INVALID_DATA),
    "oversized": (
        [GOOD_HELLO, pack({"type": 7, "pad": b"x" * MAX_CLIENT_MESSAGE_BYTES})],
        CloseCode.MESSAGE_TOO_BIG,
    ),
}


def send_raw(client: Client, items: list[bytes | str]) -> None:
    for item in items:
        # Bytes that start like no msgpack map go out as a text frame that is not UTF-8.
        not_utf8 = isinstance(item, bytes) and item.startswith(b"\xff\xfe")
        client.ws.send(item, text=True if not_utf8 else None)


@pytest.mark.parametrize("case", BAD_SESSIONS)
def test_bad_messages_close_only_that_session(server: ServerUnderTest, case: str) -> None:
    messages, code = BAD_SESSIONS[case]
    with Client(server.ws_url) as bystander:
        bystander.hello()
        with Client(server.ws_url) as bad:
            send_raw(bad, messages)
            closed_code, reason, errors = bad.closed()
        assert closed_code == code, (closed_code, reason)
        assert reason, "a close must say why"
        if case not in ("oversized", "invalid utf-8 text"):  # closed by the websocket layer
            assert [error.code for error in errors] == [code]
        bystander.camera(5, look_at((1.0, 4.0, 8.0), (0.0, 1.0, -1.0)))
        assert bystander.frame().seq == 5
    check_serves(server)


def fuzzed_messages(rng: random.Random) -> Iterator[bytes]:
    """Random bytes, and valid messages with random bytes changed or cut off."""
    valid = [GOOD_HELLO, pack(camera_body()), serialize(Ping(1.0))]
    for _ in range(12):
        yield rng.randbytes(rng.randrange(1, 200))
    for _ in range(24):
        data = bytearray(rng.choice(valid))
        for _ in range(rng.randrange(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        yield bytes(data[: rng.randrange(1, len(data) + 1)])


def test_fuzzed_messages_never_take_the_server_down(server: ServerUnderTest) -> None:
    rng = random.Random(1234)
    allowed = {1002, 1003, 1007, 1009}
    with Client(server.ws_url) as bystander:
        bystander.hello()
        for data in fuzzed_messages(rng):
            with Client(server.ws_url) as client:
                client.hello()
                client.ws.send(data)
                try:
                    client.ping()  # the session survived this message
                except ConnectionClosed:
                    code, _, _ = client.closed()
                    assert code in allowed, (code, data)
        bystander.camera(9, look_at((0.0, 4.0, 8.0), (0.0, 1.0, -1.0)))
        assert bystander.frame().seq == 9
    check_serves(server)


@pytest.mark.parametrize("token", [None, "", "wrong-token", TOKEN + "x"])
def test_missing_or_wrong_token_is_refused_before_rendering(
    server: ServerUnderTest, token: str | None
) -> None:
    rendered = server.get("/health")["frames_rendered"]
    with Client(server.ws_url) as client:
        client.send(
            Hello(version=PROTOCOL_VERSION, token=token, scene="thesis", width=WIDTH, height=HEIGHT)
        )
        with contextlib.suppress(ConnectionClosed):  # the close may have come already
            client.send(CameraUpdate(1, 0.0, GOOD_VIEW, 60.0))
        code, reason, errors = client.closed()
    assert code == CloseCode.POLICY_VIOLATION and "token" in reason
    assert [error.code for error in errors] == [CloseCode.POLICY_VIOLATION]
    assert server.get("/health")["frames_rendered"] == rendered
    check_serves(server)


def test_a_silent_connection_is_closed_after_the_hello_timeout(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        code, reason, _ = client.closed()
    assert code == CloseCode.PROTOCOL_ERROR and "HELLO" in reason


def test_too_many_sessions_are_told_to_try_again_later(server: ServerUnderTest) -> None:
    server.wait_sessions(0)
    clients = [Client(server.ws_url) for _ in range(MAX_SESSIONS)]
    try:
        for client in clients:
            client.hello()
        with Client(server.ws_url) as refused:
            refused.send(
                Hello(
                    version=PROTOCOL_VERSION,
                    token=TOKEN,
                    scene="thesis",
                    width=WIDTH,
                    height=HEIGHT,
                )
            )
            code, reason, _ = refused.closed()
        assert code == CloseCode.TRY_AGAIN_LATER and "try again later" in reason
        clients.pop().close()
        server.wait_sessions(MAX_SESSIONS - 1)
        check_serves(server)
    finally:
        for client in clients:
            client.close()


def test_sigterm_closes_sessions_with_going_away(tmp_path: Path) -> None:
    log = tmp_path / "serve.log"
    with served_process(log, "--log-level", "warning") as (port, process):
        with Client(f"ws://127.0.0.1:{port}/ws") as client:
            client.hello()
            client.camera(1, look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0)))
            assert client.frame().seq == 1
            process.send_signal(signal.SIGTERM)
            code, reason, errors = client.closed()
        assert code == CloseCode.GOING_AWAY and "shutting down" in reason
        assert [error.code for error in errors] == [CloseCode.GOING_AWAY]
        assert process.wait(30) in (0, -signal.SIGTERM)
    assert "Traceback" not in log.read_text()
