"""Messages and helpers of the wire-message tests (test_protocol, test_protocol_properties)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import msgpack
import numpy as np
import pytest

from rwarp.common.camera import Camera, guard_band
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

CAMERA = Camera.look_at(eye=np.array([1.0, 2.0, 5.0]), target=np.array([0.0, 1.0, 0.0]))


WELCOME = Welcome(
    version=PROTOCOL_VERSION, session_id="s-1", scene="rough", width=640, height=360,
    reference_width=768, reference_height=432, smooth_normals="off", codec="lossy", quality=80,
    guard_band=0.2, scenes=("rough", "thesis"),
)  # fmt: skip


def hello(**changes: Any) -> Hello:
    return replace(
        Hello(version=PROTOCOL_VERSION, token="secret", scene="thesis", width=1280, height=720),
        **changes,
    )


def camera_update(view: np.ndarray | None = None) -> CameraUpdate:
    return CameraUpdate(3, 12.5, CAMERA.view() if view is None else view, 60.0)


def frame(**payload_changes: Any) -> Frame:
    payload: dict[str, Any] = {"width": 32, "height": 18, "codec": "lossless"}
    payload["layers"] = {"depth": b"\x00" * 9}
    payload.update(payload_changes)
    return Frame(
        7, 3, 12.5, CAMERA.view(), CAMERA.proj(16 / 9), "aware", 1.0, 20.0, 3.0,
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
    """The Frame a server sends for ``update``: the camera of the view widened by a guard band
    (server/session_state.py), its view and proj passed through ``rounding``."""
    display = Camera.from_view(update.view, update.fov_y_deg)
    camera, width, height = guard_band(display, 64, 36, 0.2)
    matrices = (camera.view(), camera.proj(width / height))
    view, proj = (matrix.astype(rounding).astype(np.float64) for matrix in matrices)
    payload = EncodedLayers(width, height, "lossless", {})
    return Frame(0, update.seq, 1.0, view, proj, "off", 0.0, 0.0, 0.0, 0.0, payload)


VALID = [serialize(m) for m in (hello(), camera_update(), frame(), Ping(1.0), SessionSettings())]
