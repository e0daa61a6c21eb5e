"""The render thread on its own: a session's next render waits until its last frame was
sent, and then renders the newest request only (the ones between are dropped)."""

from __future__ import annotations

import queue
import time
from collections.abc import Iterator
from dataclasses import replace

import pytest

from rwarp.common.camera import Camera
from rwarp.common.protocol import Frame, parse
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.render_jobs import FrameRequest, RenderedFrame, RenderFailure
from rwarp.server.render_worker import RenderWorker
from tests.server.app_harness import look_at

Delivered = queue.Queue[RenderedFrame | RenderFailure]


@pytest.fixture(scope="module")
def worker() -> Iterator[RenderWorker]:
    worker = RenderWorker()
    worker.start()
    try:
        worker.build_scene("thesis", builtin_scene("thesis")).result(timeout=60)
        yield worker
    finally:
        worker.stop()


def request(seq: int, camera: Camera | None = None) -> FrameRequest:
    return FrameRequest(
        scene="thesis",
        camera=camera or look_at((0.1 * seq, 5.0, 9.0), (0.0, 1.0, -1.0)),
        width=48,
        height=32,
        smooth_normals="off",
        codec="lossless",
        quality=90,
        seq=seq,
        client_time_ms=float(seq),
        received_at=time.perf_counter(),
    )


def next_frame(delivered: Delivered) -> RenderedFrame:
    result = delivered.get(timeout=30)
    assert isinstance(result, RenderedFrame), result
    return result


def test_next_render_waits_for_the_send_and_takes_the_newest_request(
    worker: RenderWorker,
) -> None:
    first: Delivered = queue.Queue()
    second: Delivered = queue.Queue()
    worker.open_session("first", first.put)
    worker.open_session("second", second.put)
    try:
        rendered = worker.frames_rendered
        worker.submit("first", request(0))
        assert next_frame(first).seq == 0
        for seq in range(1, 5):
            worker.submit("first", request(seq))  # "first" still has frame 0 in flight
        worker.submit("second", request(50))
        assert next_frame(second).seq == 50
        assert first.empty() and worker.frames_rendered == rendered + 2
        worker.frame_sent("first")
        frame = next_frame(first)
        assert (frame.seq, frame.frame_number) == (4, 1)
        message = parse(frame.data)
        assert isinstance(message, Frame) and message.seq == 4
        assert worker.frames_rendered == rendered + 3
    finally:
        worker.close_session("first")
        worker.close_session("second")


def test_a_failed_render_is_reported_to_its_session_only(worker: RenderWorker) -> None:
    broken: Delivered = queue.Queue()
    fine: Delivered = queue.Queue()
    worker.open_session("broken", broken.put)
    worker.open_session("fine", fine.put)
    try:
        worker.submit("broken", replace(request(1), scene="missing"))
        assert isinstance(broken.get(timeout=30), RenderFailure)
        worker.submit("fine", request(2))
        assert next_frame(fine).seq == 2
    finally:
        worker.close_session("broken")
        worker.close_session("fine")


def test_the_three_renderers_keep_one_contract() -> None:
    # The in-process renderer, the render process and the supervisor are interchangeable
    # behind Renderer: the same methods with the same parameters (mypy checks the types).
    import inspect

    from rwarp.server.render_child import LocalRenderer
    from rwarp.server.render_jobs import Renderer
    from rwarp.server.render_process import RenderProcess
    from rwarp.server.render_supervisor import RenderSupervisor

    calls = [name for name in vars(Renderer) if not name.startswith("_")]
    assert calls == ["add_scene", "open_session", "close_session", "submit", "frame_sent"]
    for implementation in (LocalRenderer, RenderProcess, RenderSupervisor):
        for name in calls:
            wanted = inspect.signature(getattr(Renderer, name))
            assert inspect.signature(getattr(implementation, name)) == wanted, (
                implementation,
                name,
            )
    renderer: Renderer = LocalRenderer(None)
    assert isinstance(renderer, Renderer)
    renderer.stop()
