"""The JSON files the commands write for people to read (``render.json``, ``stats.json``,
``log.json``, ``summary.json``, ...): numbers as a person would write them.

A float computed on the way (a field of view read back from a matrix, a timing, a coordinate
that should be 0) keeps 6 decimals from 1 up and 10 significant digits below 1, and one
within 1e-12 of 0 is 0: ``60`` rather than ``59.99999999999999``, ``0`` rather than
``-1.1102230246251565e-16``, ``6.426735`` rather than ``6.426734999990913``. That keeps every
measurement these files hold at the precision it was taken (a millisecond timing to the
nanosecond, a clock's epoch milliseconds whole, a share of pixels to 10 digits).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

DECIMALS = 6  # from 1 up
DIGITS = 10  # below 1
ZERO = 1e-12


def tidy(value: Any) -> Any:
    """``value`` with every float in it (in dicts, lists and tuples) tidied as above."""
    if isinstance(value, float):
        if not math.isfinite(value):
            return value
        if abs(value) < ZERO:
            return 0.0
        if abs(value) >= 1.0:
            return round(value, DECIMALS) + 0.0
        return float(f"{value:.{DIGITS}g}")
    if isinstance(value, dict):
        return {key: tidy(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [tidy(item) for item in value]
    return value


def write_json(path: Path, value: Any, indent: int = 1) -> None:
    """``value`` tidied, as JSON with a final newline."""
    path.write_text(json.dumps(tidy(value), indent=indent) + "\n")
