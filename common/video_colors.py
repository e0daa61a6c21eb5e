"""Colour codes as an H.264 stream: the lossy codec's colours, coded against the frame before.

Consecutive references share most of what they show, and a video codec finds it again where
the camera moved it (motion compensation), which per-frame coding cannot. Each colour plane
of a session is one stream: x264 (``libx264rgb``: the 8-bit R, G, B codes as they are, no
colour transform and no chroma subsampling; ``PRESET``, ``zerolatency``: no B-frames, one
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
from rwarp.common.protocol_checks import ProtocolError

ENCODER = "libx264rgb"
CRF_MAX = 51.0  # x264's worst


# x264's preset for colour streams. At the same error of the decoded codes it takes a third
# fewer bits than ultrafast in about the same time (bench/video_presets.py, the thesis orbit:
# at 384x216 0.49 bit/px at 43.4 dB against ultrafast's 0.77 at 43.3 dB, crf 26.4; at
# 1280x720 0.15 at 49.5 dB against 0.26 at 49.3). Through the harness (320x180, 30 Hz) it
# gives full 37.13 dB against ultrafast's 37.25 at crf 23.2 in 19 % fewer bytes a frame, and
# on a 5 Mbit/s link 35.88 against 34.35 dB (BENCHMARKS.md, "Thin links").
PRESET = "veryfast"


def crf_of(quality: int) -> float:
    """x264's constant-quality factor (lower: better) for a lossy ``quality`` in 1..100:
    100 -> 16.8, 90 -> 20 (about 44 dB on the orbit's codes), 50 -> 32.8."""
    return min(CRF_MAX, 48.8 - 0.32 * quality)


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
        return encode_one(self._context, frame, ENCODER), self._frames == 1

    def reset(self) -> None:
        self._context = None


def _open_encoder(width: int, height: int, quality: int) -> VideoCodecContext:
    return open_x264(
        ENCODER, width, height, "rgb24", {"crf": f"{crf_of(quality):.1f}", "preset": PRESET}
    )


def open_x264(
    encoder: str, width: int, height: int, pix_fmt: str, options: dict[str, str]
) -> VideoCodecContext:
    """An x264 encoder for one stream: zerolatency (no B-frames, one packet out for each frame
    in, at once), intra frames only when asked for, one thread (the codec pool runs the
    planes side by side already); ``options`` add the rate control and the preset."""
    context = cast(VideoCodecContext, av.CodecContext.create(encoder, "w"))
    context.width, context.height, context.pix_fmt = width, height, pix_fmt
    context.time_base = fractions.Fraction(1, 30)  # pts only count frames
    context.thread_count = 1
    context.options = {"tune": "zerolatency", "x264-params": "keyint=infinite", **options}
    context.open()
    return context


def encode_one(context: VideoCodecContext, frame: av.VideoFrame, encoder: str) -> bytes:
    """The one packet ``context`` gives for ``frame`` (zerolatency: at once)."""
    packets = context.encode(frame)
    if len(packets) != 1:
        raise RuntimeError(f"{encoder} gave {len(packets)} packets for one frame")
    return bytes(packets[0])


def decode_one(
    context: VideoCodecContext, packet: bytes, width: int, height: int, name: str
) -> av.VideoFrame:
    """The one frame of ``packet``, ``width`` x ``height``; ``ProtocolError`` naming blob
    ``name`` when it is anything else (the caller then drops the stream)."""
    try:
        frames = context.decode(av.Packet(packet))
    except av.FFmpegError as error:
        raise corrupt(name, f"is not a readable H.264 frame ({error})") from None
    if len(frames) != 1 or (frames[0].width, frames[0].height) != (width, height):
        got = [(frame.width, frame.height) for frame in frames]
        raise corrupt(name, f"decodes to frames {got}, expected one of {(width, height)}")
    return frames[0]


def open_decoder() -> VideoCodecContext:
    context = cast(VideoCodecContext, av.CodecContext.create("h264", "r"))
    context.thread_count = 1  # frame threads would hold frames back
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
            self._context = open_decoder()
        if self._context is None:
            raise corrupt(name, "is a predicted frame, but no intra frame came before it")
        try:
            frame = decode_one(self._context, packet, width, height, name)
        except ProtocolError:
            self._context = None
            raise
        codes = np.asarray(frame.to_ndarray(format="rgb24"), np.uint8)
        return codes

    def reset(self) -> None:
        self._context = None
