"""What a session renders, and how one of its camera updates becomes a render request."""

from __future__ import annotations

from dataclasses import dataclass, replace

from rwarp.common.camera import Camera, eye_from_view, guard_band, guard_band_size
from rwarp.common.protocol import CameraUpdate, Hello, SessionSettings
from rwarp.server.render_worker import FrameRequest

MAX_CLOSE_REASON_BYTES = 123  # RFC 6455: a close frame's payload is at most 125 bytes


@dataclass(frozen=True)
class SessionConfig:
    """What a session renders; set by ``Hello`` and changed by ``SessionSettings``."""

    scene: str
    width: int
    height: int
    smooth_normals: str
    codec: str
    quality: int
    guard_band: float

    @classmethod
    def from_hello(cls, hello: Hello) -> SessionConfig:
        return cls(
            hello.scene,
            hello.width,
            hello.height,
            hello.smooth_normals,
            hello.codec,
            hello.quality,
            hello.guard_band,
        )

    def changed(self, settings: SessionSettings) -> SessionConfig:
        names = ("scene", "width", "height", "smooth_normals", "codec", "quality", "guard_band")
        changes = {name: getattr(settings, name) for name in names}
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    @property
    def reference_size(self) -> tuple[int, int]:
        """The rendered size, guard band included."""
        return guard_band_size(self.width, self.height, self.guard_band)


def camera_from_update(update: CameraUpdate) -> Camera:
    """The display camera of a (validated, rigid) world-to-camera matrix."""
    view = update.view
    eye = eye_from_view(view)
    back, up = view[2, :3], view[1, :3]
    return Camera(eye, eye - back, up, update.fov_y_deg, update.near, update.far)


def frame_request(update: CameraUpdate, config: SessionConfig, received_at: float) -> FrameRequest:
    """The render request for ``update``; ``ValueError`` when the guard band cannot widen it."""
    camera, width, height = guard_band(
        camera_from_update(update), config.width, config.height, config.guard_band
    )
    return FrameRequest(
        scene=config.scene,
        camera=camera,
        width=width,
        height=height,
        smooth_normals=config.smooth_normals,
        codec=config.codec,
        quality=config.quality,
        seq=update.seq,
        client_time_ms=update.client_time_ms,
        received_at=received_at,
    )


def close_reason(text: str) -> str:
    """``text`` cut to what fits a close frame, at a character boundary."""
    return text.encode()[:MAX_CLOSE_REASON_BYTES].decode(errors="ignore")
