"""The wire messages of ``bench/soak.py``'s clients, built from ``docs/protocol.md`` with msgpack.

They are not built by ``rwarp.common.protocol``: the server side may be changing while this
runs, and half the cases send what that module would refuse to build. Only the message type
numbers are the product's (``MessageType``); the protocol version is the one ``GET /health``
reports.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from bench.soak_server import TOKEN
from rwarp.common.protocol_checks import MessageType as Msg


def pack(body: dict[Any, Any]) -> bytes:
    data: bytes = msgpack.packb(body, use_bin_type=True)
    return data


def array_map(values: NDArray[np.float64], shape: list[Any] | None = None) -> dict[str, Any]:
    data = np.ascontiguousarray(values, dtype="<f8").tobytes()
    return {"dtype": "<f8", "shape": shape or list(values.shape), "data": data}


def look_at(eye: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """World-to-camera matrix of a camera at ``eye`` looking at ``target`` (+Y up, -Z ahead)."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, (0.0, 1.0, 0.0))
    right /= np.linalg.norm(right)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, np.cross(right, forward), -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def orbit_view(t: float, phase: float = 0.0) -> NDArray[np.float64]:
    angle = 0.4 * t + phase
    eye = np.array([10.0 * np.sin(angle), 5.0, -1.0 + 10.0 * np.cos(angle)])
    return look_at(eye, np.array([0.0, 1.0, -1.0]))


def hello_bytes(version: int, token: Any = TOKEN, **fields: Any) -> bytes:
    body = {"scene": "thesis", "width": 160, "height": 90, **fields}
    return pack({"type": Msg.HELLO, "version": version, "token": token, **body})


def camera_bytes(seq: int, t: float, phase: float = 0.0, view: Any = None) -> bytes:
    view = array_map(orbit_view(t, phase)) if view is None else view
    body = {"seq": seq, "client_time_ms": 1e3 * t, "view": view, "fov_y_deg": 60.0}
    return pack({"type": Msg.CAMERA, **body})


def ping_bytes(client_time_ms: float) -> bytes:
    return pack({"type": Msg.PING, "client_time_ms": client_time_ms})


def welcome_bytes(version: int) -> bytes:
    sizes = {"width": 160, "height": 90, "reference_width": 160, "reference_height": 90}
    rest = {"smooth_normals": "off", "codec": "lossless", "quality": 90, "guard_band": 0.0}
    body = {"version": version, "session_id": "abc", "scene": "thesis", **sizes, **rest}
    return pack({"type": Msg.WELCOME, **body, "scenes": ["thesis"]})


def decode(data: bytes | str) -> tuple[int, dict[Any, Any]]:
    """(message type, the map) of a server message; type -1 for anything not a typed map."""
    if isinstance(data, str):
        return -1, {"text": data}
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # msgpack raises many types for bad input
        return -1, {}
    kind = body.get("type") if isinstance(body, dict) else None
    return (kind, body) if isinstance(kind, int) and isinstance(body, dict) else (-1, {})


def pong_echoes(marker: float, pong: dict[Any, Any]) -> bool:
    """Whether ``pong`` answers the PING sent with ``client_time_ms`` = ``marker``."""
    return bool(pong.get("client_time_ms") == marker)
