"""Colour codes as an H.264 stream: the lossy codec's colours, coded against the frame before.

Consecutive references share most of what they show, and a video codec finds it again where
the camera moved it (motion compensation), which per-frame coding cannot. Each colour plane
of a session is one stream: x264 (``libx264rgb``: the 8-bit R, G, B codes as they are, no
colour transform and no chroma subsampling; ``ultrafast``/``zerolatency``: no B-frames, one
packet out for each frame in, at once), constant quality ``crf_of(quality)``, an intra frame
only when asked for. FFmpeg's H.264 decoder gives back what the encoder's own reconstruction
holds (the standard fixes decoding bit for bit), so the two ends never drift apart.

Measured on the 320x180 orbit (bench/codec.py's notes in BENCHMARKS.md): at the same error,
about half the bits of JPEG at 4:2:0 and a third of its error at the same bits.
"""

from __future__ import annotations

import fractions
from typing import cast

import av
import numpy as np
from av.video.codeccontext import VideoCodecContext
from numpy.typing import NDArray

from rwarp.common.plane_coding import corrupt

ENCODER = "libx264rgb"
CRF_MAX = 51.0  # x264's worst


def crf_of(quality: int) -> float:
    """x264's constant-quality factor (lower: better) for a lossy ``quality`` in 1..100:
    100 -> 20, 90 -> 23.2 (about 47 dB on the orbit's codes), 50 -> 36."""
    return min(CRF_MAX, 52.0 - 0.32 * quality)


class VideoColorEncoder:
    """One colour plane's stream; a new stream (intra frame first) on ``key`` or a new
    size or quality."""

    def __init__(self) -> None:
        self._context: VideoCodecContext | None = None
        self._shape: tuple[int, int, int] | None = None
        self._frames = 0

    def encode(self, codes: NDArray[np.uint8], quality: int, key: bool) -> tuple[bytes, bool]:
        """The packet for ``codes`` ((H, W, 3) uint8) and whether it is an intra frame."""
        height, width, _ = codes.shape
        shape = (width, height, quality)
        if key or self._context is None or shape != self._shape:
            self._context = _open_encoder(width, height, quality)
            self._shape, self._frames = shape, 0
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(codes), format="rgb24")
        frame.pts = self._frames
        self._frames += 1
        packets = self._context.encode(frame)
        if len(packets) != 1:  # zerolatency gives one packet per frame, at once
            raise RuntimeError(f"{ENCODER} gave {len(packets)} packets for one frame")
        return bytes(packets[0]), self._frames == 1

    def reset(self) -> None:
        self._context = None


def _open_encoder(width: int, height: int, quality: int) -> VideoCodecContext:
    context = cast(VideoCodecContext, av.CodecContext.create(ENCODER, "w"))
    context.width, context.height, context.pix_fmt = width, height, "rgb24"
    context.time_base = fractions.Fraction(1, 30)  # pts only count frames
    context.thread_count = 1  # the codec pool runs the planes side by side already
    context.options = {
        "preset": "ultrafast",
        "tune": "zerolatency",
        "crf": f"{crf_of(quality):.1f}",
        "x264-params": "keyint=infinite",  # intra frames only when asked for
    }
    context.open()
    return context


class VideoColorDecoder:
    """The receiving end of one plane's stream; an intra frame starts it again."""

    def __init__(self) -> None:
        self._context: VideoCodecContext | None = None

    def decode(
        self, packet: bytes, key: bool, height: int, width: int, name: str
    ) -> NDArray[np.uint8]:
        """The (H, W, 3) codes of ``packet``; ``ProtocolError`` (naming blob ``name``) when
        it is not a frame of that size or follows no intra frame."""
        if key:
            self._context = av.CodecContext.create("h264", "r")
            self._context.thread_count = 1  # frame threads would hold frames back
        if self._context is None:
            raise corrupt(name, "is a predicted frame, but no intra frame came before it")
        try:
            frames = self._context.decode(av.Packet(packet))
        except av.FFmpegError as error:
            self._context = None
            raise corrupt(name, f"is not a readable H.264 frame ({error})") from None
        if len(frames) != 1 or (frames[0].width, frames[0].height) != (width, height):
            self._context = None
            got = [(frame.width, frame.height) for frame in frames]
            raise corrupt(name, f"decodes to frames {got}, expected one of {(width, height)}")
        codes = np.asarray(frames[0].to_ndarray(format="rgb24"), np.uint8)
        return codes

    def reset(self) -> None:
        self._context = None
