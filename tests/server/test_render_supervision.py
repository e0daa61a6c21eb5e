"""The supervised render process: a hung or killed child is noticed, replaced and reported.

Real server on loopback, real render process: the tests stop it with SIGSTOP or kill it with
SIGKILL and watch what a client and ``/health`` see.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import urllib.request
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families

from rwarp.common.protocol import PROTOCOL_VERSION, CloseCode, ErrorMessage, Frame, FrameAck, Hello
from tests.server.app_harness import HEIGHT, WIDTH, Client, check_serves, look_at
from tests.servers import TOKEN, ServerUnderTest


def process_state(pid: int) -> str | None:
    """The state letter of process ``pid`` (``Z`` for a zombie), None once it is reaped."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return None
    return next(line.split()[1] for line in status.splitlines() if line.startswith("State:"))


def resume(pid: int) -> None:
    """SIGCONT for a stopped process the supervisor may have killed and reaped meanwhile."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)


def metric(server: ServerUnderTest, name: str, **labels: str) -> float:
    with urllib.request.urlopen(server.http_url + "/metrics") as response:
        text = response.read().decode()
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                return float(sample.value)
    raise KeyError(name)


def test_a_killed_render_process_is_restarted_and_serves_again() -> None:
    with ServerUnderTest(token=TOKEN) as server:
        with Client(server.ws_url) as client:
            client.hello()
            old = server.daemon.hub.renderer.pid
            assert old is not None
            os.kill(old, signal.SIGKILL)
            code, reason, errors = client.closed()
        assert code == CloseCode.INTERNAL_ERROR and "SIGKILL" in reason, reason
        assert [error.message for error in errors] == [reason]
        health = server.wait_health("ok")
        assert health["render_process_restarts"] == 1
        assert server.daemon.hub.renderer.pid != old
        assert process_state(old) is None, "the killed child must be reaped, not left a zombie"
        check_serves(server)
        assert metric(server, "rwarp_render_process_restarts_total") == 1.0
        assert metric(server, "rwarp_closes_total", code="1011") == 1.0


def test_a_hung_render_process_is_reported_killed_and_replaced() -> None:
    with ServerUnderTest(token=TOKEN) as server:
        with Client(server.ws_url) as client:
            client.hello()
            old = server.daemon.hub.renderer.pid
            assert old is not None
            os.kill(old, signal.SIGSTOP)
            try:
                code, reason, _ = client.closed()
            finally:
                resume(old)
        assert code == CloseCode.INTERNAL_ERROR and "stopped answering" in reason, reason
        status, health = server.health_status()
        if health["status"] == "degraded":  # unless the new process is up already
            assert status == 503 and "stopped answering" in health["problem"]
        assert server.wait_health("ok")["render_process_restarts"] == 1
        assert process_state(old) is None
        check_serves(server)


def test_health_is_degraded_while_the_render_process_is_down() -> None:
    with ServerUnderTest(token=TOKEN) as server:
        pid = server.daemon.hub.renderer.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            health = server.wait_health("degraded")
        finally:
            resume(pid)
        status, _ = server.health_status()
        assert status in (503, 200)  # 200 once the new process is up
        assert health["render_process"] == "restarting"
        server.wait_health("ok")
        check_serves(server)


def rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    line = next(line for line in status.splitlines() if line.startswith("VmRSS:"))
    return int(line.split()[1]) / 1024


def test_a_closed_session_gives_its_memory_back() -> None:
    with ServerUnderTest(token=TOKEN) as server:
        pid = server.daemon.hub.renderer.pid
        assert pid is not None
        settings = {"scene": "rough", "smooth_normals": "aware", "codec": "lossy"}
        with Client(server.ws_url) as client:  # compiles the programs at a small size
            client.hello(**settings)
            client.camera(0, look_at((0.5, 4.0, 8.0), (0.0, 1.0, -1.0)))
            client.frame()
        before = rss_mb(pid)
        with Client(server.ws_url) as client:
            client.hello(width=960, height=540, guard_band=0.2, **settings)
            for seq in range(3):
                client.camera(seq, look_at((0.5 + 0.1 * seq, 4.0, 8.0), (0.0, 1.0, -1.0)))
                client.frame_with_seq(seq)
            peak = rss_mb(pid)
        assert peak - before > 40, "the session's buffers should be measurable"
        deadline = time.monotonic() + 20.0
        while rss_mb(pid) > before + 0.5 * (peak - before):
            assert time.monotonic() < deadline, (before, peak, rss_mb(pid))
            time.sleep(0.1)


def test_a_scene_that_is_not_prepared_in_time_is_refused_with_the_reason() -> None:
    with ServerUnderTest(token=TOKEN, scene_timeout_s=1.0) as server:
        pid = server.daemon.hub.renderer.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)  # it cannot prepare anything now
        try:
            with Client(server.ws_url) as client:
                client.send(
                    Hello(
                        version=PROTOCOL_VERSION,
                        token=TOKEN,
                        scene="rough",
                        width=WIDTH,
                        height=HEIGHT,
                    )
                )
                code, reason, _ = client.closed()
        finally:
            resume(pid)
        assert code == CloseCode.INTERNAL_ERROR
        assert reason == "scene 'rough' was not ready within 1 s"
        server.wait_health("ok")
        check_serves(server)


def test_a_frame_over_the_hang_limit_has_the_render_process_replaced() -> None:
    # A limit far below what a 640x360 frame takes on any renderer; the scene's preparation
    # (longer still) is bounded by scene_timeout_s, not by this limit, so the session starts.
    reason = "the render process spent over 0.001 s on one frame"
    with ServerUnderTest(token=TOKEN, hang_timeout_s=0.001) as server:
        old = server.daemon.hub.renderer.pid
        with Client(server.ws_url) as client:
            client.hello(width=640, height=360)
            for seq in range(10_000):  # until a heartbeat finds a frame under way
                client.camera(seq, look_at((0.01 * seq, 4.0, 8.0), (0.0, 1.0, -1.0)))
                message = client.receive()
                if not isinstance(message, Frame):
                    break
                client.send(FrameAck(message.frame_number, decoded=True))
            assert message == ErrorMessage(CloseCode.INTERNAL_ERROR, reason)
            assert client.closed()[:2] == (CloseCode.INTERNAL_ERROR, reason)
        assert server.wait_health("ok")["render_process_restarts"] == 1
        assert server.daemon.hub.renderer.pid != old
