"""Wire messages, property-based: random messages round-trip exactly, and whatever bytes
arrive, parsing raises nothing but ProtocolError."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rwarp.common.camera import Camera
from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    CameraUpdate,
    CloseCode,
    ErrorMessage,
    Frame,
    Hello,
    Message,
    Ping,
    Pong,
    ProtocolError,
    SessionSettings,
    parse,
    parse_client_message,
    parse_server_message,
    serialize,
)
from tests.common.protocol_cases import VALID, WELCOME, frame


def same(a: Message, b: Message) -> bool:
    if type(a) is not type(b):
        return False
    for spec in fields(a):
        x, y = getattr(a, spec.name), getattr(b, spec.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
scene_names = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)


def view_looking(eye: tuple[float, float, float], yaw: float, pitch: float) -> np.ndarray:
    direction = np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), -np.cos(pitch) * np.cos(yaw)])
    return Camera.look_at(np.array(eye), np.array(eye) + direction).view()


views = st.builds(
    view_looking, st.tuples(*[st.floats(-1e3, 1e3)] * 3), st.floats(-3.1, 3.1), st.floats(-1.4, 1.4)
)
hellos = st.builds(
    Hello,
    version=st.just(PROTOCOL_VERSION),
    # printable, as tokens must be: no control, format or separator characters but the space
    token=st.none()
    | st.text(st.characters(exclude_categories=("C", "Z")) | st.just(" "), max_size=256),
    scene=scene_names,
    width=st.integers(16, 4096),
    height=st.integers(16, 4096),
    smooth_normals=st.sampled_from(["off", "thesis", "aware"]),
    codec=st.sampled_from(["lossless", "lossy"]),
    quality=st.integers(1, 100),
    guard_band=st.floats(0.0, 1.0),
)
settings_messages = st.builds(
    SessionSettings,
    scene=st.none() | scene_names,
    width=st.none() | st.integers(16, 4096),
    quality=st.none() | st.integers(1, 100),
    guard_band=st.none() | st.floats(0.0, 1.0),
)
simple_messages = st.one_of(
    hellos,
    settings_messages,
    st.builds(ErrorMessage, st.integers(1000, 4999), st.text(max_size=1024)),
    st.builds(Ping, finite),
    st.builds(Pong, finite, finite),
)


@settings(max_examples=60, deadline=None)
@given(simple_messages)
def test_simple_messages_round_trip(message: Message) -> None:
    assert parse(serialize(message)) == message


@settings(max_examples=30, deadline=None)
@given(views, st.integers(0, 2**63 - 1), finite, st.floats(1.0, 179.0))
def test_camera_update_round_trips_exactly(view: Any, seq: int, time: float, fov: float) -> None:
    message = CameraUpdate(seq, time, view, fov, 0.1, 100.0)
    parsed = parse_client_message(serialize(message))
    assert same(parsed, message)


@settings(max_examples=20, deadline=None)
@given(st.dictionaries(st.from_regex(r"[a-z][a-z0-9_]{0,31}", fullmatch=True), st.binary()))
def test_frame_round_trips_exactly(layers: dict[str, bytes]) -> None:
    message = frame(layers=layers)
    parsed = parse_server_message(serialize(message))
    assert isinstance(parsed, Frame)
    assert same(parsed, message)
    assert parsed.payload.nbytes() == {name: len(blob) for name, blob in layers.items()}


def test_welcome_round_trips() -> None:
    assert parse_server_message(serialize(WELCOME)) == WELCOME


def only_protocol_errors(data: bytes) -> None:
    try:
        parse(data)
    except ProtocolError as error:
        assert "\n" not in str(error)
        assert isinstance(error.close_code, CloseCode)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_bytes_raise_only_protocol_errors(data: bytes) -> None:
    only_protocol_errors(data)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(VALID), st.data())
def test_mutated_messages_raise_only_protocol_errors(data: bytes, draw: st.DataObject) -> None:
    mutated = bytearray(data)
    for _ in range(draw.draw(st.integers(1, 4))):
        index = draw.draw(st.integers(0, len(mutated) - 1))
        mutated[index] = draw.draw(st.integers(0, 255))
    cut = draw.draw(st.integers(0, len(mutated)))
    only_protocol_errors(bytes(mutated[:cut]))


wire_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text()
    | st.binary(),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 9),
    st.dictionaries(
        st.sampled_from(["version", "scene", "width", "view", "payload", "seq", "scenes", "x"]),
        wire_values,
    ),
)
def test_structured_fuzz_raises_only_protocol_errors(tag: int, body: dict[str, Any]) -> None:
    only_protocol_errors(msgpack.packb({"type": tag, **body}))
