"""Integer code planes as lossless H.264 streams: the lossy codec's geometry (id labels, the
log codes of depth and reflected distance, the normals' octahedral codes), each frame coded
against the one before.

The lossy geometry is exact integer codes, so it needs a lossless coder; per frame
(``rwarp.common.plane_coding``) that leaves what the camera moved from one frame to the
next to be sent again. x264 at ``qp 0`` codes losslessly (transform bypass) and finds it
again by motion compensation; FFmpeg's decoder gives back the same samples bit for bit (the
standard fixes decoding), so the two ends never drift apart. Measured on the thesis orbit
(BENCHMARKS.md, "x264 presets of the lossy streams"): 1.20 against 2.17 bits per pixel at
384x216, 0.46 against 1.02 at 1280x720, for more encode time at 720p (``PRESET``).

Samples are 8 bits (libx264's ``gray``) or ``CODE_BITS`` (``gray10le``). A plane of wider
codes (the int32 log codes) travels as a *window*: samples are codes minus an offset the
stream keeps from its intra frame on, so that motion compensation sees the same values
frame after frame. A frame whose codes leave the window starts every stream of the session
again (``FrameEncoder``); codes that span more than the window (a frame seeing from under
0.1 m to beyond 6 m at the depth step 4e-3) go per frame instead.
"""

from __future__ import annotations

import struct

import av
import numpy as np
from av.video.codeccontext import VideoCodecContext
from numpy.typing import NDArray

from rwarp.common.codec_format import BlobFormat
from rwarp.common.plane_coding import corrupt, split_header
from rwarp.common.video_colors import (
    Origin,
    StreamDecoder,
    cropped,
    embedded,
    encode_one,
    open_x264,
)

ENCODER = "libx264"
CODE_BITS = 10
WINDOW = 1 << CODE_BITS  # codes one window holds
# x264's preset for geometry streams, measured on the thesis orbit (bench/video_presets.py:
# bits per pixel of the four geometry planes; ms to encode a whole lossy frame on a 2-core
# machine) at 1280x720: ultrafast 0.75 (52), superfast 0.52 (59), veryfast 0.46 (65),
# faster 0.44 (81), fast 0.42 (78), against 1.02 coded per frame; at 384x216: 1.72, 1.37,
# 1.20, 1.17 and 1.11 against 2.17, all in 6-12 ms.
PRESET = "veryfast"


def pixel_format(bits: int) -> str:
    if not 1 <= bits <= CODE_BITS:
        raise ValueError(f"a code stream holds 1..{CODE_BITS}-bit samples, got {bits}")
    return "gray" if bits <= 8 else "gray10le"


class VideoCodesEncoder:
    """One plane's stream of code pictures; a new stream (intra frame first) on ``key`` or a
    new picture size or sample depth. ``offset`` is what the stream's samples are codes minus
    (for a windowed plane; ``None`` until set); ``canvas`` (set by ``FrameEncoder``) the
    frames' picture size, a smaller frame centred in it (``embedded``)."""

    def __init__(self) -> None:
        self._context: VideoCodecContext | None = None
        self._shape: tuple[int, int, int] | None = None
        self._frames = 0
        self.offset: int | None = None
        self.canvas: tuple[int, int] | None = None

    def fits(self, low: int, high: int) -> bool:
        """Whether codes ``low..high`` fit the window of the stream running now."""
        if self._context is None or self.offset is None:
            return False
        return self.offset <= low and high < self.offset + WINDOW

    def encode(
        self, samples: NDArray[np.uint16], bits: int, key: bool, halves: int = 1
    ) -> tuple[bytes, bool, Origin]:
        """The packet for ``samples`` ((H, W), below ``2**bits``; ``halves`` = 2: two (H/2, W)
        planes one above the other, each centred in its half of the canvas), whether it is
        intra and where the frame lies in its picture (in each half)."""
        parts = np.split(samples, halves)
        canvas = None if self.canvas is None else (self.canvas[0], self.canvas[1])
        placed = [embedded(part, canvas) for part in parts]
        picture = np.concatenate([part for part, _ in placed])
        height, width = picture.shape
        shape = (width, height, bits)
        if key or self._context is None or shape != self._shape:
            self._context = open_x264(
                ENCODER, width, height, pixel_format(bits), {"qp": "0", "preset": PRESET}
            )
            self._shape, self._frames = shape, 0
        if bits <= 8:
            frame = av.VideoFrame.from_ndarray(picture.astype(np.uint8), format="gray")
        else:
            frame = av.VideoFrame.from_ndarray(picture.astype(np.uint16), format="gray10le")
        frame.pts = self._frames
        self._frames += 1
        return encode_one(self._context, frame, ENCODER), self._frames == 1, placed[0][1]

    def reset(self) -> None:
        self._context, self.offset = None, None


class VideoCodesDecoder(StreamDecoder):
    """The receiving end of one plane's code stream."""

    def decode(
        self,
        packet: bytes,
        key: bool,
        shape: tuple[int, int, int],
        bits: int,
        name: str,
        origin: Origin,
    ) -> NDArray[np.uint16]:
        """The samples of ``packet`` for a frame of ``shape`` (halves, H, W): (halves * H, W),
        each half's at ``origin`` of its half of the picture; ``ProtocolError`` (naming blob
        ``name``) when the picture holds no such frame, is not of ``bits``-bit samples or
        follows no intra frame."""
        halves, height, width = shape

        def samples(frame: av.VideoFrame) -> NDArray[np.uint16]:
            picture = _luma(frame, bits, name)
            if picture.shape[0] % halves:
                raise corrupt(name, f"decodes to {picture.shape[0]} rows, not {halves} halves")
            parts = np.split(picture, halves)
            return np.concatenate([cropped(part, origin, height, width, name) for part in parts])

        return self._read(packet, key, name, samples)


def _luma(picture: av.VideoFrame, bits: int, name: str) -> NDArray[np.uint16]:
    """The picture's luma samples as they are (FFmpeg hands a 4:0:0 stream out as 4:2:0 with
    flat chroma; a format conversion would rescale them)."""
    wide = bits > 8
    expected = ("gray10le", "yuv420p10le") if wide else ("gray", "yuv420p", "yuvj420p")
    if picture.format.name not in expected:
        raise corrupt(name, f"is a {picture.format.name} picture, expected {bits}-bit samples")
    plane = picture.planes[0]
    dtype = np.dtype("<u2") if wide else np.dtype(np.uint8)
    stride = plane.line_size // dtype.itemsize
    rows = np.frombuffer(memoryview(plane), dtype).reshape(picture.height, stride)
    samples: NDArray[np.uint16] = rows[:, : picture.width].astype(np.uint16)
    if wide and int(samples.max(initial=0)) >= 1 << bits:
        raise corrupt(name, f"holds samples above {bits} bits")
    return samples


# --- blobs (docs/protocol.md, "Blobs": formats VIDEO_LOG and VIDEO_OCTAHEDRAL) -------------

MAX_OFFSET = 1 << 30  # int32 codes with any window of them stay within int32


def encode_log_blob(
    plane: NDArray[np.uint32], step: float, stream: VideoCodesEncoder, key: bool
) -> bytes:
    """Log codes as the next picture of ``stream`` (its ``offset`` set): the window's samples;
    codes outside it (only where the warp reads none: the encoder's fill) are clamped."""
    offset = stream.offset
    assert offset is not None, "the frame encoder sets the window first"
    codes = plane.view(np.int32).astype(np.int64) - offset
    samples = np.clip(codes, 0, WINDOW - 1).astype(np.uint16)
    packet, intra, (x0, y0) = stream.encode(samples, CODE_BITS, key)
    header = struct.pack("<BdBHHiI", BlobFormat.VIDEO_LOG, step, intra, x0, y0, offset, len(packet))
    return header + packet


def encode_normal_blob(
    plane: NDArray[np.uint32], bits: int, stream: VideoCodesEncoder, key: bool
) -> bytes:
    """Octahedral codes as the next picture of ``stream``: the u codes above the v codes."""
    stacked = np.concatenate([plane & np.uint32(0xFFFF), plane >> np.uint32(16)])
    packet, intra, (x0, y0) = stream.encode(stacked.astype(np.uint16), bits, key, halves=2)
    header = struct.pack("<BBBHHI", BlobFormat.VIDEO_OCTAHEDRAL, bits, intra, x0, y0, len(packet))
    return header + packet


# Id flags as 10-bit labels: the id field (object id + 1, at most LABEL_IDS) in the low five
# bits, the five flag bits (27..31) above; a frame with a higher id, or with a bit the labels
# do not hold (bit 26, glass paths unfolded), goes per frame.
LABEL_ID_BITS = 5
LABEL_IDS = (1 << LABEL_ID_BITS) - 1
FLAGS_SHIFT = 27
LABEL_WORD_BITS = LABEL_IDS | (0xFFFFFFFF >> FLAGS_SHIFT << FLAGS_SHIFT)


def fits_labels(plane: NDArray[np.uint32]) -> bool:
    """Whether every id-flag word of ``plane`` survives the labels."""
    return not int(np.bitwise_or.reduce(plane, axis=None)) & ~LABEL_WORD_BITS & 0xFFFFFFFF


def encode_label_blob(plane: NDArray[np.uint32], stream: VideoCodesEncoder, key: bool) -> bytes:
    """Id flags (ids up to ``LABEL_IDS``) as the next picture of ``stream``."""
    flags = (plane >> np.uint32(FLAGS_SHIFT)) << np.uint32(LABEL_ID_BITS)
    labels = (plane & np.uint32(LABEL_IDS)) | flags
    packet, intra, (x0, y0) = stream.encode(labels.astype(np.uint16), CODE_BITS, key)
    return struct.pack("<BBHHI", BlobFormat.VIDEO_LABELS, intra, x0, y0, len(packet)) + packet


def decode_label_blob(
    rest: memoryview, height: int, width: int, name: str, stream: VideoCodesDecoder | None
) -> NDArray[np.uint32]:
    """The id-flag words of a VIDEO_LABELS blob (``rest``: after its format byte)."""
    (intra, x0, y0, length), rest = split_header(rest, "<BHHI", name)
    packet = _packet(rest, intra, length, name)
    labels = (
        _stream(stream, name)
        .decode(packet, bool(intra), (1, height, width), CODE_BITS, name, (x0, y0))
        .astype(np.uint32)
    )
    flags = (labels >> np.uint32(LABEL_ID_BITS)) << np.uint32(FLAGS_SHIFT)
    words: NDArray[np.uint32] = (labels & np.uint32(LABEL_IDS)) | flags
    return words


def decode_log_blob(
    rest: memoryview, height: int, width: int, name: str, stream: VideoCodesDecoder | None
) -> tuple[NDArray[np.uint32], float]:
    """The words and the log step of a VIDEO_LOG blob."""
    (step, intra, x0, y0, offset, length), rest = split_header(rest, "<dBHHiI", name)
    if not (np.isfinite(step) and 1e-7 <= step <= 1.0):
        raise corrupt(name, f"has log step {step}")
    if abs(offset) > MAX_OFFSET:
        raise corrupt(name, f"has codes at offset {offset}, beyond ±{MAX_OFFSET}")
    packet = _packet(rest, intra, length, name)
    samples = _stream(stream, name).decode(
        packet, bool(intra), (1, height, width), CODE_BITS, name, (x0, y0)
    )
    words = (samples.astype(np.int32) + np.int32(offset)).view(np.uint32)
    return words, step


def decode_normal_blob(
    rest: memoryview, height: int, width: int, name: str, stream: VideoCodesDecoder | None
) -> tuple[NDArray[np.uint32], int]:
    """The words and the bits per code of a VIDEO_OCTAHEDRAL blob."""
    (bits, intra, x0, y0, length), rest = split_header(rest, "<BBHHI", name)
    if not 4 <= bits <= CODE_BITS:
        raise corrupt(name, f"has {bits} bits per code, expected 4..{CODE_BITS}")
    packet = _packet(rest, intra, length, name)
    codes = (
        _stream(stream, name)
        .decode(packet, bool(intra), (2, height, width), bits, name, (x0, y0))
        .astype(np.uint32)
    )
    return codes[:height] | codes[height:] << np.uint32(16), bits


def _packet(rest: memoryview, intra: int, length: int, name: str) -> bytes:
    if intra > 1 or length != len(rest):
        raise corrupt(name, f"declares a {length}-byte H.264 packet in {len(rest)} bytes")
    return bytes(rest)


def _stream(stream: VideoCodesDecoder | None, name: str) -> VideoCodesDecoder:
    if stream is None:
        raise corrupt(name, "is an H.264 frame, but this decoder keeps no stream for it")
    return stream


INTRA_BYTE: dict[int, int] = {
    BlobFormat.VIDEO: 1,
    BlobFormat.VIDEO_LOG: 9,
    BlobFormat.VIDEO_OCTAHEDRAL: 2,
    BlobFormat.VIDEO_LABELS: 1,
}


def video_intra(blob: bytes) -> bool | None:
    """Whether an H.264 blob (colours or codes) is an intra frame (``None``: not H.264)."""
    at = INTRA_BYTE.get(blob[0]) if blob else None
    if at is None or len(blob) <= at:
        return None
    return bool(blob[at] == 1)
