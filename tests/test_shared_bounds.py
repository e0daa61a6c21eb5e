"""The bounds that ``rwarp serve``'s settings, the session parameters and the wire protocol
share, checked against each other in one place: a server must never accept a setting that
no client can meet (a token longer than a ``Hello`` may carry, say), nor allow a session a
reference that a frame may not carry."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest
from pydantic import ValidationError

from rwarp.common.camera import guard_band_size
from rwarp.common.protocol import (
    MAX_REFERENCE_PIXELS,
    MAX_REFERENCE_SIDE,
    MAX_TOKEN_CHARS,
    PROTOCOL_VERSION,
    Hello,
    ProtocolError,
)
from rwarp.common.session_params import MAX_SIDE, MIN_SIDE, SessionParams
from rwarp.server.settings import ServerSettings


def hello(token: str) -> Hello:
    return Hello(version=PROTOCOL_VERSION, token=token, scene="thesis", width=64, height=36)


def setting_bound(name: str, kind: str) -> Any:
    """The bound ``kind`` (``"ge"``, ``"le"``) of the server setting ``name``."""
    (bound,) = [
        getattr(m, kind) for m in ServerSettings.model_fields[name].metadata if hasattr(m, kind)
    ]
    return bound


def test_every_token_a_server_accepts_fits_in_a_hello() -> None:
    longest = "t" * MAX_TOKEN_CHARS
    settings = ServerSettings(token=longest)
    assert settings.token is not None
    hello(settings.token.get_secret_value())
    for refused in (longest + "t", "two\nlines"):
        with pytest.raises(ProtocolError):
            hello(refused)
        with pytest.raises(ValidationError):
            ServerSettings(token=refused)


def test_a_token_too_long_for_a_hello_is_refused_at_start_in_one_line() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "rwarp", "serve", "--port", "0", "--token", "x" * 300],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr == (
        "rwarp serve: error: --token / RWARP_TOKEN: must be at most 256 characters "
        "(HELLO's bound)\n"
    )


def test_the_largest_reference_a_server_allows_fits_in_a_frame() -> None:
    assert setting_bound("max_pixels", "le") == MAX_REFERENCE_PIXELS
    ServerSettings(max_pixels=MAX_REFERENCE_PIXELS)
    with pytest.raises(ValidationError):
        ServerSettings(max_pixels=MAX_REFERENCE_PIXELS + 1)
    # The largest display a session may ask for, with the widest guard band, in a frame:
    largest = SessionParams(scene="thesis", width=MAX_SIDE, height=MAX_SIDE, guard_band=1.0)
    assert max(largest.reference_size) <= MAX_REFERENCE_SIDE
    assert guard_band_size(MAX_SIDE, MAX_SIDE, 1.0) == (2 * MAX_SIDE, 2 * MAX_SIDE)


def test_the_smallest_session_fits_the_smallest_pixel_limit() -> None:
    smallest = SessionParams(scene="thesis", width=MIN_SIDE, height=MIN_SIDE)
    width, height = smallest.reference_size
    assert width * height == setting_bound("max_pixels", "ge")
