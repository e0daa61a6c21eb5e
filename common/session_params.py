"""The session parameters, declared once: what a client asks the server to render.

``SessionParams`` is the one declaration. Each field carries its wire check, its help text
and the default the tools ask for (``rwarp view``, the harness), and everything else is built
from it: the ``Hello`` and ``Welcome`` messages extend it, ``SessionSettings`` holds its
fields again, each optional (the two lists are compared at import) and is the one way
settings are applied (``SessionSettings.applied_to``), the server's session runs one, the
client's options and the harness settings hold one, and the command lines add its options
with ``rwarp.common.session_options``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING, Field, dataclass, field, fields, replace
from typing import Any, ClassVar, TypeVar

from rwarp.common.camera import guard_band_size
from rwarp.common.codec_format import CODECS
from rwarp.common.layers import SMOOTHING_MODES
from rwarp.common.protocol_checks import FieldChecks, MessageType

DEFAULT_SCENE = "thesis"  # the scene the tools ask for when not told (a built-in one)
MIN_SIDE, MAX_SIDE = 16, 4096  # display resolution a client may ask for
# "auto": the server picks a frame codec, its quality and the reference density that fit the
# link (server.stream_control); the others fix the frame codec.
AUTO_CODEC = "auto"
SESSION_CODECS = (AUTO_CODEC, *CODECS)

Check = Callable[[FieldChecks, str, bool], None]  # (message, field name, None allowed)


def _ints(low: int, high: int) -> Check:
    return lambda message, name, optional: message._int(name, low, high, optional)


def _floats(low: float, high: float) -> Check:
    return lambda message, name, optional: message._float(name, low, high, optional)


def _choices(choices: tuple[str, ...]) -> Check:
    return lambda message, name, optional: message._choice(name, choices, optional)


def _scene_name(message: FieldChecks, name: str, optional: bool) -> None:
    message._scene(name, optional)


def _param(
    check: Check,
    help: str,
    *,
    default: object = MISSING,
    wire_default: object = MISSING,
    tool_default: object = MISSING,
    choices: tuple[str, ...] | None = None,
    metavar: str | None = None,
) -> Any:
    """A ``SessionParams`` field: ``wire_default`` is what a message lacking it means (none:
    the field is required), ``tool_default`` what ``rwarp view`` asks for when not told;
    ``default`` sets both."""
    if default is not MISSING:
        wire_default = tool_default = default
    metadata = {
        "check": check,
        "help": help,
        "tool_default": tool_default,
        "choices": choices,
        "metavar": metavar,
    }
    if wire_default is MISSING:
        return field(metadata=metadata)
    return field(default=wire_default, metadata=metadata)


@dataclass(frozen=True, kw_only=True)
class SessionParams(FieldChecks):
    """What a session renders: the scene, the display size and how frames are made."""

    scene: str = _param(_scene_name, "a scene name the server knows", tool_default=DEFAULT_SCENE)
    width: int = _param(_ints(MIN_SIDE, MAX_SIDE), "display width, pixels", tool_default=960)
    height: int = _param(_ints(MIN_SIDE, MAX_SIDE), "display height, pixels", tool_default=540)
    smooth_normals: str = _param(
        _choices(SMOOTHING_MODES),
        "normal smoothing for the reflection search",
        default="off",
        choices=SMOOTHING_MODES,
    )
    codec: str = _param(
        _choices(SESSION_CODECS),
        "frame compression; auto: the best that fits the link at the target reference rate",
        wire_default="lossless",
        tool_default=AUTO_CODEC,
        choices=SESSION_CODECS,
    )
    quality: int = _param(
        _ints(1, 100),
        "lossy codec quality, 1..100 (with auto: the highest it uses)",
        default=90,
    )
    # A fraction of the display's half-width added on every side of the rendered reference.
    guard_band: float = _param(
        _floats(0.0, 1.0),
        "margin rendered beyond the display on every side, a fraction of its half-width",
        wire_default=0.0,
        tool_default=0.2,
        metavar="MARGIN",
    )

    guard_budget: float = _param(
        _floats(0.0, 16.0),
        "adaptive guard band: while the camera turns (and while the session is young) the band "
        "widens to cover it, to at most this many times the plain band's pixels; 0: fixed",
        wire_default=0.0,
        tool_default=2.0,
        metavar="TIMES",
    )
    density: float = _param(
        _floats(0.25, 1.0),
        "reference pixels per side, a fraction of the display's (with auto: the most it uses)",
        default=1.0,
    )
    target_fps: float = _param(
        _floats(1.0, 240.0),
        "reference rate the auto codec chooses its quality for, frames a second",
        default=30.0,
        metavar="FPS",
    )
    max_mbps: float = _param(
        _floats(0.0, 100_000.0),
        "most the stream may take, Mbit/s (the auto codec stays below it); 0: no bound",
        default=0.0,
        metavar="MBPS",
    )

    def __post_init__(self) -> None:
        check_session_fields(self, optional=False)

    @classmethod
    def tool_defaults(cls, **overrides: Any) -> SessionParams:
        """What the tools ask for when not told, with ``overrides``."""
        values = {spec.name: spec.metadata["tool_default"] for spec in session_fields()}
        return cls(**(values | overrides))

    def session_params(self) -> SessionParams:
        """The session parameters of this object (a message that extends them, or itself)."""
        return SessionParams(**self.session_values())

    def session_values(self) -> dict[str, Any]:
        return {spec.name: getattr(self, spec.name) for spec in session_fields()}

    @property
    def reference_size(self) -> tuple[int, int]:
        """The rendered size, guard band included (the plain band's, with an adaptive one)."""
        return guard_band_size(self.width, self.height, self.guard_band)


def session_fields() -> tuple[Field[Any], ...]:
    return fields(SessionParams)


SESSION_PARAM_NAMES = tuple(spec.name for spec in session_fields())


def check_session_fields(message: FieldChecks, optional: bool) -> None:
    """Check (and normalise) the session fields of ``message``; None passes if ``optional``."""
    for spec in session_fields():
        spec.metadata["check"](message, spec.name, optional)


@dataclass(frozen=True, kw_only=True)
class SessionSettings(FieldChecks):
    """Client -> server: change the session; ``None`` (or a missing field) leaves a setting
    unchanged. Its fields are those of ``SessionParams``, each optional (checked at import)."""

    TYPE: ClassVar[MessageType] = MessageType.SETTINGS
    scene: str | None = None
    width: int | None = None
    height: int | None = None
    smooth_normals: str | None = None
    codec: str | None = None
    quality: int | None = None
    guard_band: float | None = None
    guard_budget: float | None = None
    density: float | None = None
    target_fps: float | None = None
    max_mbps: float | None = None

    def __post_init__(self) -> None:
        check_session_fields(self, optional=True)

    def changes(self) -> dict[str, Any]:
        """The settings this message changes, by name."""
        values = {name: getattr(self, name) for name in SESSION_PARAM_NAMES}
        return {name: value for name, value in values.items() if value is not None}

    def applied_to(self, params: Params) -> Params:
        """``params`` (``SessionParams`` or a message extending them) with these changes: the
        one way settings are applied (the server's session, the client's next ``Hello``, the
        command lines)."""
        return replace(params, **self.changes())


Params = TypeVar("Params", bound=SessionParams)
_SETTINGS_TYPES = [(spec.name, spec.type) for spec in fields(SessionSettings)]
if [(spec.name, f"{spec.type} | None") for spec in session_fields()] != _SETTINGS_TYPES:
    raise TypeError(f"SessionSettings' fields {_SETTINGS_TYPES} are not SessionParams' optional")
