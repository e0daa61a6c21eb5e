"""Field validation shared by the wire messages of ``rwarp.common.protocol`` (which re-exports
``CloseCode``, ``MessageType`` and ``ProtocolError``; import them from there), and the
decoding of the fields that are not plain msgpack values (arrays, the frame payload).

Every check names the field as ``Message.field`` and shows the offending value in at most 40
characters, so a ``ProtocolError`` message is one line that says what to fix -- except for a
token, whose value is never shown (error texts become close reasons and log lines).
"""

from __future__ import annotations

import math
import numbers
import re
from enum import IntEnum
from typing import Any, ClassVar, NoReturn

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import eye_from_view, is_rigid
from rwarp.common.codec_format import EncodedLayers

SCENE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
ARRAY_DTYPES: dict[str, type[np.floating[Any]]] = {"<f8": np.float64, "<f4": np.float32}
ARRAY_SHAPES = {"view": (4, 4), "proj": (4, 4)}  # the array fields, by name
PAYLOAD_KEYS = frozenset({"width", "height", "codec", "layers"})


class MessageType(IntEnum):
    HELLO = 1
    WELCOME = 2
    CAMERA = 3
    SETTINGS = 4
    FRAME = 5
    ERROR = 6
    PING = 7
    PONG = 8
    FRAME_ACK = 9
    UNCHANGED = 10


class CloseCode(IntEnum):
    """Websocket close codes (RFC 6455) used by rwarp, also sent in ``ErrorMessage.code``."""

    NORMAL = 1000
    GOING_AWAY = 1001
    # not msgpack, not a map, unknown type, unknown/missing fields, a message sent the wrong way
    PROTOCOL_ERROR = 1002
    UNSUPPORTED = 1003  # other protocol version, or a text message
    INVALID_DATA = 1007  # a field of the wrong type, out of range or not finite
    POLICY_VIOLATION = 1008  # bad or missing token
    MESSAGE_TOO_BIG = 1009
    INTERNAL_ERROR = 1011
    TRY_AGAIN_LATER = 1013  # too many sessions


class ProtocolError(ValueError):
    """A message that cannot be accepted; ``close_code`` says how to answer it.

    ``message_type`` is the type of the message being parsed or built, ``None`` when the
    bytes were not a msgpack map with a known type: a server can then tell a bad
    ``SessionSettings`` value (answered, the session goes on) from a fatal error.
    """

    def __init__(
        self,
        message: str,
        close_code: CloseCode = CloseCode.INVALID_DATA,
        message_type: MessageType | None = None,
    ) -> None:
        super().__init__(message)
        self.close_code = close_code
        self.message_type = message_type


def show_value(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def from_wire(owner: str, name: str, value: object) -> Any:
    """The value of field ``owner.name`` as the message's constructor takes it."""
    if name in ARRAY_SHAPES:
        return decode_array(f"{owner}.{name}", value, ARRAY_SHAPES[name])
    if name == "payload":
        if not isinstance(value, dict) or set(value) != PAYLOAD_KEYS:
            raise ProtocolError(
                f"{owner}.payload must be a map of {', '.join(sorted(PAYLOAD_KEYS))}"
            )
        return EncodedLayers(**value)
    if name == "scenes" and isinstance(value, list):
        return tuple(value)
    return value


def decode_array(field: str, value: object, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """The float64 array of a wire map ``{"dtype", "shape", "data"}`` of exactly ``shape``."""
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise ProtocolError(f"{field} must be a map of dtype, shape and data")
    dtype_name, wire_shape, data = value["dtype"], value["shape"], value["data"]
    if not isinstance(dtype_name, str) or dtype_name not in ARRAY_DTYPES:
        raise ProtocolError(f"{field}.dtype must be one of {', '.join(ARRAY_DTYPES)}")
    # type(), not ==: 4.0 == 4 and True == 1, but only integers are sizes
    if not isinstance(wire_shape, list) or any(type(side) is not int for side in wire_shape):
        raise ProtocolError(
            f"{field}.shape must be a list of integers, got {show_value(wire_shape)}"
        )
    if wire_shape != list(shape):
        raise ProtocolError(f"{field}.shape must be {list(shape)}, got {show_value(wire_shape)}")
    dtype = np.dtype(ARRAY_DTYPES[dtype_name]).newbyteorder("<")
    if not isinstance(data, bytes) or len(data) != math.prod(shape) * dtype.itemsize:
        raise ProtocolError(f"{field}.data must be {math.prod(shape) * dtype.itemsize} bytes")
    return np.frombuffer(data, dtype).reshape(shape).astype(np.float64)


class FieldChecks:
    """Validation helpers for the message dataclasses (frozen: values are set through object)."""

    TYPE: ClassVar[MessageType | None] = None  # None: not a message (``SessionParams``)

    def _fail(self, name: str, problem: str, value: object) -> NoReturn:
        raise ProtocolError(
            f"{type(self).__name__}.{name} {problem}, got {show_value(value)}",
            message_type=self.TYPE,
        )

    def _int(self, name: str, low: int, high: int, optional: bool = False) -> None:
        value = getattr(self, name)
        if value is None and optional:
            return
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            self._fail(name, "must be an integer", value)
        if not low <= int(value) <= high:
            self._fail(name, f"must be in {low}..{high}", value)
        object.__setattr__(self, name, int(value))

    def _float(self, name: str, low: float, high: float, optional: bool = False) -> None:
        value = getattr(self, name)
        if value is None and optional:
            return
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            self._fail(name, "must be a number", value)
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not (math.isfinite(number) and low <= number <= high):
            self._fail(name, f"must be a finite number in [{low:g}, {high:g}]", value)
        object.__setattr__(self, name, number)

    def _bool(self, name: str) -> None:
        value = getattr(self, name)
        if not isinstance(value, bool):
            self._fail(name, "must be a boolean", value)

    def _choice(self, name: str, choices: tuple[str, ...], optional: bool = False) -> None:
        value = getattr(self, name)
        if not (value is None and optional) and (
            not isinstance(value, str) or value not in choices
        ):
            self._fail(name, f"must be one of {', '.join(choices)}", value)

    def _text(self, name: str, pattern: re.Pattern[str] | None, max_chars: int) -> None:
        value = getattr(self, name)
        if not isinstance(value, str) or len(value) > max_chars:
            self._fail(name, f"must be a string of at most {max_chars} characters", value)
        if pattern is not None and not pattern.fullmatch(value):
            self._fail(name, f"must match {pattern.pattern}", value)

    def _secret(self, name: str, max_chars: int) -> None:
        """As ``_text`` (``None`` allowed), but the error shows the value's type, never it."""
        value = getattr(self, name)
        if value is None:
            return
        if not isinstance(value, str):
            found = type(value).__name__
        elif len(value) > max_chars:
            found = "a longer string"
        elif not value.isprintable():
            found = "a string with non-printable characters"
        else:
            return
        raise ProtocolError(
            f"{type(self).__name__}.{name} must be a string of at most {max_chars} printable "
            f"characters, got {found} (value not shown)",
            message_type=self.TYPE,
        )

    def _scene(self, name: str, optional: bool = False) -> None:
        if not (getattr(self, name) is None and optional):
            self._text(name, SCENE_NAME, 64)

    def _array(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        value = getattr(self, name)
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            self._fail(name, f"must be a float array of shape {shape}", type(value).__name__)
        if array.shape != shape:
            self._fail(name, f"must have shape {shape}", array.shape)
        if not np.all(np.isfinite(array)):
            self._fail(name, "must be finite", "inf or nan")
        array.setflags(write=False)
        object.__setattr__(self, name, array)
        return array

    def _view(self, name: str, max_distance: float, slack: float = 0.0) -> NDArray[np.float64]:
        """A rigid view whose camera is within ``max_distance`` (times ``1 + slack``) of the
        world origin."""
        view = self._array(name, (4, 4))
        if not is_rigid(view):
            self._fail(name, "must be a rigid world-to-camera matrix", "another matrix")
        # The eye is bounded, not the translation: the server renders from it, and the two
        # lengths agree only within the rigidity tolerance. A translation far past the limit
        # is measured alone (hypot cannot overflow; the product could).
        length = math.hypot(*view[:3, 3])
        distance = (
            float(np.linalg.norm(eye_from_view(view))) if length < 2 * max_distance else length
        )
        if distance > max_distance * (1.0 + slack):
            self._fail(
                name, f"must place the camera within {max_distance:g} of the world origin", distance
            )
        return view
