"""The ``rwarp`` command: one entry point whose subcommands live with the part they run.

Each part's command module exposes ``register(subparsers)``; a subcommand sets ``handler``
to a function taking the parsed arguments and returning an exit code. Errors caused by the
user's input end in one line on stderr and exit status 2 (``rwarp.common.cli``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rwarp.common.cli import USER_ERROR_EXIT, UserError, one_line_errors
from rwarp.common.version import package_version


def build_parser() -> argparse.ArgumentParser:
    from rwarp import warp_command
    from rwarp.client.view_command import register as register_view
    from rwarp.harness.command import register as register_harness
    from rwarp.server import cli as server_cli

    parser = argparse.ArgumentParser(
        prog="rwarp", description="Remote rendering with reflective warping."
    )
    parser.add_argument("--version", action="version", version=f"rwarp {package_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    server_cli.register(subparsers)
    warp_command.register(subparsers)
    one_line_errors(register_view(subparsers))
    register_harness(subparsers)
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
