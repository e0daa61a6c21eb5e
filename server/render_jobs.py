"""The render contract: what a session asks of a ``Renderer`` and what it gets back.

Three classes implement ``Renderer``: ``rwarp.server.render_child.LocalRenderer`` (the render
thread and its scenes, in this process), ``rwarp.server.render_process.RenderProcess`` (the
same in a child process, over ``rwarp.server.render_pipe``) and
``rwarp.server.render_supervisor.RenderSupervisor`` (a render process kept running), which
is what the server's sessions talk to (``SessionHub.renderer``).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from rwarp.common.camera import Camera


@dataclass(frozen=True)
class FrameRequest:
    """What to render for a session: the reference camera and size, guard band included."""

    scene: str
    camera: Camera
    width: int
    height: int
    smooth_normals: str
    codec: str
    quality: int
    seq: int
    client_time_ms: float
    # time.perf_counter() in the server process when the camera update (or settings) arrived;
    # the render process compares it with its own: on Linux both read CLOCK_MONOTONIC.
    received_at: float
    link_mbps: float | None = None  # the session's throughput estimate, sent in the frame
    key: bool = False  # start the session's colour streams again (the client lost them)


@dataclass(frozen=True)
class RenderedFrame:
    """A serialised ``Frame`` message ready for the socket, and its numbers for logging."""

    data: bytes
    frame_number: int
    seq: int
    queue_ms: float
    render_ms: float
    encode_ms: float
    pixels: int = 0  # of the reference


@dataclass(frozen=True)
class RenderFailure:
    """Rendering or encoding a session's frame raised; the message is for the server log."""

    message: str


Delivery = Callable[[RenderedFrame | RenderFailure], None]


@runtime_checkable
class Renderer(Protocol):
    """What the sessions call; every call returns at once (the work happens elsewhere)."""

    def add_scene(self, name: str) -> Future[None]:
        """Make the catalog's scene ``name`` renderable; the future fails with why it is not."""
        ...

    def open_session(self, session_id: str, deliver: Delivery) -> None:
        """From now on, ``deliver`` gets the session's frames (or failures), in order."""
        ...

    def close_session(self, session_id: str) -> None: ...

    def submit(self, session_id: str, request: FrameRequest) -> None:
        """Make ``request`` the session's next render, replacing one not yet started."""
        ...

    def frame_sent(self, session_id: str) -> None:
        """The session's last frame is on its socket: it may have the next render."""
        ...
