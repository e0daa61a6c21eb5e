"""The render process's own side: a ``LocalRenderer`` driven by commands from its pipe.

The parent side, and why rendering runs in a process of its own, is ``rwarp.server.render_process``.
The child loads scenes by catalog name in a loader thread and keeps them by file version
(``SceneStore``): a scene is read once per version of its file, a version that failed is not
read again, and when a changed file no longer loads the last version that did stays in
service.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import signal
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing.connection import Connection
from pathlib import Path

from rwarp.common.scene import Scene
from rwarp.common.scene_json import SceneError
from rwarp.server import render_pipe as pipe
from rwarp.server.render_jobs import Delivery, FrameRequest, RenderedFrame, RenderFailure
from rwarp.server.render_worker import RenderWorker
from rwarp.server.scene_catalog import SceneCatalog, SceneVersion

logger = logging.getLogger("rwarp.server")


class SceneStore:
    """The scenes the worker renders, by name and file version."""

    def __init__(self, catalog: SceneCatalog, worker: RenderWorker) -> None:
        self.catalog = catalog
        self.worker = worker
        self._good: dict[str, tuple[SceneVersion, Scene]] = {}  # the last version that loaded
        self._failed: dict[str, tuple[SceneVersion, str]] = {}

    def prepare(self, name: str) -> str | None:
        """Have the worker's raytracer for scene ``name`` built; None, or why it cannot be."""
        version = self.catalog.version(name)
        if version is None:
            return f"unknown scene {name!r}"
        if self.worker.scene_version(name) == version:
            return None
        failed = self._failed.get(name)
        if failed is None or failed[0] != version:
            try:
                self._good[name] = (version, self.catalog.load(name))
                self._failed.pop(name, None)
            except SceneError as error:
                self._failed[name] = (version, str(error))
                logger.warning("scene %s does not load: %s", name, error)
        if name not in self._good:
            return self._failed[name][1]
        good_version, scene = self._good[name]
        try:
            self.worker.build_scene(name, scene, good_version).result()
        except Exception as error:
            logger.exception("scene %s: building its raytracer failed", name)
            return f"building its raytracer failed: {error!r}"
        return None


class LocalRenderer:
    """The ``Renderer`` in this process: a ``RenderWorker`` and its ``SceneStore``, scenes
    loaded by catalog name in a loader thread (what the render process runs; tests use it
    in-process)."""

    def __init__(self, scene_dir: Path | None) -> None:
        self.worker = RenderWorker()
        self._store = SceneStore(SceneCatalog(scene_dir), self.worker)
        self._loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rwarp-scene")

    def start(self) -> None:
        """Start the render thread; raises ``GLError`` where it gets no GL context."""
        self.worker.start()

    def stop(self) -> None:
        self._loader.shutdown(wait=True, cancel_futures=True)
        self.worker.stop()

    @property
    def renderer(self) -> str:
        return self.worker.renderer

    @property
    def frames_rendered(self) -> int:
        return self.worker.frames_rendered

    def add_scene(self, name: str) -> Future[None]:
        future: Future[None] = Future()

        def load() -> None:
            error = self._store.prepare(name)
            if error is None:
                future.set_result(None)
            else:
                future.set_exception(RuntimeError(error))

        self._loader.submit(load)
        return future

    def open_session(self, session_id: str, deliver: Delivery) -> None:
        self.worker.open_session(session_id, deliver)

    def close_session(self, session_id: str) -> None:
        self.worker.close_session(session_id)

    def submit(self, session_id: str, request: FrameRequest) -> None:
        self.worker.submit(session_id, request)

    def frame_sent(self, session_id: str) -> None:
        self.worker.frame_sent(session_id)


def child_main(conn: Connection, scene_dir: Path | None, log_level: str) -> None:
    """The render process: a ``LocalRenderer`` driven by the commands from the pipe
    (``rwarp.server.render_pipe``).

    It ignores SIGINT and SIGTERM (a terminal's Ctrl+C or systemd reach the whole process
    group): it lives exactly as long as its pipe to the server, which stops it after the
    sessions were closed, or whose end it sees when the server is gone.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    level = logging.DEBUG if log_level == "trace" else getattr(logging, log_level.upper())
    logging.basicConfig(level=level, format="%(levelname)s:     [render] %(message)s")
    send_lock = threading.Lock()

    def send(message: pipe.Answer) -> None:
        with send_lock:
            conn.send(message)

    renderer = LocalRenderer(scene_dir)
    try:
        renderer.start()
    except Exception as error:
        send(pipe.StartFailed(str(error)))
        return
    send(pipe.Started(renderer.renderer))

    def scene_ready(name: str, future: Future[None]) -> None:
        error = future.exception()
        send(pipe.SceneReady(name, None if error is None else str(error)))

    def delivery(session_id: str) -> Delivery:
        def deliver(result: RenderedFrame | RenderFailure) -> None:
            send(pipe.Result(session_id, result, renderer.frames_rendered))

        return deliver

    try:
        while True:
            try:
                command: pipe.Command = conn.recv()
            except (EOFError, OSError):  # the server is gone
                break
            match command:
                case pipe.Stop():
                    break
                case pipe.LoadScene(name):
                    future = renderer.add_scene(name)
                    future.add_done_callback(functools.partial(scene_ready, name))
                case pipe.OpenSession(session_id):
                    renderer.open_session(session_id, delivery(session_id))
                case pipe.CloseSession(session_id):
                    renderer.close_session(session_id)
                case pipe.Submit(session_id, request) if request is not None:
                    renderer.submit(session_id, request)
                case pipe.FrameSent(session_id):
                    renderer.frame_sent(session_id)
                case pipe.Heartbeat(number):
                    send(pipe.Alive(number, *renderer.worker.busy()))
                case _:
                    logger.error("render process: an unknown command %r", command)
    finally:
        renderer.stop()
        with contextlib.suppress(OSError, ValueError):
            send(pipe.Stopped())
        conn.close()
