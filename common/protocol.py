"""Wire messages between the rwarp server and its clients, and their msgpack framing.

Every websocket message is one binary msgpack map: ``"type"`` holds the ``MessageType``
number and the other keys are the fields of that message's dataclass, by name. Arrays travel
as ``{"dtype": "<f8", "shape": [4, 4], "data": <bytes>}`` (little-endian, C order, dtype from
``protocol_checks.ARRAY_DTYPES``). ``docs/protocol.md`` describes every message for clients.

``serialize()`` and ``parse()`` are a matching pair with no I/O. Constructing a message
validates it (types, finiteness, shapes, ranges) and raises ``ProtocolError`` naming the field,
so ``parse()``, which builds the message from the wire, is also the one place that checks what
a peer sent: whatever bytes it gets, it returns a valid message or raises ``ProtocolError``
(whose ``message_type`` says which message it was, once that is known).

Conventions: ``view`` is world -> camera (rigid, as in ``rwarp.common.camera``); ``proj`` is
OpenGL's perspective matrix of the reference image (guard band included); times are
milliseconds; ``client_time_ms`` is the client's own clock, echoed back unchanged.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar

import msgpack
import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import eye_from_view
from rwarp.common.codec_format import CODECS
from rwarp.common.codec_format import EncodedLayers as EncodedLayers
from rwarp.common.control_messages import MAX_COUNTER as MAX_COUNTER
from rwarp.common.control_messages import MAX_TEXT_CHARS as MAX_TEXT_CHARS
from rwarp.common.control_messages import ErrorMessage as ErrorMessage
from rwarp.common.control_messages import FrameAck as FrameAck
from rwarp.common.control_messages import Ping as Ping
from rwarp.common.control_messages import Pong as Pong
from rwarp.common.control_messages import Unchanged as Unchanged
from rwarp.common.layers import SMOOTHING_MODES
from rwarp.common.protocol_checks import SCENE_NAME, FieldChecks, from_wire, show_value
from rwarp.common.protocol_checks import CloseCode as CloseCode
from rwarp.common.protocol_checks import MessageType as MessageType
from rwarp.common.protocol_checks import ProtocolError as ProtocolError
from rwarp.common.session_params import MAX_SIDE as MAX_SIDE
from rwarp.common.session_params import MIN_SIDE as MIN_SIDE
from rwarp.common.session_params import SessionParams
from rwarp.common.session_params import SessionSettings as SessionSettings

# 2: frames carry packed planes (common.frame_codec); 3: a frame's eye is read off its view;
# 4: flow control (FrameAck, Unchanged), temporal frames (Frame.base_frame); 5: glass;
# 6: lossy geometry as H.264 streams; 7: unfolded glass paths (id-flag bit 26)
PROTOCOL_VERSION = 7
MAX_CLIENT_MESSAGE_BYTES = 64 * 1024
MAX_REFERENCE_SIDE = 8192  # reference resolution (display plus guard band) in a frame
MAX_REFERENCE_PIXELS = 1 << 23
MAX_TOKEN_CHARS = 256
MAX_SCENES = 1024
MAX_FRAME_LAYERS = 64
MAX_PREDICT_MS = 10_000.0
LAYER_NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")
# Farthest a camera may be from the world origin. The GPU traces in float32: reconstructed
# positions err by about 3e-7 |eye| (docs/protocol.md), 0.03 scene units here, 0.3 at 1e6.
MAX_CAMERA_DISTANCE = 1e5
# A Frame's camera is a client's rebuilt and rounded to float32 (2**-24 of it per component).
FRAME_DISTANCE_SLACK = 1e-6


@dataclass(frozen=True, kw_only=True)
class Hello(SessionParams):
    """Client -> server, the first message of a session; answered by ``Welcome`` or a close.

    Its session fields (``SessionParams``): scene, width and height are required, the display
    resolution; the server adds the guard band.
    """

    TYPE: ClassVar[MessageType] = MessageType.HELLO
    version: int
    token: str | None = field(repr=False)  # a credential: never in a repr or an error

    def __post_init__(self) -> None:
        self._int("version", 0, MAX_COUNTER)
        self._secret("token", MAX_TOKEN_CHARS)
        super().__post_init__()


@dataclass(frozen=True, kw_only=True)
class Welcome(SessionParams):
    """Server -> client: the session as the server runs it (every ``SessionParams`` field is
    sent), and the scenes it can render."""

    TYPE: ClassVar[MessageType] = MessageType.WELCOME
    EVERY_FIELD_REQUIRED: ClassVar[bool] = True
    version: int
    session_id: str
    reference_width: int  # the rendered size, guard band included
    reference_height: int
    scenes: tuple[str, ...]

    def __post_init__(self) -> None:
        self._int("version", 0, MAX_COUNTER)
        self._text("session_id", SCENE_NAME, 64)
        super().__post_init__()
        self._int("reference_width", 1, MAX_REFERENCE_SIDE)
        self._int("reference_height", 1, MAX_REFERENCE_SIDE)
        scenes = self.scenes
        if not isinstance(scenes, list | tuple) or len(scenes) > MAX_SCENES:
            self._fail("scenes", f"must be a list of at most {MAX_SCENES} names", scenes)
        for scene in scenes:
            if not isinstance(scene, str) or not SCENE_NAME.fullmatch(scene):
                self._fail("scenes", f"must hold names matching {SCENE_NAME.pattern}", scene)
        object.__setattr__(self, "scenes", tuple(scenes))


@dataclass(frozen=True, eq=False)
class CameraUpdate(FieldChecks):
    """Client -> server at any rate; the server renders the newest one only (latest wins)."""

    TYPE: ClassVar[MessageType] = MessageType.CAMERA
    seq: int  # increasing per session; echoed in the frame rendered for it
    client_time_ms: float
    view: NDArray[np.float64]  # (4, 4) rigid world -> camera of the display camera
    fov_y_deg: float  # of the display camera; the server widens it by the guard band
    near: float = 0.05
    far: float = 500.0
    # Render for the pose this much after client_time_ms, predicted from the session's last
    # cameras (common.pose_prediction; the server caps it at 1 s); 0 renders ``view`` itself.
    predict_ms: float = 0.0
    # How long after client_time_ms the client shows the frames it gets (its median frame
    # age); sizes the adaptive guard band (SessionParams.guard_budget). 0: not measured yet.
    lead_ms: float = 0.0

    def __post_init__(self) -> None:
        self._int("seq", 0, MAX_COUNTER)
        self._float("client_time_ms", -math.inf, math.inf)
        self._view("view", MAX_CAMERA_DISTANCE)
        self._float("fov_y_deg", 1.0, 179.0)
        self._float("near", 1e-6, 1e6)
        self._float("far", 1e-6, 1e7)
        self._float("predict_ms", 0.0, MAX_PREDICT_MS)
        self._float("lead_ms", 0.0, MAX_PREDICT_MS)
        if self.far <= self.near:
            self._fail("far", f"must exceed near ({self.near:g})", self.far)


@dataclass(frozen=True, eq=False)
class Frame(FieldChecks):
    """Server -> client: one rendered reference, the camera it was rendered at, and timings.

    ``view``/``proj`` are the reference camera (guard band included; ``eye`` is read off
    ``view``); ``seq`` and ``client_time_ms`` echo the camera update it was rendered for;
    ``queue_ms`` (update received to render start), ``render_ms`` and ``encode_ms`` are the
    server's stage times;
    ``server_time_ms`` is the server clock when the frame was sent. ``base_frame`` is the
    earlier frame of the session that a temporal payload is coded against (None: the frame
    decodes alone); ``quality`` the lossy quality it was coded at (100 for lossless);
    ``link_mbps`` the server's estimate of the link's throughput when it chose that quality
    (None before the first acknowledgement).
    """

    TYPE: ClassVar[MessageType] = MessageType.FRAME
    frame_number: int
    seq: int
    client_time_ms: float
    view: NDArray[np.float64]
    proj: NDArray[np.float64]
    smooth_normals: str
    queue_ms: float
    render_ms: float
    encode_ms: float
    server_time_ms: float
    payload: EncodedLayers
    base_frame: int | None = None
    quality: int = 100
    link_mbps: float | None = None

    def __post_init__(self) -> None:
        self._int("frame_number", 0, MAX_COUNTER)
        self._int("base_frame", 0, MAX_COUNTER, optional=True)
        if self.base_frame is not None and self.base_frame >= self.frame_number:
            self._fail("base_frame", "must be an earlier frame", self.base_frame)
        self._int("quality", 1, 100)
        self._float("link_mbps", 0.0, math.inf, optional=True)
        self._int("seq", 0, MAX_COUNTER)
        self._float("client_time_ms", -math.inf, math.inf)
        self._view("view", MAX_CAMERA_DISTANCE, slack=FRAME_DISTANCE_SLACK)
        proj = self._array("proj", (4, 4))
        if not (proj[0, 0] > 0.0 and proj[1, 1] > 0.0):
            self._fail("proj", "must have positive focal terms [0, 0] and [1, 1]", proj[0, 0])
        self._choice("smooth_normals", SMOOTHING_MODES)
        for name in ("queue_ms", "render_ms", "encode_ms"):
            self._float(name, 0.0, math.inf)
        self._float("server_time_ms", -math.inf, math.inf)
        self._check_payload()

    @property
    def eye(self) -> NDArray[np.float64]:
        """The reference camera's position, read off ``view``."""
        return eye_from_view(self.view)

    def _check_payload(self) -> None:
        payload = self.payload
        if not isinstance(payload, EncodedLayers):
            self._fail("payload", "must be EncodedLayers", type(payload).__name__)
        width, height = payload.width, payload.height
        for side in (width, height):
            if isinstance(side, bool) or not isinstance(side, int):
                self._fail("payload", "width and height must be integers", side)
            if not 1 <= side <= MAX_REFERENCE_SIDE:
                self._fail("payload", f"width and height must be in 1..{MAX_REFERENCE_SIDE}", side)
        if width * height > MAX_REFERENCE_PIXELS:
            self._fail(
                "payload", f"must have at most {MAX_REFERENCE_PIXELS} pixels", width * height
            )
        if not isinstance(payload.codec, str) or payload.codec not in CODECS:
            self._fail("payload", f"codec must be one of {', '.join(CODECS)}", payload.codec)
        layers = payload.layers
        if not isinstance(layers, dict) or len(layers) > MAX_FRAME_LAYERS:
            self._fail("payload", f"layers must be a map of at most {MAX_FRAME_LAYERS}", layers)
        for name, blob in layers.items():
            if not isinstance(name, str) or not LAYER_NAME.fullmatch(name):
                self._fail("payload", f"layer names must match {LAYER_NAME.pattern}", name)
            if not isinstance(blob, bytes):
                self._fail("payload", f"layer {name} must be bytes", type(blob).__name__)


Message = (
    Hello
    | Welcome
    | CameraUpdate
    | SessionSettings
    | Frame
    | ErrorMessage
    | Ping
    | Pong
    | FrameAck
    | Unchanged
)
MESSAGE_CLASSES: dict[MessageType, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        Welcome,
        CameraUpdate,
        SessionSettings,
        Frame,
        ErrorMessage,
        Ping,
        Pong,
        FrameAck,
        Unchanged,
    )
}
CLIENT_MESSAGE_TYPES = frozenset(
    {
        MessageType.HELLO,
        MessageType.CAMERA,
        MessageType.SETTINGS,
        MessageType.PING,
        MessageType.FRAME_ACK,
    }
)
SERVER_MESSAGE_TYPES = frozenset(MessageType) - CLIENT_MESSAGE_TYPES


def serialize(message: Message) -> bytes:
    """The wire form of ``message``: a msgpack map with ``"type"`` and every field."""
    body: dict[str, object] = {"type": int(message.TYPE)}
    for spec in fields(message):
        value = getattr(message, spec.name)
        if isinstance(value, np.ndarray):
            data = np.ascontiguousarray(value, dtype="<f8")
            value = {"dtype": "<f8", "shape": list(data.shape), "data": data.tobytes()}
        elif isinstance(value, EncodedLayers):
            value = {k: getattr(value, k) for k in ("width", "height", "codec", "layers")}
        elif isinstance(value, tuple):
            value = list(value)
        body[spec.name] = value
    packed: bytes = msgpack.packb(body, use_bin_type=True)
    return packed


def parse(data: bytes, *, max_bytes: int | None = None) -> Message:
    """The message in ``data``; raises ``ProtocolError`` (naming the field) for anything else.

    Messages other than ``Frame`` longer than ``MAX_CLIENT_MESSAGE_BYTES`` are refused, and
    any message longer than ``max_bytes`` when given (both with ``MESSAGE_TOO_BIG``).
    """
    return _parse(data, max_bytes, frozenset(MessageType), "anyone")


def parse_client_message(data: bytes) -> Message:
    """``parse`` for the server: size-capped, and only the messages a client may send."""
    return _parse(data, MAX_CLIENT_MESSAGE_BYTES, CLIENT_MESSAGE_TYPES, "clients")


def parse_server_message(data: bytes) -> Message:
    """``parse`` for the client: only the messages a server sends."""
    return _parse(data, None, SERVER_MESSAGE_TYPES, "servers")


def _parse(
    data: bytes, max_bytes: int | None, allowed: frozenset[MessageType], sender: str
) -> Message:
    body = _unpack(data, max_bytes)
    message_type = _message_type(body)
    try:
        # The direction first: a message sent the wrong way is refused whatever its fields.
        if message_type not in allowed:
            raise ProtocolError(
                f"type {message_type.name} is not sent by {sender}", CloseCode.PROTOCOL_ERROR
            )
        return _build(MESSAGE_CLASSES[message_type], body, len(data))
    except ProtocolError as error:
        error.message_type = message_type
        raise


def _unpack(data: bytes, max_bytes: int | None) -> dict[Any, Any]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("message must be binary msgpack", CloseCode.UNSUPPORTED)
    if max_bytes is not None and len(data) > max_bytes:
        raise ProtocolError(
            f"message of {len(data)} bytes exceeds {max_bytes}", CloseCode.MESSAGE_TOO_BIG
        )
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as error:  # msgpack raises many types for corrupt input
        # from None: the cause may quote the bytes, a token's among them
        raise ProtocolError(
            f"message is not valid msgpack ({type(error).__name__})", CloseCode.PROTOCOL_ERROR
        ) from None
    if not isinstance(body, dict):
        raise ProtocolError("message must be a msgpack map", CloseCode.PROTOCOL_ERROR)
    return body


def _message_type(body: dict[Any, Any]) -> MessageType:
    tag = body.get("type")
    if isinstance(tag, bool) or not isinstance(tag, int) or tag not in set(MessageType):
        raise ProtocolError(
            f"type {show_value(tag)} is not a message type", CloseCode.PROTOCOL_ERROR
        )
    return MessageType(tag)


def _build(cls: type[Message], body: dict[Any, Any], size: int) -> Message:
    if cls is not Frame and size > MAX_CLIENT_MESSAGE_BYTES:
        raise ProtocolError(
            f"{cls.__name__} of {size} bytes exceeds {MAX_CLIENT_MESSAGE_BYTES}",
            CloseCode.MESSAGE_TOO_BIG,
        )
    if cls in (Hello, Welcome):
        _check_version(cls.__name__, body.get("version"))
    names = {spec.name for spec in fields(cls)}
    unknown = sorted(show_value(key) for key in body if key != "type" and key not in names)
    if unknown:
        raise ProtocolError(
            f"{cls.__name__} has unknown field(s) {', '.join(unknown)}", CloseCode.PROTOCOL_ERROR
        )
    every = getattr(cls, "EVERY_FIELD_REQUIRED", False)
    missing = [
        f.name for f in fields(cls) if (every or f.default is MISSING) and f.name not in body
    ]
    if missing:
        raise ProtocolError(
            f"{cls.__name__} lacks field(s) {', '.join(missing)}", CloseCode.PROTOCOL_ERROR
        )
    values: dict[str, Any] = {
        key: from_wire(cls.__name__, key, value) for key, value in body.items()
    }
    del values["type"]
    return cls(**values)


def _check_version(owner: str, version: object) -> None:
    """Checked before any other field: another version may have other fields."""
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"{owner}.version must be an integer, got {show_value(version)}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(
            f"{owner}.version {version} is not supported; this side speaks protocol version "
            f"{PROTOCOL_VERSION}",
            CloseCode.UNSUPPORTED,
        )
