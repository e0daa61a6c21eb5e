"""Protocol 4's flow-control messages and frame fields: ``FrameAck`` (client -> server),
``Unchanged`` (server -> client), ``Frame.base_frame``/``quality``/``link_mbps``: round trips,
defaults, and out-of-range values refused with INVALID_DATA naming the field."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import msgpack
import pytest

from rwarp.common.protocol import (
    CloseCode,
    Frame,
    FrameAck,
    Unchanged,
    parse,
    parse_client_message,
    parse_server_message,
    serialize,
)
from tests.common.protocol_cases import error_of, frame, raw


def test_feedback_round_trips_and_may_leave_its_defaults_out() -> None:
    ack = FrameAck(7, True, 3.25, 1.5)
    assert parse_client_message(serialize(ack)) == ack
    assert parse(msgpack.packb({"type": 9, "frame_number": 7, "decoded": True})) == FrameAck(
        7, True, 0.0, None
    )
    assert parse_server_message(serialize(Unchanged(7, 12, 99.0))) == Unchanged(7, 12, 99.0)
    temporal = parse_server_message(
        serialize(replace(frame(), base_frame=6, quality=70, link_mbps=4.5))
    )
    assert isinstance(temporal, Frame)
    assert (temporal.base_frame, temporal.quality, temporal.link_mbps) == (6, 70, 4.5)
    plain = parse_server_message(serialize(frame()))
    assert isinstance(plain, Frame)
    assert (plain.base_frame, plain.quality, plain.link_mbps) == (None, 100, None)  # defaults


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"frame_number": -1}, "FrameAck.frame_number"),
        ({"frame_number": 1.0}, "FrameAck.frame_number"),
        ({"decoded": 1}, "FrameAck.decoded"),
        ({"hold_ms": -0.5}, "FrameAck.hold_ms"),
        ({"hold_ms": 60_001.0}, "FrameAck.hold_ms"),
        ({"hold_ms": math.nan}, "FrameAck.hold_ms"),
        ({"rtt_ms": -1.0}, "FrameAck.rtt_ms"),
        ({"rtt_ms": math.inf}, "FrameAck.rtt_ms"),
    ],
)
def test_out_of_range_feedback_is_invalid_data_naming_the_field(
    fields: dict[str, Any], named: str
) -> None:
    body = {"type": 9, "frame_number": 3, "decoded": True, **fields}
    error = error_of(body)
    assert named in str(error) and error.close_code == CloseCode.INVALID_DATA


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"base_frame": 7}, "Frame.base_frame must be an earlier frame"),  # frame_number is 7
        ({"base_frame": 8}, "Frame.base_frame must be an earlier frame"),
        ({"base_frame": -1}, "Frame.base_frame"),
        ({"quality": 0}, "Frame.quality"),
        ({"link_mbps": -1.0}, "Frame.link_mbps"),
    ],
)
def test_a_frames_temporal_and_link_fields_are_checked(changes: dict[str, Any], named: str) -> None:
    error = error_of({**raw(frame()), **changes})
    assert named in str(error) and error.close_code == CloseCode.INVALID_DATA
