"""``rwarp view`` at start-up, as a user meets it: the real command against a port nobody
listens on, a real server that refuses the session, and a server that fails every Hello."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import moderngl
import pytest
from websockets.asyncio.server import ServerConnection, serve

from rwarp.client.session_rules import FirstConnection, failure_of
from rwarp.common.protocol import CloseCode, ErrorMessage, Hello, parse_client_message, serialize
from tests.servers import ServerUnderTest, free_port


# Far above the connect timeouts passed below: a run that ends before it gave up on time,
# without asserting how fast the machine is.
def run_view(url: str, *extra: str, env: dict[str, str] | None = None) -> tuple[str, int]:
    """Run ``rwarp view`` (small, no first-frame deadline to speak of): stderr and status. A
    run that did not end by itself fails the test by the timeout (no wall-clock bound here:
    what each case asserts is the words that say why it ended)."""
    command = [
        *(sys.executable, "-m", "rwarp", "view", "--server", url),
        *("--width", "32", "--height", "18", "--first-frame-timeout", "300", *extra),
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    return result.stderr, result.returncode


def headless(out: Path) -> tuple[str, ...]:
    return ("--headless", "--frames", "2", "--out", str(out))


def test_no_server_gives_up_after_the_connect_timeout(
    gl_context: moderngl.Context, tmp_path: Path
) -> None:
    url = f"ws://127.0.0.1:{free_port()}/ws"
    stderr, status = run_view(url, "--connect-timeout", "2", *headless(tmp_path))
    assert status == 2 and "Traceback" not in stderr
    # One notice however many retries, then the reason for giving up.
    assert stderr.splitlines() == [
        f"rwarp view: no server at {url} yet (connection refused); retrying for up to 2 s",
        f"rwarp view: error: no server at {url}: connection refused "
        '(tried for 2 s; is "rwarp serve" running?)',
    ]


def test_the_window_gives_up_too(display: str) -> None:
    url = f"ws://127.0.0.1:{free_port()}/ws"
    env = {**os.environ, "DISPLAY": display}
    stderr, status = run_view(url, "--connect-timeout", "1", "--no-vsync", env=env)
    assert status == 2 and "Traceback" not in stderr
    assert stderr.splitlines()[-1].startswith(f"rwarp view: error: no server at {url}: ")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerUnderTest]:
    scenes = tmp_path_factory.mktemp("scenes")
    (scenes / "broken.json").write_text('{"format": "rwarp-scene", "objects": [\n')
    with ServerUnderTest(scene_dir=scenes) as live:
        yield live


@pytest.mark.parametrize(
    ("scene", "reason", "named"),
    [
        ("no-such-scene", "", "'no-such-scene'"),
        ("broken", "scene 'broken' does not load: ", "broken.json"),  # the server's own words
    ],
)
def test_a_scene_the_server_cannot_render_is_refused_at_once(
    gl_context: moderngl.Context,
    server: ServerUnderTest,
    tmp_path: Path,
    scene: str,
    reason: str,
    named: str,
) -> None:
    stderr, status = run_view(
        server.url, "--scene", scene, "--connect-timeout", "120", *headless(tmp_path)
    )
    assert status == 2 and "Traceback" not in stderr
    [line] = stderr.splitlines()  # no retry notice: 1007 is final
    assert line.startswith(
        f"rwarp view: error: the server at {server.url} refused the session: "
        f"server error 1007: {reason}"
    )
    assert named in line


class FailingServer:
    """A websocket server on loopback that answers every Hello as a server whose render
    process is down does: ``ErrorMessage`` 1011, then a 1011 close."""

    REASON = "render process unavailable"

    def __init__(self) -> None:
        self.port = free_port()
        self.hellos = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(self._run(),))

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    async def _answer(self, socket: ServerConnection) -> None:
        message = parse_client_message(bytes(await socket.recv()))
        assert isinstance(message, Hello)
        self.hellos += 1
        await socket.send(serialize(ErrorMessage(int(CloseCode.INTERNAL_ERROR), self.REASON)))
        await socket.close(int(CloseCode.INTERNAL_ERROR), self.REASON)

    async def _run(self) -> None:
        self._stop = asyncio.Event()
        async with serve(self._answer, "127.0.0.1", self.port):
            self._ready.set()
            await self._stop.wait()

    def __enter__(self) -> FailingServer:
        self._thread.start()
        assert self._ready.wait(30.0), "the failing server did not start"
        return self

    def __exit__(self, *exc_info: object) -> None:
        assert self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30.0)
        self._loop.close()


def test_an_internal_error_at_hello_is_retried_said_once_and_given_up_on(
    gl_context: moderngl.Context, tmp_path: Path
) -> None:
    with FailingServer() as failing:
        stderr, status = run_view(failing.url, "--connect-timeout", "2", *headless(tmp_path))
    assert status == 2 and "Traceback" not in stderr
    cause = f"server error 1011: {FailingServer.REASON}"
    assert stderr.splitlines() == [
        f"rwarp view: {failing.url}: {cause}; retrying for up to 2 s",
        f"rwarp view: error: no session from {failing.url}: {cause} (tried for 2 s)",
    ]
    assert failing.hellos >= 2  # retried, with backoff


def test_first_connection_notices_each_cause_once_and_gives_up_at_the_deadline() -> None:
    first = FirstConnection("ws://h:1/ws", timeout_s=5.0, start_s=100.0)
    assert not first.failed(ConnectionRefusedError(111, "refused"), 100.1)
    assert (
        first.notice()
        == "no server at ws://h:1/ws yet (connection refused); retrying for up to 5 s"
    )
    assert not first.failed(ConnectionRefusedError(111, "refused"), 101.0)
    assert first.notice() is None  # the same cause again: said already
    assert first.wait_s(2.0, 104.5) == pytest.approx(0.5)  # the last try on the deadline
    assert first.open_timeout_s(10.0, 104.9) == 0.5  # a short but real last handshake
    assert first.failed(TimeoutError(), 105.0)
    assert (
        first.gave_up() == "no server at ws://h:1/ws: timed out without an answer (tried for 5 s)"
    )
    several = OSError("Multiple exceptions: [Errno 111] Connect call failed ('::1', 1), ...")
    assert failure_of(several).cause == "connection refused"  # localhost: ::1 and 127.0.0.1
