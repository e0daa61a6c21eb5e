"""The newest value only: what every stage of the frame path keeps of what it has not handed
on yet (the client's unsent camera, a session's unparsed camera and unsent frame, the render
process's unwritten request and the render thread's pending one). A new value replaces an
untaken one, so no stage ever builds a queue behind a slower one.

``Latest`` does no locking: each place that uses one already holds the lock (or runs on the
event loop) that guards the rest of its state.
"""

from __future__ import annotations

from typing import Generic, TypeVar

T = TypeVar("T")


class Latest(Generic[T]):
    """A slot holding at most one value; ``superseded`` counts values replaced untaken."""

    __slots__ = ("_value", "superseded")

    def __init__(self) -> None:
        self._value: T | None = None
        self.superseded = 0

    def put(self, value: T) -> bool:
        """Hold ``value``; True when it replaced one that was never taken."""
        replaced = self._value is not None
        self.superseded += replaced
        self._value = value
        return replaced

    def take(self) -> T | None:
        """The value, emptying the slot; None when empty."""
        value, self._value = self._value, None
        return value

    def peek(self) -> T | None:
        return self._value

    def __bool__(self) -> bool:
        return self._value is not None
