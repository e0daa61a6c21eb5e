"""The frame codec: a ``PackedFrame`` <-> the blobs of a ``Frame`` payload (``EncodedLayers``).

The server's GPU has already quantised everything into words (``rwarp.common.packed_frame``);
what is left for the CPU is entropy coding, one blob per plane (``rwarp.common.plane_coding``),
run on a small thread pool (numpy's loops, zstd and Pillow let go of the interpreter lock).
``docs/protocol.md`` documents every blob byte by byte (the formats: ``rwarp.common.frame_blobs``).
Two codecs:

* ``lossless``: depth and reflected distance as float32 with 20 and 16 mantissa bits,
  normals as 16-bit octahedral codes, colours as 8-bit codes with a power-of-two scale per
  pixel (lossless up to this stated quantisation, with the bounds of docs/protocol.md);
* ``lossy``: depth and distance as codes of their logarithm, 8-bit normals, colours at the
  session's quality as the next frame of an H.264 stream per colour plane when a
  ``FrameEncoder`` keeps the session's streams (``rwarp.common.video_colors``; a ``Frame`` names
  the frame it is coded against in ``base_frame``), else as JPEG; the scale exponents beside
  them, losslessly.

The decoder checks what it reads (sizes, zstd frames, ids against the reflectivity table,
positive finite distances where they are used) and raises ``ProtocolError`` with
``INVALID_DATA`` naming the blob; it never hands on words the warp could not use.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from rwarp.common.codec_format import CODECS, EncodedLayers
from rwarp.common.codec_format import BlobFormat as BlobFormat
from rwarp.common.frame_blobs import (
    check_glass_flags,
    decode_checked,
    decode_glass_table,
    decode_table,
    encode_blob,
    encode_glass_table,
    encode_table,
    quantisation_of,
)
from rwarp.common.packed_frame import (
    ALL_PLANE_NAMES,
    CORE_PLANES,
    ESCAPED_BIT,
    GLASS_PLANES,
    ID_MASK,
    PLANE_NAMES,
    REFLECTION_PLANES,
    REFLECTIVE_BIT,
    PackedFrame,
)
from rwarp.common.plane_coding import PlaneCoding, PlaneScratch, Predictor, corrupt
from rwarp.common.video_codes import (
    CODE_BITS,
    WINDOW,
    VideoCodesDecoder,
    VideoCodesEncoder,
    fits_labels,
    video_intra,
)
from rwarp.common.video_colors import VideoColorDecoder, VideoColorEncoder

BLOB_NAMES = ("reflectivity", *PLANE_NAMES)
GLASS_BLOB_NAMES = ("glass", *GLASS_PLANES)  # frames of scenes with glass only
COLOR_PLANES = ("diffuse_color", "reflected_color", "refracted_color")
# The lossy geometry a FrameEncoder sends as lossless H.264 (rwarp.common.video_codes), with
# the mask of the pixels whose codes the warp reads (None: all; the window must hold them).
CODE_PLANES = {"id_flags": None, "depth": "surface", "reflected_distance": "hits", "normal": None}
ZSTD_LEVEL = 1  # level 3 is 2 % smaller and 20 % slower at 720p (bench/codec.py)


# How each plane is coded (measured in bench/codec.py: distances compress best as shuffled
# gradients, normals as gradients of whole words and colours after a left difference, both
# in pixel order, ids as they are; predicting the two 16-bit normal codes apart saves 10 % of
# their bytes but takes three times as long to decode).
PLANE_CODING = {
    "id_flags": PlaneCoding(1, Predictor.NONE, shuffle=False, level=ZSTD_LEVEL),
    "depth": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
    "normal": PlaneCoding(1, Predictor.GRADIENT, shuffle=False, level=ZSTD_LEVEL),
    "reflection_normal": PlaneCoding(1, Predictor.GRADIENT, shuffle=False, level=ZSTD_LEVEL),
    "diffuse_color": PlaneCoding(1, Predictor.LEFT, shuffle=False, level=ZSTD_LEVEL),
    "reflected_color": PlaneCoding(1, Predictor.LEFT, shuffle=False, level=ZSTD_LEVEL),
    "reflected_distance": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
}
# The glass planes as their kin: mostly zero outside the glass, which zstd makes nothing of.
GLASS_KIN = {
    "refracted_color": "reflected_color",
    "exit_distance": "reflected_distance",
    "exit_direction": "normal",
    "refracted_distance": "reflected_distance",
}
PLANE_CODING.update({name: PLANE_CODING[kin] for name, kin in GLASS_KIN.items()})
# The lossy codec is for thin links: it spends more time for fewer bytes. Its coarse codes
# change little from pixel to pixel, so the left difference beats the gradient (which adds up
# the rounding of three neighbours), and the 8-bit normal codes are predicted byte by byte;
# zstd level 9 (measured on the 384x216 orbit: 17 % fewer geometry bytes than level 5 with
# the gradient, at the same encode time; level 15 saves 4 % more at twice the time).
LOSSY_LEVEL = 9
LOSSY_CODING = {
    **{name: replace(coding, level=LOSSY_LEVEL) for name, coding in PLANE_CODING.items()},
    "depth": PlaneCoding(1, Predictor.LEFT, shuffle=True, level=LOSSY_LEVEL),
    "normal": PlaneCoding(4, Predictor.LEFT, shuffle=True, level=LOSSY_LEVEL),
    "reflection_normal": PlaneCoding(2, Predictor.GRADIENT, shuffle=True, level=LOSSY_LEVEL),
    "reflected_distance": PlaneCoding(1, Predictor.LEFT, shuffle=True, level=LOSSY_LEVEL),
}
LOSSY_CODING.update({name: LOSSY_CODING[kin] for name, kin in GLASS_KIN.items()})
# Lossy planes whose pixels outside the ones read are filled from above before coding (the
# warp never reads them; a hard edge to 0 costs bytes): masks by plane, from the id flags.
FILLED = {"depth": "surface", "reflected_distance": "hits", "reflected_color": "reflective"}
_POOL = ThreadPoolExecutor(max(2, min(4, os.cpu_count() or 2)), thread_name_prefix="codec")


def encode_frame(
    frame: PackedFrame,
    codec: str = "lossless",
    quality: int = 90,
    coding: dict[str, PlaneCoding] | None = None,
    video: Mapping[str, VideoColorEncoder | VideoCodesEncoder] | None = None,
    key: bool = False,
) -> EncodedLayers:
    """Entropy-code ``frame`` (its words already quantised for ``codec``); ``coding``
    overrides the per-plane choices (benchmarks). ``video``: the colour planes' streams (lossy
    colours become their next frames; ``key``: intra frames), else lossy colours are JPEG."""
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    if not 1 <= quality <= 100:
        raise ValueError(f"quality must be in 1..100, got {quality}")
    lossy = frame.quantisation.jpeg_colors or frame.quantisation.depth_step is not None
    codings = {**(LOSSY_CODING if lossy else PLANE_CODING), **(coding or {})}
    if lossy:
        frame = _filled(frame)
    names = [*CORE_PLANES]
    if "reflection_normal" in frame.planes and np.any(frame.planes["reflection_normal"]):
        names.append("reflection_normal")
    if frame.reflects:
        names += [name for name in REFLECTION_PLANES if name in frame.planes]
    if frame.glass is not None:
        names += GLASS_PLANES
    streams = video or {}
    jobs: dict[str, Future[bytes]] = {
        name: _POOL.submit(encode_blob, name, frame, codings[name], quality, streams.get(name), key)
        for name in names
    }
    blobs = {"reflectivity": encode_table(frame.reflectivity)}
    if frame.glass is not None:
        blobs["glass"] = encode_glass_table(frame.glass)
    blobs.update({name: job.result() for name, job in jobs.items()})
    return EncodedLayers(frame.width, frame.height, codec, blobs)


def _filled(frame: PackedFrame) -> PackedFrame:
    """``frame`` with the planes of ``FILLED`` filled down their columns outside their masks."""
    masks = read_masks(frame)
    planes = dict(frame.planes)
    for name, mask in FILLED.items():
        if name in planes:
            planes[name] = fill_down(planes[name], masks[mask])
    return replace(frame, planes=planes)


def read_masks(frame: PackedFrame) -> dict[str, NDArray[np.bool_]]:
    """Where the warp reads a plane: ``surface`` (depth, normal: a primary hit),
    ``reflective`` (reflected colour) and ``hits`` (reflected distance: the reflection hit)."""
    id_flags = frame.planes["id_flags"]
    reflective = (id_flags & np.uint32(REFLECTIVE_BIT)) != 0
    return {
        "surface": (id_flags & np.uint32(ID_MASK)) != 0,
        "reflective": reflective,
        "hits": reflective & (id_flags < np.uint32(ESCAPED_BIT)),
    }


def fill_down(words: NDArray[np.uint32], keep: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """A copy of ``words`` where every pixel outside ``keep`` repeats the pixel above it
    (row 0 keeps its words): constant runs down a column cost the gradient nothing."""
    out = words.copy()
    for row in range(1, words.shape[0]):
        np.copyto(out[row], out[row - 1], where=~keep[row])
    return out


class FrameEncoder:
    """One session's encoder: lossy colours and geometry as H.264 streams, each frame coded
    against the one before it (``encode`` says which), an intra frame when asked for (the
    client lost the stream), when the quality or layers change, when a frame outgrows the
    streams' pictures (a narrower one is centred in them) or when a geometry plane's codes
    leave their stream's window (``rwarp.common.video_codes``)."""

    def __init__(self) -> None:
        self._video = {name: VideoColorEncoder() for name in COLOR_PLANES}
        self._codes = {name: VideoCodesEncoder() for name in CODE_PLANES}
        self._last: int | None = None  # the frame the streams hold
        self._stream: tuple[int, bool] | None = None
        self._canvas: tuple[int, int] | None = None  # the streams' picture size

    def encode(
        self,
        frame: PackedFrame,
        codec: str,
        quality: int,
        frame_number: int,
        key: bool = False,
    ) -> tuple[EncodedLayers, int | None]:
        """The payload of frame ``frame_number`` and the frame it is coded against (``None``:
        it decodes alone)."""
        last, self._last = self._last, None  # until this frame is coded in full
        if not frame.quantisation.jpeg_colors:
            return encode_frame(frame, codec, quality), None
        stream = (quality, frame.reflects)
        restart = key or last is None or stream != self._stream
        canvas = self._canvas_for(frame.width, frame.height)
        restart = restart or canvas != self._canvas
        spans = code_spans(frame)
        streams: dict[str, VideoColorEncoder | VideoCodesEncoder] = dict(self._video)
        for name, encoder in self._codes.items():
            span = spans.get(name)
            if span is None:  # not sent, or wider than a window: per frame, a new stream later
                encoder.reset()
                continue
            streams[name] = encoder
            restart = restart or not encoder.fits(*span)
        if restart:
            for name, span in spans.items():
                if span is not None:
                    self._codes[name].offset = window_offset(*span)
        for stream_encoder in streams.values():
            stream_encoder.canvas = canvas
        payload = encode_frame(frame, codec, quality, video=streams, key=restart)
        self._last, self._stream, self._canvas = frame_number, stream, canvas
        return payload, None if restart else last

    def _canvas_for(self, width: int, height: int) -> tuple[int, int]:
        """The streams' picture size for a ``width`` x ``height`` frame: the one running if
        the frame fits it centred on whole pixels (an adaptive guard band's narrower
        references: ``rwarp.common.video_colors.embedded``), else both sizes' largest (on
        the same parity), else the frame's own."""
        if self._canvas is None:
            return width, height
        canvas_width, canvas_height = self._canvas
        if (canvas_width - width) % 2 or (canvas_height - height) % 2:
            return width, height
        return max(canvas_width, width), max(canvas_height, height)


def code_spans(frame: PackedFrame) -> dict[str, tuple[int, int] | None]:
    """The lowest and highest code the warp reads of each plane of ``CODE_PLANES`` that
    ``frame`` holds as log or narrow codes ((0, 0) where it reads none, and for normals and
    id labels, whose samples are their codes; None where they span more than a window)."""
    q = frame.quantisation
    coded = {
        "depth": q.depth_step is not None,
        "reflected_distance": q.distance_step is not None,
        "normal": q.normal_bits <= CODE_BITS,
        "id_flags": fits_labels(frame.planes["id_flags"]),
    }
    masks = read_masks(frame)
    spans: dict[str, tuple[int, int] | None] = {}
    for name, mask in CODE_PLANES.items():
        if name not in frame.planes or not coded[name]:
            continue
        if mask is None:  # id labels and normal codes: samples as they are
            spans[name] = (0, 0)
            continue
        codes = frame.planes[name].view(np.int32)[masks[mask]]
        low, high = (int(codes.min()), int(codes.max())) if codes.size else (0, 0)
        spans[name] = (low, high) if high - low < WINDOW else None
    return spans


def window_offset(low: int, high: int) -> int:
    """The offset of a window that holds codes ``low..high`` with equal room on either side
    (the camera moves them on)."""
    return low - (WINDOW - 1 - (high - low)) // 2


class FrameDecoder:
    """Decodes one frame after another, reusing its working memory (one decode at a time)
    and keeping the H.264 streams of lossy colours (``FrameEncoder``)."""

    def __init__(self) -> None:
        self._scratch = {name: PlaneScratch() for name in ALL_PLANE_NAMES}
        self._video: dict[str, VideoColorDecoder | VideoCodesDecoder] = {
            name: VideoColorDecoder() for name in COLOR_PLANES
        }
        self._video.update({name: VideoCodesDecoder() for name in CODE_PLANES})
        self._last: int | None = None  # the frame the streams hold
        self._lock = threading.Lock()

    def forget(self) -> None:
        """A new session: its frame numbers start again, and it holds none of the old ones
        (its first lossy frame is an intra frame; a predicted one is refused until then)."""
        with self._lock:
            self._last = None

    def decode(
        self,
        encoded: EncodedLayers,
        out: Mapping[str, NDArray[np.uint32]] | None = None,
        frame_number: int = 0,
        base_frame: int | None = None,
    ) -> PackedFrame:
        """The planes of a ``Frame`` payload, written into ``out[name]`` where given ((H, W)
        uint32 arrays, strided views allowed), else into fresh arrays. ``frame_number`` and
        ``base_frame`` come from the frame's header.

        Raises ``ProtocolError`` (``INVALID_DATA``) naming the blob for missing, unknown,
        truncated, oversized or corrupt blobs, for words the warp could not use and for a
        frame coded against one this decoder does not hold (then only an intra frame
        decodes again).
        """
        with self._lock:
            last, self._last = self._last, None
            flags = {name: video_intra(blob) for name, blob in encoded.layers.items()}
            streamed = {name: flag for name, flag in flags.items() if flag is not None}
            wrong = [name for name, flag in streamed.items() if flag != (base_frame is None)]
            if wrong:
                raise corrupt(wrong[0], "is intra-coded otherwise than the frame says")
            if base_frame is not None and base_frame != last:
                held = "none" if last is None else f"frame {last}"
                raise corrupt(
                    "diffuse_color",
                    f"is coded against frame {base_frame}, but this client holds {held}",
                )
            decoded = self._decode(encoded, out or {})
            self._last = frame_number if streamed else None
            return decoded

    def _decode(self, encoded: EncodedLayers, out: Mapping[str, NDArray[np.uint32]]) -> PackedFrame:
        width, height, blobs = encoded.width, encoded.height, encoded.layers
        unknown = sorted(set(blobs) - set(BLOB_NAMES) - set(GLASS_BLOB_NAMES))
        if unknown:
            raise corrupt(unknown[0], "is not a blob of this protocol version")
        glassy = "glass" in blobs
        required = ("reflectivity", *CORE_PLANES, *(GLASS_PLANES if glassy else ()))
        missing = [name for name in required if name not in blobs]
        if missing:
            raise corrupt(missing[0], "is missing")
        stray = [name for name in GLASS_PLANES if name in blobs and not glassy]
        if stray:
            raise corrupt(stray[0], "is sent although the frame has no glass table")
        table = decode_table(blobs["reflectivity"])
        glass = decode_glass_table(blobs["glass"], len(table)) if glassy else None
        reflects = bool(np.any(table > 0.0)) or glassy
        for name in REFLECTION_PLANES:
            if reflects and name not in blobs:
                raise corrupt(name, "is missing although objects reflect")
            if not reflects and name in blobs:
                raise corrupt(name, "is sent although no object reflects")
        jobs = {
            name: _POOL.submit(
                decode_checked,
                name,
                blobs[name],
                height,
                width,
                out.get(name),
                self._scratch[name],
                len(table),
                self._video.get(name),
            )
            for name in ALL_PLANE_NAMES
            if name in blobs
        }
        decoded = {name: job.result() for name, job in jobs.items()}  # re-raises ProtocolError
        planes = {name: plane for name, (plane, _) in decoded.items()}
        check_glass_flags(planes["id_flags"], glass)
        quantisation = quantisation_of(decoded)
        return PackedFrame(width, height, planes, table, quantisation, glass=glass)
