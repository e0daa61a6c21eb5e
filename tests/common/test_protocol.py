"""Wire messages: serialize/parse round trips, strict validation, fuzzed input."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.camera import Camera
from common.codec_format import EncodedLayers
from common.protocol import (
    MAX_CLIENT_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    CameraUpdate,
    CloseCode,
    ErrorMessage,
    Frame,
    Hello,
    Message,
    MessageType,
    Ping,
    Pong,
    ProtocolError,
    SessionSettings,
    Welcome,
    parse,
    parse_client_message,
    parse_server_message,
    serialize,
)

CAMERA = Camera(eye=np.array([1.0, 2.0, 5.0]), target=np.array([0.0, 1.0, 0.0]))


def same(a: Message, b: Message) -> bool:
    if type(a) is not type(b):
        return False
    for field in fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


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


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
scene_names = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)


def view_looking(eye: tuple[float, float, float], yaw: float, pitch: float) -> np.ndarray:
    direction = np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), -np.cos(pitch) * np.cos(yaw)])
    return Camera(np.array(eye), np.array(eye) + direction).view()


views = st.builds(
    view_looking, st.tuples(*[st.floats(-1e3, 1e3)] * 3), st.floats(-3.1, 3.1), st.floats(-1.4, 1.4)
)
hellos = st.builds(
    Hello,
    version=st.just(PROTOCOL_VERSION),
    token=st.none() | st.text(max_size=256),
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
    welcome = Welcome(
        PROTOCOL_VERSION, "s-1", "rough", 640, 360, 768, 432, "off", "lossy", 80, 0.2,
        ("rough", "thesis"),
    )  # fmt: skip
    assert parse_server_message(serialize(welcome)) == welcome


def test_other_protocol_version_is_unsupported_and_names_both() -> None:
    error = error_of({**raw(hello()), "version": PROTOCOL_VERSION + 1, "new_field": 1})
    assert error.close_code == CloseCode.UNSUPPORTED
    assert f"version {PROTOCOL_VERSION + 1}" in str(error)
    assert f"protocol version {PROTOCOL_VERSION}" in str(error)


@pytest.mark.parametrize(
    ("changes", "field", "code"),
    [
        ({"type": 99}, "type", CloseCode.PROTOCOL_ERROR),
        ({"type": "1"}, "type", CloseCode.PROTOCOL_ERROR),
        ({"surprise": 1}, "surprise", CloseCode.PROTOCOL_ERROR),
        ({"width": 15}, "Hello.width", CloseCode.INVALID_DATA),
        ({"width": 4097}, "Hello.width", CloseCode.INVALID_DATA),
        ({"width": 640.0}, "Hello.width", CloseCode.INVALID_DATA),
        ({"height": True}, "Hello.height", CloseCode.INVALID_DATA),
        ({"scene": "../../etc/passwd"}, "Hello.scene", CloseCode.INVALID_DATA),
        ({"scene": "/tmp/x.json"}, "Hello.scene", CloseCode.INVALID_DATA),
        ({"scene": ""}, "Hello.scene", CloseCode.INVALID_DATA),
        ({"codec": "h264"}, "Hello.codec", CloseCode.INVALID_DATA),
        ({"smooth_normals": "on"}, "Hello.smooth_normals", CloseCode.INVALID_DATA),
        ({"quality": 0}, "Hello.quality", CloseCode.INVALID_DATA),
        ({"guard_band": 1.5}, "Hello.guard_band", CloseCode.INVALID_DATA),
        ({"guard_band": math.nan}, "Hello.guard_band", CloseCode.INVALID_DATA),
        ({"token": 5}, "Hello.token", CloseCode.INVALID_DATA),
        ({"token": "x" * 257}, "Hello.token", CloseCode.INVALID_DATA),
        ({"version": "1"}, "Hello.version", CloseCode.INVALID_DATA),
    ],
)
def test_bad_hello_fields_are_named(changes: dict[str, Any], field: str, code: CloseCode) -> None:
    error = error_of({**raw(hello()), **changes})
    assert error.close_code == code
    assert field in str(error)


def test_missing_field_is_named() -> None:
    body = raw(hello())
    del body["scene"]
    error = error_of(body)
    assert error.close_code == CloseCode.PROTOCOL_ERROR
    assert "scene" in str(error)


def test_defaults_may_be_left_out() -> None:
    body = raw(hello())
    for name in ("smooth_normals", "codec", "quality", "guard_band"):
        del body[name]
    assert parse(msgpack.packb(body)) == Hello(PROTOCOL_VERSION, "secret", "thesis", 1280, 720)


def bad_view(change: str) -> np.ndarray:
    view = CAMERA.view()
    if change == "nan":
        view[0, 3] = np.nan
    elif change == "inf":
        view[1, 1] = np.inf
    elif change == "scaled":
        view[:3, :3] *= 2.0
    elif change == "mirrored":
        view[0, :3] *= -1.0
    elif change == "projective":
        view[3, 2] = 0.5
    elif change == "far":
        view[0, 3] = 1e9
    elif change == "huge":  # finite, but its product overflowed (a warning, not a clear error)
        view[0, 0] = 1e200
    return view


@pytest.mark.parametrize(
    "change", ["nan", "inf", "scaled", "mirrored", "projective", "far", "huge"]
)
def test_view_must_be_finite_and_rigid(change: str) -> None:
    body = raw(camera_update())
    data = bad_view(change).astype("<f8").tobytes()
    error = error_of({**body, "view": {**body["view"], "data": data}})
    assert error.close_code == CloseCode.INVALID_DATA
    assert "CameraUpdate.view" in str(error)
    with pytest.raises(ProtocolError, match=r"CameraUpdate\.view"):
        camera_update(bad_view(change))


@pytest.mark.parametrize(
    ("array", "message"),
    [
        ({"dtype": "<i8"}, "dtype"),
        ({"dtype": "object"}, "dtype"),
        ({"dtype": 8}, "dtype"),
        ({"shape": [16]}, "shape"),
        ({"shape": [4, 4, 1]}, "shape"),
        ({"shape": [True, 4]}, "shape"),
        ({"data": b"\x00" * 127}, "data"),
        ({"data": "text"}, "data"),
        ({"extra": 1}, "dtype, shape and data"),
    ],
)
def test_array_maps_are_checked(array: dict[str, Any], message: str) -> None:
    body = raw(camera_update())
    error = error_of({**body, "view": {**body["view"], **array}})
    assert "CameraUpdate.view" in str(error)
    assert message in str(error)


def test_float32_arrays_are_accepted() -> None:
    body = raw(camera_update())
    view32 = CAMERA.view().astype("<f4")
    body["view"] = {"dtype": "<f4", "shape": [4, 4], "data": view32.tobytes()}
    parsed = parse(msgpack.packb(body))
    assert isinstance(parsed, CameraUpdate)
    np.testing.assert_array_equal(parsed.view, view32.astype(np.float64))


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"fov_y_deg": 0.5}, "fov_y_deg"),
        ({"fov_y_deg": 179.5}, "fov_y_deg"),
        ({"near": 0.0}, "near"),
        ({"far": 0.01}, "far"),
        ({"seq": -1}, "seq"),
        ({"client_time_ms": math.inf}, "client_time_ms"),
    ],
)
def test_camera_ranges(changes: dict[str, Any], field: str) -> None:
    error = error_of({**raw(camera_update()), **changes})
    assert f"CameraUpdate.{field}" in str(error)


@pytest.mark.parametrize(
    ("payload", "problem"),
    [
        ({"codec": "png"}, "codec"),
        ({"width": 0}, "width"),
        ({"width": 8193}, "width"),
        ({"width": 8192, "height": 8192}, "pixels"),
        ({"layers": {"../x": b""}}, "layer names"),
        ({"layers": {"depth": "text"}}, "layer depth"),
        ({"layers": [b""]}, "layers"),
    ],
)
def test_frame_payload_structure(payload: dict[str, Any], problem: str) -> None:
    body = raw(frame())
    error = error_of({**body, "payload": {**body["payload"], **payload}})
    assert "Frame.payload" in str(error)
    assert problem in str(error)


def test_frame_eye_must_match_view() -> None:
    body = raw(frame())
    error = error_of({**body, "eye": {**body["eye"], "data": np.zeros(3).tobytes()}})
    assert "Frame.eye" in str(error)


def test_frames_may_be_large_but_client_messages_may_not() -> None:
    big = frame(layers={"depth": bytes(2 * MAX_CLIENT_MESSAGE_BYTES)})
    assert isinstance(parse_server_message(serialize(big)), Frame)
    padded = msgpack.packb({**raw(Ping(1.0)), "pad": bytes(MAX_CLIENT_MESSAGE_BYTES)})
    for parser in (parse, parse_client_message):
        with pytest.raises(ProtocolError) as info:
            parser(padded)
        assert info.value.close_code == CloseCode.MESSAGE_TOO_BIG
    with pytest.raises(ProtocolError) as info:
        parse_client_message(serialize(big))
    assert info.value.close_code == CloseCode.MESSAGE_TOO_BIG


def test_direction_of_messages_is_checked() -> None:
    with pytest.raises(ProtocolError, match="not sent by clients") as info:
        parse_client_message(serialize(frame()))
    assert info.value.close_code == CloseCode.PROTOCOL_ERROR
    with pytest.raises(ProtocolError, match="not sent by servers"):
        parse_server_message(serialize(hello()))


@pytest.mark.parametrize(
    "data", [b"", b"\xc1", b"\x91\x01", msgpack.packb([1, 2]), msgpack.packb({1: 2}), b"\x81"]
)
def test_garbage_is_a_protocol_error(data: bytes) -> None:
    with pytest.raises(ProtocolError) as info:
        parse(data)
    assert info.value.close_code == CloseCode.PROTOCOL_ERROR


def test_text_messages_are_unsupported() -> None:
    with pytest.raises(ProtocolError) as info:
        parse('{"type": 1}')  # type: ignore[arg-type]
    assert info.value.close_code == CloseCode.UNSUPPORTED


def test_message_type_numbers_are_fixed() -> None:
    assert [m.TYPE for m in (Hello, Welcome, CameraUpdate, SessionSettings, Frame)] == [
        1,
        2,
        3,
        4,
        5,
    ]
    assert [m.TYPE for m in (ErrorMessage, Ping, Pong)] == [MessageType.ERROR, 7, 8]
    assert raw(Ping(2.0)) == {"type": 7, "client_time_ms": 2.0}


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


VALID = [serialize(m) for m in (hello(), camera_update(), frame(), Ping(1.0), SessionSettings())]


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


def test_constructing_a_bad_message_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError, match=r"Hello\.width must be in 16\.\.4096"):
        hello(width=10)
    with pytest.raises(ProtocolError, match=r"ErrorMessage\.code"):
        ErrorMessage(200, "nope")
    with pytest.raises(ProtocolError, match=r"Welcome\.scenes"):
        Welcome(1, "s", "a", 16, 16, 16, 16, "off", "lossy", 1, 0.0, ("ok", "not/ok"))


def test_arrays_are_read_only_copies() -> None:
    view = CAMERA.view()
    message = camera_update(view)
    view[0, 3] = 99.0
    assert message.view[0, 3] != 99.0
    with pytest.raises(ValueError, match="read-only"):
        message.view[0, 0] = 1.0
