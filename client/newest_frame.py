"""The newest decoded frame, and the newest camera it is known to be exact for.

The server answers a camera that stood still with ``Unchanged`` (naming the frame that already
shows it) instead of a new frame; that answer can arrive while its frame is still being
decoded, so it is kept until a newer frame replaces the one it names. Not thread-safe on its
own: ``rwarp.client.receiver`` calls it under its lock.
"""

from __future__ import annotations

from rwarp.client.decoding import ReceivedFrame
from rwarp.common.protocol import Unchanged


class NewestFrame:
    def __init__(self) -> None:
        self.frame: ReceivedFrame | None = None
        self._unchanged: Unchanged | None = None

    def decoded(self, frame: ReceivedFrame) -> None:
        self.frame = frame
        unchanged = self._unchanged
        if unchanged is not None and unchanged.frame_number < frame.header.frame_number:
            self._unchanged = None

    def answered(self, unchanged: Unchanged) -> None:
        self._unchanged = unchanged

    def new_session(self) -> None:
        """Frame numbers start again: an old answer names nothing (the frame stays shown)."""
        self._unchanged = None

    def unchanged(self) -> Unchanged | None:
        """The newest ``Unchanged`` answer if it names the newest decoded frame."""
        unchanged, frame = self._unchanged, self.frame
        if unchanged is None or frame is None:
            return None
        return unchanged if unchanged.frame_number == frame.header.frame_number else None

    def camera_time_ms(self, frame: ReceivedFrame) -> float:
        """The client time of the newest camera ``frame`` is exact for: its own camera's, or a
        later one that the server answered with ``Unchanged`` (the camera stood still)."""
        unchanged = self._unchanged
        if unchanged is not None and unchanged.frame_number == frame.header.frame_number:
            return max(frame.header.client_time_ms, unchanged.client_time_ms)
        return frame.header.client_time_ms

    def answers(self, seq: int) -> bool:
        unchanged = self.unchanged()
        return unchanged is not None and unchanged.seq == seq
