"""Progress of long work on stderr (never stdout, which stays free for results): what
``rwarp harness``, ``rwarp view --headless`` and ``rwarp render`` show while they work."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Iterator, Sized
from typing import TypeVar

T = TypeVar("T")


def progress(
    iterable: Iterable[T], total: int | None = None, label: str = "", *, force: bool = False
) -> Iterator[T]:
    """Yield from ``iterable``, reporting progress on stderr (never stdout).

    A tqdm bar when tqdm is installed and stderr is a terminal (or ``force``), else a plain
    line about every 10 % (with no known total: at 1, 2, 5, 10, 20, 50, ... items) and at the end.
    """
    if total is None and isinstance(iterable, Sized):
        total = len(iterable)
    stream = sys.stderr
    if force or getattr(stream, "isatty", lambda: False)():
        try:
            from tqdm import tqdm
        except ImportError:
            pass
        else:
            bar = tqdm(iterable, total=total, desc=label or None, file=stream)
            try:
                yield from bar
            finally:
                bar.close()
            return
    name = f"{label}: " if label else ""
    start, count = time.monotonic(), 0
    next_at = math.ceil(total / 10) if total else 1
    for item in iterable:
        yield item
        count += 1
        if count >= next_at and (total is None or count < total):
            shown = f"{count}/{total} ({100 * count // total}%)" if total else f"{count}"
            print(f"{name}{shown} {time.monotonic() - start:.1f} s", file=stream, flush=True)
            if total:
                next_at = math.ceil(((count * 10 // total) + 1) * total / 10)
            else:
                next_at = next(n for n in _steps125() if n > count)
    print(f"{name}done, {count} in {time.monotonic() - start:.1f} s", file=stream, flush=True)


def _steps125() -> Iterator[int]:
    scale = 1
    while True:
        yield from (scale, 2 * scale, 5 * scale)
        scale *= 10


def stage(label: str, text: str) -> None:
    """One line of progress: ``label: text``, on stderr."""
    print(f"{label}: {text}", file=sys.stderr, flush=True)
