"""The harness's side of the wire: a real ``rwarp serve`` on a free loopback port (a daemon
thread; it renders in its own process) and ``ReferenceSource``, which asks it for references
one by one through the client's own ``Receiver`` and decodes them the client's way.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from rwarp.client.display import DEFAULT_CONNECT_TIMEOUT_S
from rwarp.client.receiver import ReceivedFrame, Receiver
from rwarp.client.stats import GAVE_UP_STATES
from rwarp.common.camera import Camera
from rwarp.common.protocol import PROTOCOL_VERSION, CameraUpdate, Hello, SessionSettings
from rwarp.common.session_params import SessionParams
from rwarp.harness.errors import HarnessError
from rwarp.server.builtin_scenes import BUILTIN_SCENES
from rwarp.server.scene_catalog import SCENE_NAME
from rwarp.server.stream_control import Choice
from rwarp.server.threaded_server import ThreadedServer


@dataclass(frozen=True)
class SceneSource:
    """Where the harness's ``--scene`` comes from: the name a HELLO asks for, and the folder a
    local server offers it from (None for a built-in scene)."""

    name: str
    scene_dir: Path | None


def scene_source(scene: str) -> SceneSource:
    """A built-in name, or a ``.json`` scene file served by its name (the file's stem)."""
    if scene in BUILTIN_SCENES:
        return SceneSource(scene, None)
    path = Path(scene)
    if path.suffix.lower() != ".json":
        raise HarnessError(
            "scene",
            f" {scene}: expected a built-in scene ({', '.join(BUILTIN_SCENES)}) "
            "or a .json scene file",
        )
    if not SCENE_NAME.fullmatch(path.stem) or path.stem in BUILTIN_SCENES:
        raise HarnessError(
            "scene",
            f" {scene}: a server offers a file by its name, which must match "
            "[A-Za-z0-9_-]{1,64} and not be a built-in scene's: rename the file",
        )
    return SceneSource(path.stem, path.resolve().parent)


class LocalServer(ThreadedServer):
    """``rwarp serve`` in this process on 127.0.0.1 (``with LocalServer() as server: ...``),
    offering the scene files of ``scene_dir`` beside the built-ins."""

    def __init__(self, scene_dir: Path | None = None) -> None:
        # No token, whatever $RWARP_TOKEN says (which the settings would read): the harness's
        # own HELLO sends none, and the server listens on 127.0.0.1 for it alone.
        super().__init__(scene_dir=scene_dir, token=None)

    def start(self) -> None:
        try:
            super().start()
        except RuntimeError as error:
            raise HarnessError(None, f"the harness's {error}") from None


class ReferenceSource:
    """Requests references for given cameras, in order, one at a time, on one session (one
    smoothing mode), each made as a ``Choice`` of the simulated session's flow control."""

    def __init__(
        self, url: str, hello: Hello, timeout_s: float = 60.0, given: bool = False
    ) -> None:
        """``given``: ``url`` is the user's ``--server`` (a failure to connect names it)."""
        self.given = given
        # Connecting gives up as rwarp view does: a server that is not there is said at once.
        self.receiver = Receiver(url, hello, connect_timeout_s=DEFAULT_CONNECT_TIMEOUT_S)
        self.timeout_s = timeout_s
        self.smoothing = hello.smooth_normals
        self._choice = Choice(hello.codec, hello.quality, hello.density)
        self._seq = 0
        self._number = 0

    def __enter__(self) -> ReferenceSource:
        self.receiver.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.receiver.stop()

    def fetch(
        self,
        camera: Camera,
        client_time_ms: float,
        predict_ms: float = 0.0,
        lead_ms: float = 0.0,
        choice: Choice | None = None,
    ) -> ReceivedFrame:
        """The server's reference for ``camera`` (for the pose predicted ``predict_ms`` on,
        when that is not 0; ``lead_ms``: the frame age measured, for an adaptive guard band),
        made as ``choice`` says (None: as the session is)."""
        if choice is not None and choice != self._choice:
            codec, quality, density = choice.codec, choice.quality, choice.density
            self.receiver.send_settings(
                SessionSettings(codec=codec, quality=quality, density=density)
            )
            self._choice = choice
        smoothing = self.smoothing
        self._seq += 1
        update = CameraUpdate(
            seq=self._seq,
            client_time_ms=client_time_ms,
            view=camera.view(),
            fov_y_deg=float(camera.fov_y_deg),
            near=float(camera.near),
            far=float(camera.far),
            predict_ms=predict_ms,
            lead_ms=lead_ms,
        )
        self.receiver.send_camera(update)
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            answered = self.receiver.wait_for("frame", left, after=self._number, seq=self._seq)
            if left <= 0 or not answered:
                stats = self.receiver.stats()
                reason = f": {stats.error}" if stats.error else ""
                gave_up = stats.state in GAVE_UP_STATES
                if gave_up and stats.error:  # at once, not after the timeout: say only why
                    if self.given:
                        raise HarnessError("server", f": {stats.error}")
                    raise HarnessError(None, f"the harness's server: {stats.error}")
                raise HarnessError(
                    None,
                    f"no reference from {self.receiver.url} within {self.timeout_s:g} s "
                    f"({stats.state}{reason})",
                )
            frame = self.receiver.latest()
            assert frame is not None
            unchanged = self.receiver.unchanged()
            if unchanged is not None and unchanged.seq == self._seq:
                return frame  # the camera did not move: the frame it has is exact for it
            self._number = frame.number
            header = frame.header
            if header.seq == self._seq and header.smooth_normals == smoothing:
                return frame


def hello_for(session: SessionParams, given_server: bool = False) -> Hello:
    """The harness's HELLO: for its own server none, for the user's ``--server`` the token of
    ``$RWARP_TOKEN`` if set (as ``rwarp view`` takes it; never written to the outputs)."""
    token = (os.environ.get("RWARP_TOKEN") or None) if given_server else None
    return Hello(version=PROTOCOL_VERSION, token=token, **session.session_values())
