"""What a session asks of the render thread and what it gets back (``rwarp.server.render_worker``
runs them; ``rwarp.server.render_process`` carries them across the process boundary)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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
