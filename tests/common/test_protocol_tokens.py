"""A Hello's token never shows in what a refusal says: its close reason, repr or traceback."""

from __future__ import annotations

import traceback

import msgpack
import pytest

from rwarp.common.protocol import MAX_TOKEN_CHARS, parse_client_message
from rwarp.common.protocol_checks import CloseCode, ProtocolError
from tests.common.protocol_cases import error_of, hello, raw

SECRET = "Tk-7f3a9c-SECRET-9b2e"
BAD_TOKENS = {  # id: (token, the secret text it holds)
    "bytes": (SECRET.encode(), SECRET),
    "too long": (SECRET * 20, SECRET),
    "int": (7314159265358979, "7314159265358979"),
    "float": (7314159265.358979, "7314159265"),
    "list": ([SECRET], SECRET),
    "nested map": ({"token": {"value": SECRET}}, SECRET),
    "map key": ({SECRET: 1}, SECRET),
    "newline": (SECRET + "\n", SECRET),
    "escape sequence": ("\x1b[2J" + SECRET, SECRET),
    "nul": (SECRET + "\x00", SECRET),
}


def shows_secret(error: ProtocolError, secret: str) -> bool:
    """Whether the error, as a close reason, repr or logged traceback, shows ``secret`` in any
    form: itself, its repr, its bytes' repr or hex, a piece of it, an int's hex."""
    data = secret.encode()
    forms = [secret, repr(secret), repr(data), data.hex(), secret[4:14]]
    if secret.isdigit():
        forms.append(f"{int(secret):x}")
    logged = "".join(traceback.format_exception(error))
    return any(form in text for form in forms for text in (str(error), repr(error), logged))


@pytest.mark.parametrize(("token", "secret"), BAD_TOKENS.values(), ids=BAD_TOKENS.keys())
def test_a_bad_token_is_refused_without_showing_it(token: object, secret: str) -> None:
    errors = [error_of({**raw(hello()), "token": token})]
    with pytest.raises(ProtocolError) as info:
        hello(token=token)
    for error in [*errors, info.value]:
        assert error.close_code == CloseCode.INVALID_DATA
        assert f"Hello.token must be a string of at most {MAX_TOKEN_CHARS}" in str(error)
        assert not shows_secret(error, secret)


def test_tokens_are_not_shown_when_undecodable_or_valid() -> None:
    placeholder = "#" * (len(SECRET) + 1)
    data = msgpack.packb(raw(hello(token=placeholder)))
    data = data.replace(placeholder.encode(), b"\xff" + SECRET.encode())  # invalid UTF-8
    with pytest.raises(ProtocolError) as info:
        parse_client_message(data)
    assert info.value.close_code == CloseCode.PROTOCOL_ERROR
    assert not shows_secret(info.value, SECRET)
    assert SECRET not in repr(hello(token=SECRET))  # a logged Hello does not show it either
