"""The installed version of rwarp, for ``rwarp --version``, ``/health`` and file headers."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    try:
        return version("rwarp")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"
