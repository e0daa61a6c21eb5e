"""Messages and helpers of the wire-message tests (test_protocol, test_protocol_properties)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import msgpack
import numpy as np
import pytest

from rwarp.common.camera import Camera, eye_from_view, guard_band
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    CameraUpdate,
    Frame,
    Hello,
    Message,
    Ping,
    ProtocolError,
    SessionSettings,
    Welcome,
    parse,
    serialize,
)

CAMERA = Camera(eye=np.array([1.0, 2.0, 5.0]), target=np.array([0.0, 1.0, 0.0]))


WELCOME = Welcome(
    PROTOCOL_VERSION, "s-1", "rough", 640, 360, 768, 432, "off", "lossy", 80, 0.2,
    ("rough", "thesis"),
)  # fmt: skip


def hello(**changes: Any) -> Hello:
    return replace(Hello(PROTOCOL_VERSION, "secret", "thesis", 1280, 720), **changes)


def camera_update(view: np.ndarray | None = None) -> CameraUpdate:
    return CameraUpdate(3, 12.5, CAMERA.view() if view is None else view, 60.0)


def frame(**payload_changes: Any) -> Frame:
    payload: dict[str, Any] = {"width": 32, "height": 18, "codec": "lossless"}
    payload["layers"] = {"depth": b"\x00" * 9}
    payload.update(payload_changes)
    return Frame(
        7, 3, 12.5, CAMERA.view(), CAMERA.proj(16 / 9), CAMERA.eye, "aware", 1.0, 20.0, 3.0,
        1e12, EncodedLayers(**payload),
    )  # fmt: skip


def raw(message: Message) -> dict[str, Any]:
    body: dict[str, Any] = msgpack.unpackb(serialize(message))
    return body


def error_of(body: object) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        parse(msgpack.packb(body))
    assert "\n" not in str(info.value)
    return info.value


def frame_rendered_for(update: CameraUpdate, rounding: type[np.floating[Any]]) -> Frame:
    """The Frame a server sends for ``update``: the camera rebuilt from the view and widened by
    a guard band (server/session.py), its view, proj and eye passed through ``rounding``."""
    eye = eye_from_view(update.view)
    display = Camera(eye, eye - update.view[2, :3], update.view[1, :3], update.fov_y_deg)
    camera, width, height = guard_band(display, 64, 36, 0.2)
    matrices = (camera.view(), camera.proj(width / height), camera.eye)
    view, proj, eye = (matrix.astype(rounding).astype(np.float64) for matrix in matrices)
    payload = EncodedLayers(width, height, "lossless", {})
    return Frame(0, update.seq, 1.0, view, proj, eye, "off", 0.0, 0.0, 0.0, 0.0, payload)


VALID = [serialize(m) for m in (hello(), camera_update(), frame(), Ping(1.0), SessionSettings())]
