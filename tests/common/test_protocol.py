"""Wire messages: strict validation, error texts and codes (property tests and fuzzing are
in test_protocol_properties, tokens kept out of errors in test_protocol_tokens)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import msgpack
import numpy as np
import pytest

from rwarp.common.camera import Camera, eye_from_view
from rwarp.common.control_messages import ErrorMessage, FrameAck, Ping, Pong, Unchanged
from rwarp.common.protocol import (
    MAX_CAMERA_DISTANCE,
    MAX_CLIENT_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    CameraUpdate,
    Frame,
    Hello,
    Message,
    Welcome,
    parse,
    parse_client_message,
    parse_server_message,
    serialize,
)
from rwarp.common.protocol_checks import CloseCode, MessageType, ProtocolError
from rwarp.common.session_params import SessionSettings
from tests.common.protocol_cases import (
    CAMERA,
    WELCOME,
    camera_update,
    error_of,
    frame,
    frame_rendered_for,
    hello,
    raw,
)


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
    assert parse(msgpack.packb(body)) == Hello(
        version=PROTOCOL_VERSION, token="secret", scene="thesis", width=1280, height=720
    )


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
        ({"shape": [4.0, 4.0]}, "shape"),  # == [4, 4] in Python, but not integers
        ({"shape": [4, 4.0]}, "shape"),
        ({"shape": "44"}, "shape"),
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


@pytest.mark.parametrize("name", ["view", "proj"])
def test_shape_entries_must_be_integers(name: str) -> None:
    body = raw(frame())
    float_shape = [float(side) for side in body[name]["shape"]]
    error = error_of({**body, name: {**body[name], "shape": float_shape}})
    assert error.close_code == CloseCode.INVALID_DATA
    assert f"Frame.{name}.shape must be a list of integers" in str(error)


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
        ({"predict_ms": -1.0}, "predict_ms"),
        ({"lead_ms": -1.0}, "lead_ms"),
        ({"lead_ms": 10_001.0}, "lead_ms"),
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


def test_a_frames_eye_is_read_off_its_view_and_not_sent() -> None:
    body = raw(frame())
    assert "eye" not in body  # protocol 3: the pose travels once, as the view matrix
    np.testing.assert_allclose(frame().eye, CAMERA.eye, atol=1e-12)
    eye = {"dtype": "<f8", "shape": [3], "data": np.zeros(3).tobytes()}
    error = error_of({**body, "eye": eye})
    assert error.close_code == CloseCode.PROTOCOL_ERROR
    assert "Frame has unknown field(s) 'eye'" in str(error)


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


WRONG_WAY = [
    *[(m, parse_client_message, "clients") for m in (WELCOME, frame(), Pong(1.0, 2.0))],
    (ErrorMessage(1007, "bad"), parse_client_message, "clients"),
    (Unchanged(3, 7, 1.5), parse_client_message, "clients"),
    *[(m, parse_server_message, "servers") for m in (hello(), camera_update(), Ping(1.0))],
    (FrameAck(3, True, 2.0, 1.0), parse_server_message, "servers"),
    (SessionSettings(width=640), parse_server_message, "servers"),
]


@pytest.mark.parametrize(
    ("message", "parser", "sender"), WRONG_WAY, ids=[type(m).__name__ for m, _, _ in WRONG_WAY]
)
def test_a_message_sent_the_wrong_way_is_refused_before_its_fields(
    message: Message, parser: Any, sender: str
) -> None:
    body = raw(message)
    first = next(name for name in body if name != "type")
    bad_field = msgpack.packb({**body, first: [1.5]})  # a value wrong for every field
    for data in (serialize(message), bad_field, msgpack.packb({"type": body["type"]})):
        with pytest.raises(ProtocolError, match=f"not sent by {sender}") as info:
            parser(data)
        assert info.value.close_code == CloseCode.PROTOCOL_ERROR
        assert info.value.message_type == message.TYPE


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
    classes = (Hello, Welcome, CameraUpdate, SessionSettings, Frame, ErrorMessage, Ping, Pong)
    assert [m.TYPE for m in classes] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert raw(Ping(2.0)) == {"type": 7, "client_time_ms": 2.0}
    assert (FrameAck.TYPE, Unchanged.TYPE) == (9, 10)
    assert raw(FrameAck(4, False, 12.5, None)) == {
        "type": 9,
        "frame_number": 4,
        "decoded": False,
        "hold_ms": 12.5,
        "rtt_ms": None,
    }
    assert raw(Unchanged(4, 9, 3.0)) == {
        "type": 10,
        "frame_number": 4,
        "seq": 9,
        "client_time_ms": 3.0,
    }


def test_constructing_a_bad_message_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError, match=r"Hello\.width must be in 16\.\.4096"):
        hello(width=10)
    with pytest.raises(ProtocolError, match=r"ErrorMessage\.code"):
        ErrorMessage(200, "nope")
    with pytest.raises(ProtocolError, match=r"Welcome\.scenes"):
        replace(WELCOME, scenes=("ok", "not/ok"))


def test_arrays_are_read_only_copies() -> None:
    view = CAMERA.view()
    message = camera_update(view)
    view[0, 3] = 99.0
    assert message.view[0, 3] != 99.0
    with pytest.raises(ValueError, match="read-only"):
        message.view[0, 0] = 1.0


def test_protocol_errors_name_the_message_type() -> None:
    with pytest.raises(ProtocolError) as info:
        parse_client_message(msgpack.packb({**raw(SessionSettings()), "width": "x"}))
    assert info.value.close_code == CloseCode.INVALID_DATA
    assert info.value.message_type == MessageType.SETTINGS  # the server answers, goes on
    with pytest.raises(ProtocolError) as info:
        SessionSettings(quality=0)
    assert info.value.message_type == MessageType.SETTINGS
    for body, message_type in [
        ({**raw(hello()), "width": 5}, MessageType.HELLO),
        ({**raw(hello()), "version": PROTOCOL_VERSION + 1}, MessageType.HELLO),
        ({**raw(frame()), "extra": 1}, MessageType.FRAME),
        ({"type": int(MessageType.PING)}, MessageType.PING),
        ({"type": 99}, None),
        ([1, 2], None),
    ]:
        assert error_of(body).message_type == message_type
    with pytest.raises(ProtocolError) as info:
        parse(bytes(range(7, 250, 3)))
    assert info.value.message_type is None


def test_a_far_camera_is_refused_naming_the_limit() -> None:
    view = np.eye(4)
    view[:3, 3] = (1e6, -1e6, 1e6)  # the outside tester's camera
    body = raw(camera_update())
    error = error_of({**body, "view": {**body["view"], "data": view.tobytes()}})
    assert error.close_code == CloseCode.INVALID_DATA
    assert str(error) == (
        "CameraUpdate.view must place the camera within 100000 of the world origin, "
        "got 1732050.8075688772"
    )
    past = Camera.look_at(np.array([1.001 * MAX_CAMERA_DISTANCE, 0.0, 0.0]), np.zeros(3)).view()
    with pytest.raises(ProtocolError, match=r"CameraUpdate\.view must place the camera"):
        camera_update(past)
    with pytest.raises(ProtocolError, match=r"Frame\.view must place the camera"):
        replace(frame(), view=past)


def test_a_camera_at_the_limit_gives_a_frame_that_parses() -> None:
    rng = np.random.default_rng(5)
    for index in range(24):
        eye, forward = rng.normal(size=3), rng.normal(size=3)
        view = Camera.look_at(eye, eye + forward).view()
        if index % 2:  # rigid only within the tolerance a client is allowed
            view[:3, :3] += rng.uniform(-5e-5, 5e-5, (3, 3))
        # as far as accepted: 1e-12 under the limit, float64 rounding of the view's product
        view[:3, 3] *= MAX_CAMERA_DISTANCE * (1 - 1e-12) / np.linalg.norm(eye_from_view(view))
        update = parse_client_message(serialize(camera_update(view)))
        assert isinstance(update, CameraUpdate)
        for rounding in (np.float64, np.float32):
            frame = frame_rendered_for(update, rounding)
            assert isinstance(parse_server_message(serialize(frame)), Frame)
