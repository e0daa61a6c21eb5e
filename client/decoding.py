"""Received frames decoded in a worker thread, newest first (``client.receiver`` feeds it).

A frame that arrives while another decodes replaces any older one still waiting: the warp
only ever wants the newest. Decoding (``common.frame_codec``: zstd and numpy, which let go
of the interpreter lock) writes the planes straight into the layout of the warp's textures
(``client.warp_upload``), so the event loop and the render thread are not held up by it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import time
from dataclasses import dataclass

from rwarp.client.warp_upload import UploadArrays, decode_received
from rwarp.common.frame_codec import FrameDecoder
from rwarp.common.packed_frame import PackedFrame
from rwarp.common.protocol import Frame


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
    """A received frame whose payload does not decode; the session goes on without it."""


class NewestFirstDecoder:
    """One waiting slot and one worker thread; ``offer`` and ``next`` run on one event loop."""

    def __init__(self) -> None:
        self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="decode")
        self._decoder = FrameDecoder()
        self._pending: tuple[Frame, int, float] | None = None
        self._ready = asyncio.Event()
        self._decoded = 0

    def offer(self, frame: Frame, nbytes: int, received_ms: float) -> bool:
        """Queue ``frame`` for decoding; ``True`` when it replaced one not yet decoded."""
        replaced = self._pending is not None
        self._pending = (frame, nbytes, received_ms)
        self._ready.set()
        return replaced

    async def next(self) -> ReceivedFrame:
        """Decode the newest waiting frame (waiting for one); ``DamagedFrameError`` if bad."""
        while self._pending is None:
            await self._ready.wait()
            self._ready.clear()
        (frame, nbytes, received_ms), self._pending = self._pending, None
        start = time.perf_counter()
        try:
            decoded, arrays = await asyncio.get_running_loop().run_in_executor(
                self._worker, decode_received, self._decoder, frame
            )
        except ValueError as error:
            raise DamagedFrameError(f"frame {frame.frame_number} not decoded: {error}") from None
        decode_ms = 1e3 * (time.perf_counter() - start)
        self._decoded += 1
        return ReceivedFrame(frame, decoded, arrays, self._decoded, received_ms, decode_ms, nbytes)

    def shutdown(self) -> None:
        self._worker.shutdown(wait=True, cancel_futures=True)
