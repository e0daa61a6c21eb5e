"""Keeps a render process running: a heartbeat, hang detection and restarts with backoff.

``RenderSupervisor`` offers the sessions the methods of the current ``RenderProcess`` and a
monitor thread that sends the child a heartbeat every ``HEARTBEAT_S``. The child answers from
its command thread (which is not the render thread) with how long its render thread has been
inside the current frame or scene preparation. The process counts as

* **hung** when no answer came for ``HEARTBEAT_TIMEOUT_S`` (stopped, deadlocked, or stuck in
  a call that holds the interpreter lock), or when one frame has taken longer than
  ``hang_timeout_s`` or one scene preparation longer than ``scene_timeout_s`` (a GPU that
  never finishes a dispatch): it is killed;
* **dead** when its pipe closed (a driver crash, the OOM killer, ``kill -9``).

Either way the sessions it served are closed with 1011 and the reason, ``/health`` reports
``degraded`` until a new process has its GL context, and a new process is started after a
backoff that doubles from ``FIRST_BACKOFF_S`` to ``MAX_BACKOFF_S`` while restarts keep failing
or the new processes die young, and is reset once one has run ``STABLE_S``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from enum import StrEnum
from pathlib import Path

from rwarp.server.metrics import ServerMetrics
from rwarp.server.render_jobs import Delivery, FrameRequest
from rwarp.server.render_process import RenderProcess

logger = logging.getLogger("rwarp.server")

HEARTBEAT_S = 0.5
HEARTBEAT_TIMEOUT_S = 3.0
FIRST_BACKOFF_S = 0.25
MAX_BACKOFF_S = 30.0
STABLE_S = 60.0


class SupervisorState(StrEnum):
    RUNNING = "running"
    RESTARTING = "restarting"
    STOPPED = "stopped"


RUNNING, RESTARTING, STOPPED = SupervisorState


class RenderSupervisor:
    """A ``Renderer`` that keeps a render process running (see the module docstring)."""

    def __init__(
        self,
        scene_dir: Path | None,
        log_level: str,
        hang_timeout_s: float,
        scene_timeout_s: float,
        metrics: ServerMetrics | None = None,
    ) -> None:
        self._new_process: Callable[[], RenderProcess] = lambda: RenderProcess(scene_dir, log_level)
        self.process = self._new_process()
        self.hang_timeout_s = hang_timeout_s
        self.scene_timeout_s = scene_timeout_s
        self.metrics = metrics
        self.state: SupervisorState = STOPPED
        self.problem: str | None = None  # why the last process ended, while restarting
        self.restarts = 0
        self._running = threading.Event()
        self._stopping = threading.Event()
        self._wake = threading.Event()  # the monitor's: a process exited, or stop()
        self._backoff_s = FIRST_BACKOFF_S
        self._started_at = 0.0
        self._frames_before = 0  # frames rendered by the processes before the current one
        self._monitor = threading.Thread(target=self._watch, name="rwarp-render-watch", daemon=True)

    def start(self) -> None:
        """Start the first render process; raises ``GLError`` where it gets no GL context."""
        self._launch(self.process)
        self._monitor.start()

    def stop(self) -> None:
        self._stopping.set()
        self._wake.set()
        if self._monitor.is_alive():
            self._monitor.join()
        self._running.clear()
        self.state = STOPPED
        self.process.stop()

    # The current process's side of the sessions' calls.

    @property
    def alive(self) -> bool:
        return self.state == RUNNING and self.process.alive

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def renderer(self) -> str:
        return self.process.renderer

    @property
    def frames_rendered(self) -> int:
        return self._frames_before + self.process.frames_rendered

    def wait_running(self, timeout_s: float) -> bool:
        """Block until a render process is running (after a restart); False on timeout."""
        return self._running.wait(timeout_s)

    def add_scene(self, name: str) -> Future[None]:
        return self.process.add_scene(name)

    def open_session(self, session_id: str, deliver: Delivery) -> None:
        self.process.open_session(session_id, deliver)

    def close_session(self, session_id: str) -> None:
        self.process.close_session(session_id)

    def submit(self, session_id: str, request: FrameRequest) -> None:
        self.process.submit(session_id, request)

    def frame_sent(self, session_id: str) -> None:
        self.process.frame_sent(session_id)

    # Supervision.

    def _launch(self, process: RenderProcess) -> None:
        if self.metrics is not None:
            process.on_frame = lambda frame: self.metrics.observe_frame(  # type: ignore[union-attr]
                frame.queue_ms, frame.render_ms, frame.encode_ms
            )
        process.on_exit = lambda reason: self._exited(process, reason)
        process.start()
        self.process = process
        self._started_at = time.monotonic()
        self.state, self.problem = RUNNING, None
        self._running.set()

    def _exited(self, process: RenderProcess, reason: str) -> None:
        """``process``'s reader saw it end: no new session may go to it from now on."""
        if process is self.process and self.state == RUNNING:
            self._running.clear()
            self.state, self.problem = RESTARTING, reason
        self._wake.set()

    def _watch(self) -> None:
        beat = 0
        while True:
            self._wake.wait(HEARTBEAT_S)
            self._wake.clear()
            if self._stopping.is_set():
                return
            process = self.process
            if self.state == RUNNING:
                beat += 1
                problem = self._check(process, beat)
                if problem is None:
                    if time.monotonic() - self._started_at > STABLE_S:
                        self._backoff_s = FIRST_BACKOFF_S
                    continue
                self._running.clear()
                self.state, self.problem = RESTARTING, problem
                if process.alive:
                    process.kill(problem)
            logger.error("%s; restarting it", self.problem)
            process.stop()  # reaps it; its reader has failed the sessions with the reason
            self._restart()

    def _check(self, process: RenderProcess, beat: int) -> str | None:
        """Why ``process`` must be replaced, or None while it is healthy."""
        if process.exit_reason is not None or not process.alive:
            return process.exit_reason or "the render process exited"
        silent_s = time.monotonic() - process.last_alive
        if silent_s > HEARTBEAT_TIMEOUT_S:
            return f"the render process stopped answering ({silent_s:.1f} s without a heartbeat)"
        if process.frame_s > self.hang_timeout_s:
            return f"the render process spent over {self.hang_timeout_s:g} s on one frame"
        if process.scene_s > self.scene_timeout_s:
            return f"the render process spent over {self.scene_timeout_s:g} s on one scene"
        process.heartbeat(beat)
        return None

    def _restart(self) -> None:
        if self._stopping.wait(self._backoff_s):
            return
        self._backoff_s = min(2.0 * self._backoff_s, MAX_BACKOFF_S)
        self._frames_before += self.process.frames_rendered
        process = self._new_process()
        try:
            self._launch(process)
        except Exception as error:  # no GL context this time: try again after the backoff
            logger.error("restarting the render process failed: %s", error)
            self.process = process
            return
        self.restarts += 1
        if self.metrics is not None:
            self.metrics.restarts.inc()
        logger.warning("render process restarted (pid %s)", process.pid)
