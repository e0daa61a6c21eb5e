"""Field validation shared by the wire messages of ``common.protocol`` (which re-exports
``CloseCode`` and ``ProtocolError``; import them from there).

Every check names the field as ``Message.field`` and shows the offending value in at most 40
characters, so a ``ProtocolError`` message is one line that says what to fix.
"""

from __future__ import annotations

import math
import numbers
import re
from enum import IntEnum
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

SCENE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
MAX_COORDINATE = 1e6  # largest camera translation accepted


class CloseCode(IntEnum):
    """Websocket close codes (RFC 6455) used by rwarp, also sent in ``ErrorMessage.code``."""

    NORMAL = 1000
    GOING_AWAY = 1001
    PROTOCOL_ERROR = 1002  # not msgpack, not a map, unknown type, unknown/missing fields
    UNSUPPORTED = 1003  # other protocol version, or a text message
    INVALID_DATA = 1007  # a field of the wrong type, out of range or not finite
    POLICY_VIOLATION = 1008  # bad or missing token
    MESSAGE_TOO_BIG = 1009
    INTERNAL_ERROR = 1011
    TRY_AGAIN_LATER = 1013  # too many sessions


class ProtocolError(ValueError):
    """A message that cannot be accepted; ``close_code`` says how to answer it."""

    def __init__(self, message: str, close_code: CloseCode = CloseCode.INVALID_DATA) -> None:
        super().__init__(message)
        self.close_code = close_code


def show_value(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class FieldChecks:
    """Validation helpers for the message dataclasses (frozen: values are set through object)."""

    def _fail(self, name: str, problem: str, value: object) -> NoReturn:
        raise ProtocolError(f"{type(self).__name__}.{name} {problem}, got {show_value(value)}")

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

    def _view(self, name: str) -> NDArray[np.float64]:
        view = self._array(name, (4, 4))
        rotation = view[:3, :3]
        rigid = (
            np.allclose(view[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6)
            # Entries of an orthonormal matrix are at most 1: checked first, so that huge
            # (finite) ones cannot overflow the product below.
            and np.abs(rotation).max() <= 1.0 + 1e-4
            and np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4)
            and np.linalg.det(rotation) > 0.0
        )
        if not rigid:
            self._fail(name, "must be a rigid world-to-camera matrix", "another matrix")
        if np.abs(view[:3, 3]).max() > MAX_COORDINATE:
            self._fail(name, f"translation must be within {MAX_COORDINATE:g}", view[:3, 3].max())
        return view
