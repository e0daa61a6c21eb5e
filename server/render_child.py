"""The render process's own side: a ``RenderWorker`` driven by commands from its pipe.

The parent side, and why rendering runs in a process of its own, is ``rwarp.server.render_process``.
The child loads scenes by catalog name in a loader thread and keeps them by file version
(``SceneStore``): a scene is read once per version of its file, a version that failed is not
read again, and when a changed file no longer loads the last version that did stays in
service.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from rwarp.common.scene import Scene
from rwarp.common.scene_json import SceneError
from rwarp.server.render_jobs import Delivery, RenderedFrame, RenderFailure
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
            self.worker.add_scene(name, scene, good_version).result()
        except Exception as error:
            logger.exception("scene %s: building its raytracer failed", name)
            return f"building its raytracer failed: {error!r}"
        return None


def child_main(conn: Connection, scene_dir: Path | None, log_level: str) -> None:
    """The render process: a ``RenderWorker`` driven by the commands from the pipe.

    It ignores SIGINT and SIGTERM (a terminal's Ctrl+C or systemd reach the whole process
    group): it lives exactly as long as its pipe to the server, which stops it after the
    sessions were closed, or whose end it sees when the server is gone.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    level = logging.DEBUG if log_level == "trace" else getattr(logging, log_level.upper())
    logging.basicConfig(level=level, format="%(levelname)s:     [render] %(message)s")
    send_lock = threading.Lock()

    def send(*message: Any) -> None:
        with send_lock:
            conn.send(message)

    worker = RenderWorker()
    try:
        worker.start()
    except Exception as error:
        send("failed", str(error))
        return
    send("started", worker.renderer)
    store = SceneStore(SceneCatalog(scene_dir), worker)
    loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rwarp-scene")

    def load(name: str) -> None:
        send("scene", name, store.prepare(name))

    def delivery(session_id: str) -> Delivery:
        def deliver(result: RenderedFrame | RenderFailure) -> None:
            send("result", session_id, result, worker.frames_rendered)

        return deliver

    try:
        while True:
            try:
                command = conn.recv()
            except (EOFError, OSError):  # the server is gone
                break
            kind = command[0]
            if kind == "stop":
                break
            if kind == "scene":
                loader.submit(load, command[1])
            elif kind == "open":
                worker.open_session(command[1], delivery(command[1]))
            elif kind == "close":
                worker.close_session(command[1])
            elif kind == "submit":
                worker.submit(command[1], command[2])
            elif kind == "sent":
                worker.frame_sent(command[1])
            elif kind == "heartbeat":
                send("alive", command[1], worker.busy_s())
    finally:
        loader.shutdown(wait=True, cancel_futures=True)
        worker.stop()
        with contextlib.suppress(OSError, ValueError):
            send("stopped")
        conn.close()
