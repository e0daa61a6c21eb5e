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
from collections.abc import Callable
from typing import Any, TypeVar, cast

import av
import numpy as np
from av.video.codeccontext import VideoCodecContext
from numpy.typing import NDArray

from rwarp.common.plane_coding import corrupt
from rwarp.common.protocol_checks import ProtocolError

ENCODER = "libx264rgb"
T = TypeVar("T")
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


Origin = tuple[int, int]  # (x0, y0): where a frame's pixels lie in its stream's picture


class VideoColorEncoder:
    """One colour plane's stream; a new stream (intra frame first) on ``key`` or a new
    picture size or quality. ``canvas`` (set by ``FrameEncoder``): the stream's picture size,
    (width, height); a smaller frame is centred in it (``embedded``)."""

    def __init__(self) -> None:
        self._context: VideoCodecContext | None = None
        self._shape: tuple[int, int, int] | None = None
        self._frames = 0
        self.canvas: tuple[int, int] | None = None

    def encode(
        self, codes: NDArray[np.uint8], quality: int, key: bool
    ) -> tuple[bytes, bool, Origin]:
        """The packet for ``codes`` ((H, W, 3) uint8), whether it is an intra frame and
        where the codes lie in its picture."""
        picture, origin = embedded(codes, self.canvas)
        height, width, _ = picture.shape
        shape = (width, height, quality)
        if key or self._context is None or shape != self._shape:
            self._context = _open_encoder(width, height, quality)
            self._shape, self._frames = shape, 0
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(picture), format="rgb24")
        frame.pts = self._frames
        self._frames += 1
        return encode_one(self._context, frame, ENCODER), self._frames == 1, origin

    def reset(self) -> None:
        self._context = None


def embedded(picture: NDArray[Any], canvas: tuple[int, int] | None) -> tuple[NDArray[Any], Origin]:
    """``picture`` ((H, W) or (H, W, C)) centred in a zero picture of ``canvas`` (width,
    height; None: its own size) and where it lies there. An adaptive guard band changes a
    reference's size by whole pixels on each side at the same pixel density, so that centred
    the same content falls on the same pixels and the stream goes on predicting it."""
    height, width = picture.shape[:2]
    if canvas is None or canvas == (width, height):
        return picture, (0, 0)
    canvas_width, canvas_height = canvas
    x0, y0 = (canvas_width - width) // 2, (canvas_height - height) // 2
    if x0 < 0 or y0 < 0:
        raise ValueError(f"a {width}x{height} frame does not fit a {canvas} canvas")
    out = np.zeros((canvas_height, canvas_width, *picture.shape[2:]), picture.dtype)
    out[y0 : y0 + height, x0 : x0 + width] = picture
    return out, (x0, y0)


def cropped(
    picture: NDArray[Any], origin: Origin, height: int, width: int, name: str
) -> NDArray[Any]:
    """The frame's ``height`` x ``width`` pixels at ``origin`` of a decoded ``picture``;
    ``ProtocolError`` naming blob ``name`` when they do not lie within it."""
    x0, y0 = origin
    rows, columns = picture.shape[:2]
    if y0 + height > rows or x0 + width > columns:
        raise corrupt(
            name,
            f"decodes to a {columns}x{rows} picture, which holds no {width}x{height} frame "
            f"at ({x0}, {y0})",
        )
    return picture[y0 : y0 + height, x0 : x0 + width]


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


def decode_one(context: VideoCodecContext, packet: bytes, name: str) -> av.VideoFrame:
    """The one picture of ``packet``; ``ProtocolError`` naming blob ``name`` when it holds
    anything else (the caller then drops the stream)."""
    try:
        frames = context.decode(av.Packet(packet))
    except av.FFmpegError as error:
        raise corrupt(name, f"is not a readable H.264 frame ({error})") from None
    if len(frames) != 1:
        raise corrupt(name, f"decodes to {len(frames)} pictures, expected one")
    return frames[0]


def open_decoder() -> VideoCodecContext:
    context = av.CodecContext.create("h264", "r")
    context.thread_count = 1  # frame threads would hold frames back
    return context


class StreamDecoder:
    """The receiving end of one plane's stream: an intra frame starts it again, a picture
    that cannot be read (``ProtocolError``) drops it until the next intra frame."""

    def __init__(self) -> None:
        self._context: VideoCodecContext | None = None

    def _read(self, packet: bytes, key: bool, name: str, read: Callable[[av.VideoFrame], T]) -> T:
        """``read`` of ``packet``'s one picture (it raises ``ProtocolError`` naming blob
        ``name`` for a picture that holds no frame of the plane)."""
        if key:
            self._context = open_decoder()
        if self._context is None:
            raise corrupt(name, "is a predicted frame, but no intra frame came before it")
        try:
            return read(decode_one(self._context, packet, name))
        except ProtocolError:
            self._context = None
            raise

    def reset(self) -> None:
        self._context = None


class VideoColorDecoder(StreamDecoder):
    """The receiving end of one colour plane's stream."""

    def decode(
        self, packet: bytes, key: bool, height: int, width: int, name: str, origin: Origin
    ) -> NDArray[np.uint8]:
        """The (H, W, 3) codes at ``origin`` of ``packet``'s picture; ``ProtocolError``
        (naming blob ``name``) when it holds no frame of that size there or follows no intra
        frame."""

        def codes(frame: av.VideoFrame) -> NDArray[np.uint8]:
            picture = np.asarray(frame.to_ndarray(format="rgb24"), np.uint8)
            return cropped(picture, origin, height, width, name)

        return self._read(packet, key, name, codes)
