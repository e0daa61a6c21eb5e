"""The messages on the pipe between the server and its render process, shared by both ends.

The parent (``rwarp.server.render_process``) sends commands; the child
(``rwarp.server.render_child``) answers. Each is a small frozen dataclass that ``pickle``
carries as it is (the pipe is a ``multiprocessing`` connection between two processes of one
installation, never a network); each end matches them by type, and one it does not know is
logged as an error and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

from rwarp.server.render_jobs import FrameRequest, RenderedFrame, RenderFailure

# Parent -> child.


@dataclass(frozen=True, slots=True)
class LoadScene:
    """Load the catalog's scene ``name`` and build its raytracer (answered by ``SceneReady``)."""

    name: str


@dataclass(frozen=True, slots=True)
class OpenSession:
    session_id: str


@dataclass(frozen=True, slots=True)
class CloseSession:
    session_id: str


@dataclass(frozen=True, slots=True)
class Submit:
    """The session's newest request (the parent fills ``request`` in as it writes)."""

    session_id: str
    request: FrameRequest | None = None


@dataclass(frozen=True, slots=True)
class FrameSent:
    """The session's last frame is on its socket: it may have the next render."""

    session_id: str


@dataclass(frozen=True, slots=True)
class Heartbeat:
    number: int


@dataclass(frozen=True, slots=True)
class Stop:
    pass


Command = LoadScene | OpenSession | CloseSession | Submit | FrameSent | Heartbeat | Stop

# Child -> parent.


@dataclass(frozen=True, slots=True)
class Started:
    """The child has its GL context (``renderer``: the GL renderer string)."""

    renderer: str


@dataclass(frozen=True, slots=True)
class StartFailed:
    error: str


@dataclass(frozen=True, slots=True)
class SceneReady:
    """``LoadScene`` done: ``error`` is None, or why the scene cannot be rendered."""

    name: str
    error: str | None


@dataclass(frozen=True, slots=True)
class Result:
    """A session's frame (or why it failed), and the child's frame count so far."""

    session_id: str
    result: RenderedFrame | RenderFailure
    frames_rendered: int


@dataclass(frozen=True, slots=True)
class Alive:
    """The answer to ``Heartbeat`` ``number``: how long the render thread has been inside its
    current frame (``frame_s``) or scene preparation (``scene_s``), 0 when it is not."""

    number: int
    frame_s: float
    scene_s: float


@dataclass(frozen=True, slots=True)
class Stopped:
    pass


Answer = Started | StartFailed | SceneReady | Result | Alive | Stopped
