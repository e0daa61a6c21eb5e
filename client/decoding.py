"""Received frames decoded in a worker thread, in the order they came (``rwarp.client.receiver``
feeds it and acknowledges each frame once it is decoded).

Every frame is decoded: the server sends no more than its window of unacknowledged frames, so
the queue stays short, and a temporal frame needs the one before it. Decoding
(``rwarp.common.frame_codec``: zstd and numpy, which let go of the interpreter lock) writes the
planes straight into the layout of the warp's textures (``rwarp.client.warp_upload``), so the event
loop and the render thread are not held up by it.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import time
from dataclasses import dataclass

from rwarp.client.stats import now_ms
from rwarp.client.warp_upload import UploadArrays, decode_received
from rwarp.common.control_messages import MAX_FEEDBACK_MS
from rwarp.common.frame_codec import FrameDecoder
from rwarp.common.packed_frame import PackedFrame
from rwarp.common.protocol import Frame, FrameAck


@dataclass(frozen=True)
class ReceivedFrame:
    """One decoded frame: the server's header (camera, seq, stage times), its planes (with
    the header's camera) and the same words interleaved for the warp's textures."""

    header: Frame
    frame: PackedFrame
    arrays: UploadArrays
    number: int  # counts decoded frames on this client, from 1
    received_ms: float
    decode_ms: float
    nbytes: int


class DamagedFrameError(ValueError):
    """A received frame that is not decoded (its payload is damaged, or it is coded against a
    frame this client does not hold); the session goes on without it."""

    def __init__(self, message: str, frame_number: int, received_ms: float) -> None:
        super().__init__(message)
        self.frame_number = frame_number
        self.received_ms = received_ms


class InOrderDecoder:
    """A queue and one worker thread; ``offer`` and ``next`` run on one event loop."""

    def __init__(self) -> None:
        self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="decode")
        self._decoder = FrameDecoder()
        self._pending: collections.deque[tuple[Frame, int, float]] = collections.deque()
        self._ready = asyncio.Event()
        self._decoded = 0

    def offer(self, frame: Frame, nbytes: int, received_ms: float) -> None:
        """Queue ``frame`` for decoding, behind the frames that came before it."""
        self._pending.append((frame, nbytes, received_ms))
        self._ready.set()

    async def next(self) -> ReceivedFrame:
        """Decode the oldest waiting frame (waiting for one); ``DamagedFrameError`` if bad."""
        while not self._pending:
            await self._ready.wait()
            self._ready.clear()
        frame, nbytes, received_ms = self._pending.popleft()
        start = time.perf_counter()
        try:
            decoded, arrays = await asyncio.get_running_loop().run_in_executor(
                self._worker, decode_received, self._decoder, frame
            )
        except ValueError as error:
            raise DamagedFrameError(
                f"frame {frame.frame_number} not decoded: {error}", frame.frame_number, received_ms
            ) from None
        decode_ms = 1e3 * (time.perf_counter() - start)
        self._decoded += 1
        return ReceivedFrame(frame, decoded, arrays, self._decoded, received_ms, decode_ms, nbytes)

    def new_session(self) -> None:
        """Frames of the session before are gone: none waits, none is a base any more."""
        self._pending.clear()
        self._decoder.forget()

    def shutdown(self) -> None:
        self._worker.shutdown(wait=True, cancel_futures=True)


def acknowledgement(
    frame_number: int, decoded: bool, received_ms: float, min_rtt_ms: float | None
) -> FrameAck:
    """The ``FrameAck`` for a frame received at ``received_ms``: how long it was held here
    (``hold_ms``) lets the server tell the link's time from this client's."""
    hold = min(max(now_ms() - received_ms, 0.0), MAX_FEEDBACK_MS)
    return FrameAck(frame_number, decoded, hold, min_rtt_ms)
