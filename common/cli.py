"""The ``rwarp`` command: one entry point whose subcommands live with the side they run on.

Each side module exposes ``register(subparsers)``; a subcommand sets ``handler`` to a
function taking the parsed arguments and returning an exit code. Errors caused by the
user's input (bad arguments, unreadable or invalid files) end in one line on stderr and
exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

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
    """``common.gl.create_context()``, with its ``GLError`` as a ``UserError``."""
    from common.gl import GLError, create_context

    try:
        return create_context()
    except GLError as error:
        raise UserError(str(error)) from None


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


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from client import cli as client_cli
    from common.version import package_version
    from server import cli as server_cli

    parser = argparse.ArgumentParser(
        prog="rwarp", description="Remote rendering with reflective warping."
    )
    parser.add_argument("--version", action="version", version=f"rwarp {package_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    server_cli.register(subparsers)
    client_cli.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except (UserError, ValueError, OSError) as error:
        print(f"rwarp {args.command}: error: {error}", file=sys.stderr)
        return USER_ERROR_EXIT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
