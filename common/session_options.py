"""The session parameters as command-line options: ``rwarp view`` and ``rwarp harness`` add
them from ``SessionParams``' declaration (help, choices, metavar), so an option is written
once; they are checked as the wire checks them."""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping

from rwarp.common.cli import option_error
from rwarp.common.session_params import (
    SESSION_PARAM_NAMES,
    SessionParams,
    SessionSettings,
    session_fields,
)


def add_session_arguments(
    parser: argparse.ArgumentParser,
    defaults: SessionParams,
    names: Iterable[str] = SESSION_PARAM_NAMES,
    helps: Mapping[str, str] | None = None,
) -> None:
    """Options ``--scene``, ``--width``, ... for ``names``, defaulting to ``defaults``; they are
    checked when ``session_from_args`` builds the parameters."""
    types = {"int": int, "float": float, "str": str}
    for name in names:
        spec = next(spec for spec in session_fields() if spec.name == name)
        default = getattr(defaults, name)
        help_text = (helps or {}).get(name, spec.metadata["help"])
        parser.add_argument(
            "--" + name.replace("_", "-"),
            type=types[str(spec.type)],
            default=default,
            choices=spec.metadata["choices"],
            metavar=spec.metadata["metavar"],
            help=f"{help_text} (default {default})",
        )


def session_from_args(
    args: argparse.Namespace, base: SessionParams, names: Iterable[str] = SESSION_PARAM_NAMES
) -> SessionParams:
    """``base`` changed by the session options ``names`` in ``args`` (added by
    ``add_session_arguments``); ``ValueError`` naming the option."""
    changes = {name: getattr(args, name) for name in names}
    try:
        return SessionSettings(**changes).applied_to(base)
    except ValueError as error:
        raise ValueError(option_error(error, "SessionSettings")) from None
