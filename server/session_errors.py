"""How a session ends or refuses a change: the exceptions that carry a close code."""

from __future__ import annotations

from rwarp.common.protocol import CloseCode


class SessionEndError(Exception):
    """Ends the session with this close code; the reason is also sent as an ``ErrorMessage``."""

    def __init__(self, code: CloseCode, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class ClientGoneError(Exception):
    """The client closed the connection or it broke."""


class SettingsError(Exception):
    """Settings the server cannot run; ``code`` is the close code / error code to answer with."""

    def __init__(self, code: CloseCode, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
