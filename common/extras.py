"""Optional parts of rwarp and the packages they need (``pip install 'rwarp[NAME]'``).

The core install is the server and the headless client. A command that needs an extra
checks for it first and fails with one line naming the extra, not an ImportError deep in a
module.
"""

from __future__ import annotations

import importlib.util

EXTRAS = {
    "viewer": ("glfw",),
    "harness": ("matplotlib", "scipy", "tqdm"),
    "flip": ("flip_evaluator",),  # part of the harness extra; --no-flip does without it
    "exr": ("OpenEXR",),
}
INSTALL_NAME = {"flip": "harness"}


class MissingExtraError(ImportError):
    """A module of an extra that is not installed; the message says what to install."""


def require(extra: str, purpose: str) -> None:
    """Raise ``MissingExtraError`` unless every module of ``extra`` can be imported."""
    missing = [name for name in EXTRAS[extra] if not _importable(name)]
    if missing:
        name = INSTALL_NAME.get(extra, extra)
        raise MissingExtraError(
            f"{purpose} needs {', '.join(missing)}: pip install 'rwarp[{name}]'"
        )


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a broken install counts as missing
        return False
