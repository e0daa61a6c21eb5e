"""What the subcommands of ``rwarp`` (``rwarp.cli``) share: argument types and user errors.

Errors caused by the user's input (bad arguments, unreadable or invalid files) end in one
line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

if TYPE_CHECKING:
    import moderngl

# The entry point imports this module first: commands report their wall time from here.
PROCESS_STARTED = time.perf_counter()
USER_ERROR_EXIT = 2


class UserError(ValueError):
    """A problem with the user's input, reported as one line without a traceback."""


def make_out_dir(folder: Path, shown: Path | None = None) -> None:
    """Create ``folder`` (and its parents), or raise a ``UserError`` naming ``--out shown``
    (default ``folder``)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        name = folder if shown is None else shown
        raise UserError(f"--out {name}: cannot create directory ({error.strerror})") from None


def user_gl_context() -> moderngl.Context:
    """``rwarp.common.gl.create_context()``, with its ``GLError`` as a ``UserError``."""
    from rwarp.common.gl import GLError, create_context

    try:
        return create_context()
    except GLError as error:
        raise UserError(str(error)) from None


def option_error(error: Exception, owner: str) -> str:
    """``error``'s text with ``Owner.field`` written as the option ``--field`` that set it."""
    return re.sub(rf"{owner}\.(\w+)", lambda m: "--" + m[1].replace("_", "-"), str(error))


def parse_vec3(text: str) -> tuple[float, float, float]:
    """``"1,2.5,-3"`` -> (1.0, 2.5, -3.0); an argparse ``type``."""
    parts = text.split(",")
    try:
        values = tuple(float(part) for part in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z numbers, got {text!r}") from None
    if len(values) != 3 or not all(abs(v) < float("inf") for v in values):
        raise argparse.ArgumentTypeError(f"expected 3 finite numbers x,y,z, got {text!r}")
    return values[0], values[1], values[2]


def check_sides(sides: dict[str, int | None], low: int, high: int) -> None:
    """``UserError`` for the first option of ``sides`` (``{"--width": 64, ...}``; None: not
    given) outside ``low..high``, in the words every command uses for an image side (the
    session's, ``rwarp view`` and ``rwarp harness``, say it so too)."""
    for option, value in sides.items():
        if value is not None and not low <= value <= high:
            raise UserError(f"{option} must be in {low}..{high}, got {value}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {value}")
    return value


def one_line_errors(parser: argparse.ArgumentParser) -> None:
    """Report argument errors of ``parser`` in one line (no usage block), exit status 2."""

    def error(message: str) -> NoReturn:
        parser.exit(USER_ERROR_EXIT, f"{parser.prog}: error: {message}\n")

    parser.error = error  # type: ignore[method-assign]
