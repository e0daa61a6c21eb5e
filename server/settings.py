"""The one settings object of ``rwarp serve``: read by the CLI, the app and the tests.

Every field is also an environment variable with the prefix ``RWARP_`` (``RWARP_PORT``,
``RWARP_TOKEN``, ...) and a command-line option (``--port``, ``--token``, ...); the options
are generated from the fields below, so a new setting is written once. Explicit values (the
command line, keyword arguments in tests) win over the environment, which wins over the
defaults.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from rwarp.common.protocol import MAX_REFERENCE_PIXELS, MAX_TOKEN_CHARS

DEFAULT_PORT = 8765
# 2560x1440: a 1080p display with a 0.2 guard band (2304x1296) fits, 4K does not. The
# render thread keeps one host frame per session of 7 vec4 layers (112 bytes a pixel).
DEFAULT_MAX_PIXELS = 2560 * 1440


def _seconds(default: float, description: str) -> Any:
    """A positive number of seconds."""
    return Field(default, gt=0.0, description=description, json_schema_extra={"metavar": "SECONDS"})


def _count(default: int, low: int, high: int, description: str) -> Any:
    return Field(
        default, ge=low, le=high, description=description, json_schema_extra={"metavar": "N"}
    )


class ServerSettings(BaseSettings):
    """Settings of one server process; see ``docs/serve.md`` for each one's purpose."""

    model_config = SettingsConfigDict(env_prefix="RWARP_", extra="forbid", frozen=True)

    host: str = Field(
        default="127.0.0.1",
        description="address to bind; the default serves this machine only "
        "(0.0.0.0 exposes the server: set a token)",
    )
    port: int = Field(
        default=DEFAULT_PORT, ge=0, le=65535, description="TCP port to listen on (0: any free one)"
    )
    scene_dir: Path | None = Field(
        default=None,
        description="folder whose *.json scene files are offered by name, beside the built-ins",
        json_schema_extra={"metavar": "DIR"},
    )
    token: SecretStr | None = Field(
        default=None,
        description="shared secret every client must send in its HELLO (prefer RWARP_TOKEN "
        "over the command line, where other users can read it)",
        json_schema_extra={"metavar": "T"},
    )
    max_sessions: int = _count(
        8, 1, 1024, "concurrent sessions; the next connection is closed with 1013"
    )
    max_pixels: int = Field(
        default=DEFAULT_MAX_PIXELS,
        ge=16 * 16,
        le=MAX_REFERENCE_PIXELS,  # a larger reference than a frame may carry
        description="largest reference image (guard band included) a session may ask for, "
        "in pixels",
        json_schema_extra={"metavar": "N"},
    )
    max_pending: int = _count(
        32,
        1,
        4096,
        "connections that have not sent a valid HELLO yet; they never take a session slot, "
        "and the next one is closed with 1013",
    )
    hello_timeout_s: float = _seconds(
        5.0,
        "seconds a new connection has to send its HELLO",
    )
    header_timeout_s: float = _seconds(
        5.0,
        "seconds an HTTP connection has to send a complete request header",
    )
    send_timeout_s: float = _seconds(
        15.0,
        "seconds a session's socket may stay unwritable (a client that does not "
        "read) before the connection is dropped",
    )
    scene_timeout_s: float = _seconds(
        120.0,
        "seconds the render process may take to load a scene and build its "
        "raytracer before the HELLO is refused with 1011",
    )
    hang_timeout_s: float = _seconds(
        120.0,
        "seconds the render process may spend on one frame before it is taken as "
        "hung, killed and started again (its sessions are closed with 1011)",
    )
    max_pings_per_s: float = Field(
        default=20.0,
        gt=0.0,
        description="sustained PING rate per session (bursts of twice that pass); a client "
        "over it is closed with 1008",
        json_schema_extra={"metavar": "RATE"},
    )
    log_level: str = Field(default="info", description="uvicorn log level")

    @field_validator("scene_dir")
    @classmethod
    def _scene_dir_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_dir():
            raise ValueError(f"{value} is not a directory")
        return value

    @field_validator("token")
    @classmethod
    def _token_not_empty(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and not value.get_secret_value():
            raise ValueError("must not be empty (leave it unset to disable the token check)")
        if value is not None and not value.get_secret_value().isprintable():
            # HELLO refuses tokens with control characters (a newline from a file, say).
            raise ValueError("must be printable characters only (no newline or control code)")
        if value is not None and len(value.get_secret_value()) > MAX_TOKEN_CHARS:
            # ... and longer ones: no client could join a server that asks for one.
            raise ValueError(f"must be at most {MAX_TOKEN_CHARS} characters (HELLO's bound)")
        return value

    @field_validator("log_level")
    @classmethod
    def _known_log_level(cls, value: str) -> str:
        levels = ("critical", "error", "warning", "info", "debug", "trace")
        if value.lower() not in levels:
            raise ValueError(f"must be one of {', '.join(levels)}")
        return value.lower()

    def token_bytes(self) -> bytes | None:
        """The token as bytes for ``hmac.compare_digest``, or None when none is required."""
        return None if self.token is None else self.token.get_secret_value().encode()
