"""What the server writes to its log: never the token, never a traceback for bad input.

``rwarp serve`` runs in a process of its own at log level ``trace`` (every line uvicorn and
rwarp write), and the clients below send the token every wrong way a client might.
"""

from __future__ import annotations

import contextlib
import urllib.request
from pathlib import Path

import msgpack
from websockets.exceptions import ConnectionClosed, InvalidStatus

from rwarp.common.protocol import PROTOCOL_VERSION, MessageType
from tests.server.app_harness import Client
from tests.server.test_app_security import camera_body, far_view, hello_body, pack
from tests.servers import TOKEN, served_process

SECRET = "s3cr3t-t0ken-" + "9f2c" * 4


def send_and_wait_close(url: str, *items: bytes | str) -> None:
    with contextlib.suppress(ConnectionClosed, InvalidStatus), Client(url) as client:
        for item in items:
            client.ws.send(item)
        client.closed()


def test_the_token_and_bad_input_leave_no_trace_in_the_log(tmp_path: Path) -> None:
    log = tmp_path / "serve.log"
    with served_process(log, "--log-level", "trace", token=SECRET) as (port, _):
        url = f"ws://127.0.0.1:{port}/ws"
        hello = hello_body(token=SECRET)
        for token in (SECRET.encode(), [SECRET], {"t": SECRET}, SECRET + "\n", SECRET * 20):
            send_and_wait_close(url, pack({**hello, "token": token}))
        send_and_wait_close(url, pack({**hello, "token": SECRET + "x"}))
        with Client(url + f"?token={SECRET}") as client:  # welcomed; then it leaves
            client.hello(token=SECRET)
        send_and_wait_close(f"{url}?{SECRET}", pack({**hello, "token": None}))
        bad_text = b"\xff\xfe" + SECRET.encode()
        with contextlib.suppress(ConnectionClosed), Client(url) as client:
            client.ws.send(bad_text, text=True)
            client.closed()
        far = pack(camera_body(far_view((1e6, -1e6, 1e6))))
        send_and_wait_close(url, pack(hello), far)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/health?token={SECRET}") as reply:
            assert reply.status == 200
        welcome = msgpack.packb({"type": int(MessageType.WELCOME), "version": PROTOCOL_VERSION})
        send_and_wait_close(url, welcome)
    text = log.read_text()
    assert "WebSocket" in text and "GET /health" in text, "the log must hold uvicorn's lines"
    for form in (SECRET, SECRET.encode().hex(), repr(SECRET.encode())[2:-1], SECRET[:12]):
        assert form not in text, f"the token appears in the log as {form!r}"
    assert "Traceback" not in text
    assert TOKEN not in text


def test_a_broken_scene_file_is_reported_once(tmp_path: Path) -> None:
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "broken.json").write_text('{"camera": ')
    log = tmp_path / "serve.log"
    with served_process(log, "--scene-dir", str(scenes)) as (port, _):
        for _ in range(3):
            send_and_wait_close(f"ws://127.0.0.1:{port}/ws", pack(hello_body(scene="broken")))
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/scenes") as reply:
                assert "broken" in reply.read().decode()
    text = log.read_text()
    # One warning at start-up; each refused session then has its one INFO line.
    lines = [line for line in text.splitlines() if "scene broken does not load" in line]
    assert len(lines) == 1 and "invalid JSON" in lines[0], lines
    assert text.count("ended: 1007 scene 'broken' does not load") == 3
    assert "Traceback" not in log.read_text()
