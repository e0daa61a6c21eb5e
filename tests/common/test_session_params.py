"""The session parameters are declared once (common/session_params.py): the messages, the
command lines and the tools' defaults all follow that one declaration."""

from __future__ import annotations

import argparse
from dataclasses import MISSING, fields

import pytest

from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    Hello,
    ProtocolError,
    SessionSettings,
    parse,
    serialize,
)
from rwarp.common.session_options import add_session_arguments, session_from_args
from rwarp.common.session_params import SESSION_PARAM_NAMES, SessionParams
from tests.common.protocol_cases import WELCOME

BAD_VALUES = {
    "scene": "../etc",
    "width": 10,
    "height": 5000,
    "smooth_normals": "blurry",
    "codec": "png",
    "quality": 0,
    "guard_band": 1.5,
    "guard_budget": 17.0,
    "density": 0.1,
    "target_fps": 0.5,
    "max_mbps": -1.0,
}


def test_the_declaration_names_eleven_parameters() -> None:
    assert SESSION_PARAM_NAMES == (
        "scene",
        "width",
        "height",
        "smooth_normals",
        "codec",
        "quality",
        "guard_band",
        "guard_budget",
        "density",
        "target_fps",
        "max_mbps",
    )
    assert set(BAD_VALUES) == set(SESSION_PARAM_NAMES)


def test_messages_carry_every_parameter_with_its_check() -> None:
    hello = Hello(version=PROTOCOL_VERSION, token=None, scene="thesis", width=64, height=32)
    for name in SESSION_PARAM_NAMES:
        for message in (hello, WELCOME):
            with pytest.raises(ProtocolError, match=rf"{type(message).__name__}\.{name} must"):
                type(message)(**{**vars(message), name: BAD_VALUES[name]})
        with pytest.raises(ProtocolError, match=rf"SessionSettings\.{name} must"):
            SessionSettings(**{name: BAD_VALUES[name]})


def test_session_settings_is_every_parameter_optional() -> None:
    specs = fields(SessionSettings)
    assert tuple(spec.name for spec in specs) == SESSION_PARAM_NAMES
    assert all(spec.default is None for spec in specs)
    settings = SessionSettings(width=100, codec="lossy")
    assert settings.changes() == {"width": 100, "codec": "lossy"}
    assert parse(serialize(settings)) == settings
    assert SessionSettings().changes() == {}


def test_wire_defaults_apply_to_a_hello_but_every_welcome_field_is_required() -> None:
    required = {spec.name for spec in fields(Hello) if spec.default is MISSING}
    assert required == {"version", "token", "scene", "width", "height"}
    hello = Hello(version=PROTOCOL_VERSION, token=None, scene="thesis", width=64, height=32)
    assert (hello.smooth_normals, hello.codec, hello.quality, hello.guard_band) == (
        "off",
        "lossless",
        90,
        0.0,
    )
    import msgpack

    body = msgpack.unpackb(serialize(WELCOME))
    del body["quality"]
    with pytest.raises(ProtocolError, match="Welcome lacks field"):
        parse(msgpack.packb(body))


def test_settings_applied_keep_what_they_do_not_name() -> None:
    base = SessionParams.tool_defaults()
    assert (base.scene, base.width, base.height, base.guard_band) == ("thesis", 960, 540, 0.2)
    changed = SessionSettings(width=320, codec=None).applied_to(base)
    assert (changed.width, changed.height, changed.codec) == (320, 540, "auto")
    assert changed.reference_size == (384, 648)  # 32 and 54 pixels of band on each side


def test_command_line_options_follow_the_declaration() -> None:
    parser = argparse.ArgumentParser()
    add_session_arguments(parser, SessionParams.tool_defaults(width=320))
    args = parser.parse_args(["--guard-band", "0.5", "--smooth-normals", "aware"])
    session = session_from_args(args, SessionParams.tool_defaults())
    assert (session.width, session.guard_band, session.smooth_normals) == (320, 0.5, "aware")
    with pytest.raises(SystemExit):  # argparse refuses what is not a choice
        parser.parse_args(["--codec", "png"])
    with pytest.raises(ValueError, match=r"^--width must be in 16\.\.4096, got 5$"):
        session_from_args(parser.parse_args(["--width", "5"]), SessionParams.tool_defaults())
    partial = argparse.ArgumentParser()
    add_session_arguments(partial, SessionParams.tool_defaults(), ("width", "codec"))
    options = {action.dest for action in partial._actions}
    assert options == {"help", "width", "codec"}
