"""The render thread: owns the GL context and every ``Raytracer``, serves all sessions.

GL contexts are bound to the thread that made them current, so one thread creates the EGL
context and does all rendering. It runs in the render process (``rwarp.server.render_process``),
never beside the event loop. Each session has one
slot here holding its newest ``FrameRequest`` (a new request replaces the one waiting, so
there is never a backlog) and whether its previous frame is still on its way (``in_flight``:
a session gets its next render only once the server has written the previous frame to its
socket, so a slow receiver never piles up frames). The thread renders the waiting sessions
round-robin: it traces each frame straight into the packed words of the session's codec
(``Raytracer.render_packed``), entropy-codes them (the session's ``rwarp.common.frame_codec.
FrameEncoder``, whose planes are coded in parallel on the codec's thread pool), serialises the
frame and hands the bytes to the session's ``deliver`` callback (called on the render thread).
What a session asks for and gets back: ``rwarp.server.render_jobs``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future
from dataclasses import dataclass, field

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.frame_codec import FrameEncoder
from rwarp.common.gl import create_context
from rwarp.common.latest import Latest
from rwarp.common.packed_frame import PackedFrame
from rwarp.common.protocol import Frame, serialize
from rwarp.common.scene import Scene
from rwarp.server.raytracer import Raytracer
from rwarp.server.render_jobs import Delivery, FrameRequest, RenderedFrame, RenderFailure

logger = logging.getLogger("rwarp.server")

_LIBC_NAME = ctypes.util.find_library("c")
_LIBC = ctypes.CDLL(_LIBC_NAME) if _LIBC_NAME else None
if _LIBC is not None and not hasattr(_LIBC, "malloc_trim"):  # not glibc (musl, macOS)
    _LIBC = None

# Raytracers (GPU copies of a scene) kept for scenes no session is using any more.
MAX_IDLE_SCENES = 4
START_TIMEOUT_S = 60.0
NOT_BUILT = object()  # the scene version of a scene without a raytracer
TRIM = object()  # work item: give memory back after a session closed


@dataclass
class _Slot:
    deliver: Delivery
    scene: str | None = None  # of the last request: its raytracer is kept
    pending: Latest[FrameRequest] = field(default_factory=Latest)
    in_flight: bool = False
    closed: bool = False
    frames: int = 0
    host_frame: NDArray[np.uint32] | None = None  # the planes of its frames, reused
    encoder: FrameEncoder = field(default_factory=FrameEncoder)  # its colour streams


@dataclass(frozen=True)
class _Preparation:
    name: str
    scene: Scene
    version: object
    future: Future[None]


@dataclass(frozen=True)
class _Job:
    session_id: str
    slot: _Slot
    request: FrameRequest


class RenderWorker:
    """One render thread for all sessions (see the module docstring)."""

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._slots: OrderedDict[str, _Slot] = OrderedDict()  # round-robin order
        self._preparing: list[_Preparation] = []
        self._tracers: OrderedDict[str, Raytracer] = OrderedDict()  # least recently used first
        self._versions: dict[str, object] = {}  # of each raytracer's scene (file version)
        # time.monotonic() when the current work began, and whether it prepares a scene
        self._busy: tuple[float, bool] | None = None
        self._stopping = False
        self._trim = False  # a session closed: free what only it needed (see _give_back)
        self._thread = threading.Thread(target=self._run, name="rwarp-render", daemon=True)
        self._started = threading.Event()
        self._start_error: BaseException | None = None
        self.renderer = ""
        self.frames_rendered = 0

    def start(self) -> None:
        """Start the thread and wait for its GL context; raises ``GLError`` without one."""
        self._thread.start()
        if not self._started.wait(START_TIMEOUT_S):
            raise RuntimeError(f"the render thread did not start within {START_TIMEOUT_S} s")
        if self._start_error is not None:
            raise self._start_error

    def stop(self) -> None:
        """Finish the frame being rendered, release GL on the render thread, and join it."""
        with self._condition:
            self._stopping = True
            for preparation in self._preparing:
                preparation.future.cancel()
            self._condition.notify_all()
        if self._thread.is_alive():
            self._thread.join()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def busy(self) -> tuple[float, float]:
        """Seconds the render thread has been inside its current frame and inside its current
        scene preparation (0 for what it is not doing)."""
        busy = self._busy
        if busy is None:
            return 0.0, 0.0
        elapsed = time.monotonic() - busy[0]
        return (0.0, elapsed) if busy[1] else (elapsed, 0.0)

    def scene_version(self, name: str) -> object:
        """The version of scene ``name`` whose raytracer is built, or ``NOT_BUILT``."""
        with self._condition:
            return self._versions[name] if name in self._tracers else NOT_BUILT

    def build_scene(self, name: str, scene: Scene, version: object = None) -> Future[None]:
        """Build the scene's raytracer on the render thread (replacing one of another
        version); the future is done when it is built."""
        future: Future[None] = Future()
        with self._condition:
            if self._stopping:
                future.set_exception(RuntimeError("the server is shutting down"))
            elif name in self._tracers and self._versions.get(name) == version:
                future.set_result(None)
            else:
                self._preparing.append(_Preparation(name, scene, version, future))
                self._condition.notify_all()
        return future

    def open_session(self, session_id: str, deliver: Delivery) -> None:
        with self._condition:
            self._slots[session_id] = _Slot(deliver)

    def close_session(self, session_id: str) -> None:
        with self._condition:
            slot = self._slots.pop(session_id, None)
            if slot is not None:
                slot.closed = True
                self._trim = True
                self._condition.notify_all()

    def submit(self, session_id: str, request: FrameRequest) -> None:
        """Make ``request`` the session's next render, replacing any request still waiting."""
        with self._condition:
            slot = self._slots.get(session_id)
            if slot is not None:
                slot.pending.put(request)
                slot.scene = request.scene
                self._condition.notify_all()

    def frame_sent(self, session_id: str) -> None:
        """The session's last frame is on the socket: it may have the next render."""
        with self._condition:
            slot = self._slots.get(session_id)
            if slot is not None:
                slot.in_flight = False
                self._condition.notify_all()

    def _run(self) -> None:
        try:
            ctx = create_context()
        except BaseException as error:
            self._start_error = error
            self._started.set()
            return
        self.renderer = str(ctx.info.get("GL_RENDERER", "unknown"))
        self._started.set()
        try:
            self._serve(ctx)
        except BaseException:
            logger.critical("the render thread failed; no session gets frames", exc_info=True)
            raise
        finally:
            for tracer in self._tracers.values():
                tracer.release()
            self._tracers.clear()
            ctx.release()

    def _serve(self, ctx: moderngl.Context) -> None:
        while (work := self._wait_for_work()) is not None:
            self._busy = (time.monotonic(), isinstance(work, _Preparation))
            if isinstance(work, _Preparation):
                self._prepare(ctx, work)
            elif isinstance(work, _Job):
                self._render(work.session_id, work.slot, work.request)
            else:
                self._give_back()
            self._busy = None

    def _wait_for_work(self) -> _Preparation | _Job | object | None:
        """The next piece of work, or None once the worker is stopping."""
        with self._condition:
            while not self._stopping:
                work = self._next_work()
                if work is not None:
                    return work
                self._condition.wait()
            return None

    def _next_work(self) -> _Preparation | _Job | object | None:
        """Scene preparations first, then the next ready session in round-robin order, then
        giving memory back."""
        if self._preparing:
            return self._preparing.pop(0)
        for session_id, slot in self._slots.items():
            request = None if slot.in_flight else slot.pending.take()
            if request is not None:
                slot.in_flight = True
                self._slots.move_to_end(session_id)
                return _Job(session_id, slot, request)
        if self._trim:
            self._trim = False
            return TRIM
        return None

    def _give_back(self) -> None:
        """After a session closed: free the output buffers of raytracers no session uses and
        hand freed heap pages back to the system. Without it a 1280x720 session's ~100 MB
        (buffers, readback frame, codec temporaries) stayed with the process after it left:
        glibc keeps freed heap memory for reuse."""
        with self._condition:
            needed = {slot.scene for slot in self._slots.values()}
            idle = [tracer for name, tracer in self._tracers.items() if name not in needed]
        for tracer in idle:
            tracer.release_frame_buffers()
        if _LIBC is not None:
            _LIBC.malloc_trim(0)

    def _prepare(self, ctx: moderngl.Context, work: _Preparation) -> None:
        if not work.future.set_running_or_notify_cancel():
            return
        try:
            tracer = Raytracer(work.scene, ctx)
        except Exception as error:
            logger.exception("scene %s: building its raytracer failed", work.name)
            work.future.set_exception(error)
            return
        with self._condition:
            old = self._tracers.pop(work.name, None)
            self._tracers[work.name] = tracer
            self._versions[work.name] = work.version
            self._evict_idle_scenes()
        if old is not None:  # the file changed: sessions render the new version from now on
            old.release()
        work.future.set_result(None)

    def _evict_idle_scenes(self) -> None:
        """Release the least recently used raytracers beyond ``MAX_IDLE_SCENES`` that no
        session is using."""
        needed = {slot.scene for slot in self._slots.values()}
        idle = [name for name in self._tracers if name not in needed]
        for name in idle[: max(0, len(idle) - MAX_IDLE_SCENES)]:
            self._tracers.pop(name).release()
            del self._versions[name]

    def _render(self, session_id: str, slot: _Slot, request: FrameRequest) -> None:
        start = time.perf_counter()
        try:
            with self._condition:
                tracer = self._tracers[request.scene]
                self._tracers.move_to_end(request.scene)
            host = slot.host_frame
            if host is None or host.shape != tracer.packed_shape(request.width, request.height):
                host = slot.host_frame = tracer.allocate_packed_frame(request.width, request.height)
            layers = tracer.render_packed(
                request.camera,
                request.width,
                request.height,
                request.smooth_normals,
                request.codec,
                out=host,
            )
        except Exception as error:
            logger.exception("session %s: render failed", session_id)
            self._deliver(slot, RenderFailure(f"render failed: {error}"))
            return
        self.frames_rendered += 1
        queue_ms = max(0.0, 1e3 * (start - request.received_at))
        render_ms = 1e3 * (time.perf_counter() - start)
        self._encode(session_id, slot, request, layers, queue_ms, render_ms)

    def _encode(
        self,
        session_id: str,
        slot: _Slot,
        request: FrameRequest,
        layers: PackedFrame,
        queue_ms: float,
        render_ms: float,
    ) -> None:
        start = time.perf_counter()
        try:
            payload, base = slot.encoder.encode(
                layers, request.codec, request.quality, slot.frames, request.key
            )
            encode_ms = 1e3 * (time.perf_counter() - start)
            view, proj, _ = layers.camera()
            frame = Frame(
                frame_number=slot.frames,
                seq=request.seq,
                client_time_ms=request.client_time_ms,
                view=view,
                proj=proj,
                smooth_normals=request.smooth_normals,
                queue_ms=queue_ms,
                render_ms=render_ms,
                encode_ms=encode_ms,
                server_time_ms=1e3 * time.time(),
                payload=payload,
                base_frame=base,
                quality=request.quality,
                link_mbps=request.link_mbps,
            )
            data = serialize(frame)
        except Exception as error:
            logger.exception("session %s: encoding failed", session_id)
            self._deliver(slot, RenderFailure(f"encoding failed: {error}"))
            return
        rendered = RenderedFrame(
            data,
            slot.frames,
            request.seq,
            queue_ms,
            render_ms,
            encode_ms,
            layers.width * layers.height,
        )
        slot.frames += 1
        self._deliver(slot, rendered)

    def _deliver(self, slot: _Slot, result: RenderedFrame | RenderFailure) -> None:
        if slot.closed:
            return
        try:
            slot.deliver(result)
        except Exception:  # the session's loop may be gone already
            logger.exception("delivering a frame failed")
