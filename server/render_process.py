"""The render thread in a process of its own, so that rendering never stalls the event loop.

A render thread inside the server process would compete with the event loop, and with it
every session's I/O, for the interpreter lock (measured on 2 cores while one session
streamed, when moderngl still held the lock through every dispatch: another session's pings
took 19-22 ms at the 99th percentile, against 6-8 ms with this process), and a crash in the
GL driver would take the server down. So the ``RenderWorker`` (the render
thread, see ``rwarp.server.render_worker``) runs in a child process started with ``spawn``
(``rwarp.server.render_child``), and ``RenderProcess`` offers the parent the same methods,
forwarding them over a pipe. The child also loads the scenes (by catalog name) and sends
each finished frame back as serialised bytes; a reader thread in the parent hands them to
the sessions' ``deliver`` callbacks. Commands go out through a writer thread, so the event
loop never waits on the pipe while the child is inside a long GL call (and reads nothing);
render requests not yet written are replaced by newer ones (latest wins already here). A
crash in the GL driver ends the child, not the server: the reader reaps it and tells every
session its render process ended, with how (close 1011). ``heartbeat`` and ``kill`` are
for ``rwarp.server.render_supervisor``, which notices a hang and starts a new process.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

from rwarp.common.gl import GLError
from rwarp.common.latest import Latest
from rwarp.server import render_pipe as pipe
from rwarp.server.render_child import child_main
from rwarp.server.render_jobs import Delivery, FrameRequest, RenderedFrame, RenderFailure

logger = logging.getLogger("rwarp.server")

START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 10.0


class RenderProcess:
    """Parent side: a ``Renderer`` whose work is done in the child (``LocalRenderer`` there),
    over the pipe messages of ``rwarp.server.render_pipe``."""

    def __init__(self, scene_dir: Path | None, log_level: str = "info") -> None:
        context = multiprocessing.get_context("spawn")
        self._conn, child_conn = context.Pipe()
        self._child_conn = child_conn
        self._process = context.Process(
            target=child_main,
            args=(child_conn, scene_dir, log_level),
            name="rwarp-render",
            daemon=True,
        )
        # Guards the tables below. Commands go out through a writer thread: a child busy in
        # a long GL call reads no commands, and the event loop must never wait on the pipe.
        self._lock = threading.Condition()
        self._commands: deque[pipe.Command] = deque()
        self._latest: dict[str, Latest[FrameRequest]] = {}  # submitted, not yet written
        self._deliveries: dict[str, Delivery] = {}
        self._scene_futures: dict[str, Future[None]] = {}
        self._dead = False
        self._reader = threading.Thread(target=self._read, name="rwarp-render-reader", daemon=True)
        self._writer = threading.Thread(target=self._write, name="rwarp-render-writer", daemon=True)
        self.renderer = ""
        self.frames_rendered = 0
        # Heartbeat: when the child last answered one, and how long its render thread had
        # then been inside one frame or scene (see ``rwarp.server.render_supervisor``).
        self.last_alive = time.monotonic()
        self.frame_s = 0.0
        self.scene_s = 0.0
        self._kill_reason: str | None = None
        self.exit_reason: str | None = None
        self.on_exit: Callable[[str], None] | None = None  # called once, with exit_reason
        self.on_frame: Callable[[RenderedFrame], None] | None = None

    def start(self) -> None:
        """Start the child and wait for its GL context; raises ``GLError`` without one."""
        self._process.start()
        self._child_conn.close()
        if not self._conn.poll(START_TIMEOUT_S):
            self._process.kill()
            raise RuntimeError(f"the render process did not start within {START_TIMEOUT_S} s")
        answer: pipe.Answer = self._conn.recv()
        if not isinstance(answer, pipe.Started):
            self._process.join(STOP_TIMEOUT_S)
            raise GLError(answer.error if isinstance(answer, pipe.StartFailed) else repr(answer))
        self.renderer = answer.renderer
        self.last_alive = time.monotonic()
        self._reader.start()
        self._writer.start()

    def stop(self) -> None:
        self._send(pipe.Stop())  # also wakes the writer when the child is gone already
        if self._process.is_alive():
            self._process.join(STOP_TIMEOUT_S)
        if self._process.is_alive():
            logger.warning("the render process did not stop; killing it")
            self._process.kill()
            self._process.join()
        for thread in (self._reader, self._writer):
            if thread.is_alive():
                thread.join(STOP_TIMEOUT_S)
        self._conn.close()

    def kill(self, reason: str) -> None:
        """End the child now (it hung); its sessions are failed with ``reason``."""
        self._kill_reason = reason
        with contextlib.suppress(OSError, ValueError):
            self._process.kill()

    def heartbeat(self, number: int) -> None:
        self._send(pipe.Heartbeat(number))

    @property
    def alive(self) -> bool:
        return not self._dead and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def add_scene(self, name: str) -> Future[None]:
        """Have the child load the catalog's scene ``name`` and build its raytracer, unless it
        has it already; the future is done when it has. One request per name at a time."""
        with self._lock:
            future = self._scene_futures.get(name)
            if future is None:
                future = Future()
                if self._dead:
                    future.set_exception(RuntimeError("the render process exited"))
                    return future
                self._scene_futures[name] = future
                self._send_locked(pipe.LoadScene(name))
            return future

    def open_session(self, session_id: str, deliver: Delivery) -> None:
        with self._lock:
            self._deliveries[session_id] = deliver
            self._send_locked(pipe.OpenSession(session_id))

    def close_session(self, session_id: str) -> None:
        with self._lock:
            self._latest.pop(session_id, None)
            if self._deliveries.pop(session_id, None) is not None:
                self._send_locked(pipe.CloseSession(session_id))

    def submit(self, session_id: str, request: FrameRequest) -> None:
        """Replace the session's request, here if the last one is not written yet."""
        with self._lock:
            if not self._latest.setdefault(session_id, Latest()):
                self._commands.append(pipe.Submit(session_id))
                self._lock.notify()
            self._latest[session_id].put(request)

    def frame_sent(self, session_id: str) -> None:
        self._send(pipe.FrameSent(session_id))

    def _send(self, command: pipe.Command) -> None:
        with self._lock:
            self._send_locked(command)

    def _send_locked(self, command: pipe.Command) -> None:
        self._commands.append(command)
        self._lock.notify()

    def _write(self) -> None:
        while True:
            with self._lock:
                while not self._commands:
                    self._lock.wait()
                command = self._commands.popleft()
                if isinstance(command, pipe.Submit):
                    slot = self._latest.get(command.session_id)
                    request = None if slot is None else slot.take()
                    if request is None:  # the session closed meanwhile
                        continue
                    command = pipe.Submit(command.session_id, request)
            try:
                self._conn.send(command)
            except (OSError, ValueError):  # the child is gone; the reader says so
                return
            if isinstance(command, pipe.Stop):
                return

    def _read(self) -> None:
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(message, pipe.Stopped):
                return
            try:
                self._handle(message)
            except Exception:  # one bad message must not end the reader (and all frames)
                logger.exception("handling a message of the render process failed")
        self._child_died()

    def _handle(self, message: pipe.Answer) -> None:
        match message:
            case pipe.Result(session_id, result, rendered):
                self.frames_rendered = rendered
                with self._lock:
                    deliver = self._deliveries.get(session_id)
                if isinstance(result, RenderedFrame) and self.on_frame is not None:
                    self.on_frame(result)
                if deliver is not None:
                    _call(deliver, result)
            case pipe.Alive(_, frame_s, scene_s):
                self.last_alive, self.frame_s, self.scene_s = time.monotonic(), frame_s, scene_s
            case pipe.SceneReady(name, error):
                self._scene_ready(name, error)
            case _:
                logger.error("an unknown message from the render process: %r", message)

    def _scene_ready(self, name: str, error: str | None) -> None:
        with self._lock:
            future = self._scene_futures.pop(name, None)
        if future is None or future.done():
            return
        if error is None:
            future.set_result(None)
        else:
            future.set_exception(RuntimeError(error))

    def _child_died(self) -> None:
        self._process.join(STOP_TIMEOUT_S)  # reap it: no zombie left behind
        reason = self._kill_reason or _exit_description(self._process.exitcode)
        self.exit_reason = reason
        logger.error("%s; its sessions are closed", reason)
        with self._lock:
            self._dead = True
            deliveries = list(self._deliveries.values())
            futures = list(self._scene_futures.values())
            self._scene_futures.clear()
        if self.on_exit is not None:  # first: whoever hears of the failures asks the supervisor
            self.on_exit(reason)
        for deliver in deliveries:
            _call(deliver, RenderFailure(reason))
        for future in futures:
            if not future.done():
                future.set_exception(RuntimeError(reason))


def _exit_description(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        with contextlib.suppress(ValueError):
            return f"the render process was killed by {signal.Signals(-exitcode).name}"
        return f"the render process was killed by signal {-exitcode}"
    return f"the render process exited (status {exitcode})"


def _call(deliver: Delivery, result: RenderedFrame | RenderFailure) -> None:
    try:
        deliver(result)
    except Exception:  # the session's event loop may be closed already
        logger.exception("delivering a frame failed")
