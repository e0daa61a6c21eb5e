"""The blobs of an encoded frame, one per plane plus the reflectivity table: each starts with
a ``BlobFormat`` byte and a little-endian header (docs/protocol.md, "Blobs"), then a plane
body (``rwarp.common.plane_coding``), a JPEG, an H.264 packet (``rwarp.common.video_colors``) or the
table. Decoders raise ``ProtocolError``
(``INVALID_DATA``) naming the blob for anything they cannot read, and check the words of
their plane: reserved id-flag bits, ids past the table, distances that decode to infinities
or NaN, colour exponents or codes out of range -- a reduction or two per plane, so that a bad
frame costs no more than a good one and the warp never gets words it cannot use.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from rwarp.common.codec_format import BlobFormat
from rwarp.common.packed_frame import (
    GLASS_BITS,
    GLASS_COLUMNS,
    ID_MASK,
    MAX_EXPONENT,
    MAX_OBJECTS,
    RESERVED_MASK,
    TRANSMISSIVE_BIT,
    UNFOLDED_BIT,
    PackedFrame,
    Quantisation,
)
from rwarp.common.plane_coding import (
    PlaneCoding,
    PlaneScratch,
    compress,
    corrupt,
    decode_plane,
    decompress,
    encode_plane,
    split_header,
)
from rwarp.common.protocol_checks import ProtocolError
from rwarp.common.video_codes import (
    VideoCodesDecoder,
    VideoCodesEncoder,
    decode_label_blob,
    decode_log_blob,
    decode_normal_blob,
    encode_label_blob,
    encode_log_blob,
    encode_normal_blob,
)
from rwarp.common.video_colors import VideoColorDecoder, VideoColorEncoder

VideoEncoder = VideoColorEncoder | VideoCodesEncoder
VideoDecoder = VideoColorDecoder | VideoCodesDecoder


DISTANCE_PLANES = ("depth", "reflected_distance", "exit_distance", "refracted_distance")
NORMAL_PLANES = ("normal", "reflection_normal", "exit_direction")
GLASS_SHIFT = UNFOLDED_BIT.bit_length() - 1  # the lowest glass bit (docs/protocol.md "Words")
REFRACTIVE = TRANSMISSIVE_BIT >> GLASS_SHIFT  # the refractive bit among the glass bits


def encode_blob(
    name: str,
    frame: PackedFrame,
    coding: PlaneCoding,
    quality: int,
    video: VideoEncoder | None = None,
    key: bool = False,
) -> bytes:
    """One plane's blob; lossy colours go to ``video`` (their stream) when given, else to a
    JPEG, and lossy geometry to its code stream when given (``rwarp.common.video_codes``).
    ``key``: start the stream again with an intra frame."""
    plane, q = frame.planes[name], frame.quantisation
    if name in DISTANCE_PLANES:
        step = q.depth_step if name == "depth" else q.distance_step
        if step is None:
            mantissa = q.depth_mantissa if name == "depth" else q.distance_mantissa
            return struct.pack("<BB", BlobFormat.FLOAT32, mantissa) + encode_plane(plane, coding)
        if isinstance(video, VideoCodesEncoder):
            return encode_log_blob(plane, step, video, key)
        return struct.pack("<Bd", BlobFormat.LOG, step) + encode_plane(plane, coding)
    if name in NORMAL_PLANES:
        if isinstance(video, VideoCodesEncoder):
            return encode_normal_blob(plane, q.normal_bits, video, key)
        return struct.pack("<BB", BlobFormat.OCTAHEDRAL, q.normal_bits) + encode_plane(
            plane, coding
        )
    if name.endswith("_color"):
        if q.jpeg_colors and isinstance(video, VideoColorEncoder):
            return _encode_video(plane, quality, video, key)
        if q.jpeg_colors:
            return _encode_jpeg(plane, quality)
        return struct.pack("<BB", BlobFormat.COLOR, q.color_bits) + encode_plane(plane, coding)
    if name == "id_flags" and isinstance(video, VideoCodesEncoder):
        return encode_label_blob(plane, video, key)
    return bytes([BlobFormat.WORDS]) + encode_plane(plane, coding)


def encode_table(table: NDArray[np.float32]) -> bytes:
    values = np.asarray(table, "<f4")
    return struct.pack("<BI", BlobFormat.TABLE, len(values)) + values.tobytes()


def _encode_jpeg(plane: NDArray[np.uint32], quality: int) -> bytes:
    """Colour words as a JPEG of their 8-bit codes and, beside it, the exponent bytes."""
    as_bytes = plane.view(np.uint8).reshape(*plane.shape, 4)
    out = io.BytesIO()
    image = Image.fromarray(np.ascontiguousarray(as_bytes[..., :3]), "RGB")
    image.save(out, "JPEG", quality=quality, subsampling=2, optimize=True)
    jpeg = out.getvalue()
    exponents = compress(np.ascontiguousarray(as_bytes[..., 3]).data)
    return struct.pack("<BI", BlobFormat.JPEG, len(jpeg)) + jpeg + exponents


def _encode_video(
    plane: NDArray[np.uint32], quality: int, video: VideoColorEncoder, key: bool
) -> bytes:
    """Colour words as the next packet of the plane's H.264 stream and the exponent bytes."""
    as_bytes = plane.view(np.uint8).reshape(*plane.shape, 4)
    packet, intra, (x0, y0) = video.encode(as_bytes[..., :3], quality, key)
    exponents = compress(np.ascontiguousarray(as_bytes[..., 3]).data)
    header = struct.pack("<BBHHI", BlobFormat.VIDEO, intra, x0, y0, len(packet))
    return header + packet + exponents


def encode_glass_table(glass: NDArray[np.float32]) -> bytes:
    values = np.asarray(glass, "<f4")
    return struct.pack("<BI", BlobFormat.GLASS_TABLE, len(values)) + values.tobytes()


def decode_glass_table(blob: bytes, objects: int) -> NDArray[np.float32]:
    """The glass table (transmission, ior, thin per object), one row per reflectivity entry."""
    (kind, count), rest = split_header(blob, "<BI", "glass")
    if kind != BlobFormat.GLASS_TABLE:
        raise corrupt("glass", f"has format {kind}, expected {BlobFormat.GLASS_TABLE}")
    columns = len(GLASS_COLUMNS)
    if count != objects or len(rest) != 4 * columns * count:
        raise corrupt("glass", f"has {count} rows in {len(rest)} bytes for {objects} objects")
    table = np.frombuffer(rest, "<f4").astype(np.float32).reshape(count, columns)
    transmission, ior, thin = table.T
    if not (np.all((transmission >= 0) & (transmission <= 1)) and np.all((ior >= 1) & (ior <= 3))
            and np.all((thin == 0) | (thin == 1))):  # fmt: skip
        raise corrupt("glass", "values out of range (transmission [0, 1], ior [1, 3], thin 0/1)")
    return table


def check_glass_flags(id_flags: NDArray[np.uint32], glass: NDArray[np.float32] | None) -> None:
    """Refuse glass bits that disagree with the glass table: the warp reads a pixel's glass
    row and words by them (a refractive bit on the background, whose id has no row, warped to
    NaN). Refractive pixels are exactly the transmissive objects' pixels, and the path bits
    (escaped, held, unfolded) are set on refractive pixels only. ``id_flags``' ids are
    already checked against the table."""
    if glass is None:
        if int(np.bitwise_or.reduce(id_flags, axis=None)) & GLASS_BITS:
            raise corrupt("id_flags", "sets glass bits although the frame has no glass table")
        return
    # The four glass bits as one small number per pixel (REFRACTIVE and below it the path
    # bits), the ids' transmissive flags through a table: uint8 and take(clip) keep this to
    # a few ms at 720p (the ids are in range already).
    glass_bits = (id_flags >> np.uint32(GLASS_SHIFT)).astype(np.uint8) & np.uint8(15)
    transmissive = np.concatenate(([False], glass[:, 0] > 0))  # by id: 0 is the background
    ids = id_flags & np.uint32(ID_MASK)
    if not np.array_equal(glass_bits >= REFRACTIVE, np.take(transmissive, ids, mode="clip")):
        raise corrupt("id_flags", "marks refractive pixels other than the transmissive objects'")
    if np.any((glass_bits > 0) & (glass_bits < REFRACTIVE)):
        raise corrupt("id_flags", "sets glass path bits outside the refractive pixels")


def decode_table(blob: bytes) -> NDArray[np.float32]:
    (kind, count), rest = split_header(blob, "<BI", "reflectivity")
    if kind != BlobFormat.TABLE:
        raise corrupt("reflectivity", f"has format {kind}, expected {BlobFormat.TABLE}")
    if not 1 <= count <= MAX_OBJECTS or len(rest) != 4 * count:
        raise corrupt("reflectivity", f"has a table of {count} entries in {len(rest)} bytes")
    table = np.frombuffer(rest, "<f4").astype(np.float32)
    if not np.all((table >= 0.0) & (table <= 1.0)):
        raise corrupt("reflectivity", "values must be in [0, 1]")
    return table


def decode_checked(
    name: str,
    blob: bytes,
    height: int,
    width: int,
    out: NDArray[np.uint32] | None,
    scratch: PlaneScratch,
    objects: int,
    video: VideoDecoder | None = None,
) -> tuple[NDArray[np.uint32], dict[str, Any]]:
    """The plane of one blob (into ``out`` when given) and what its header says about the
    quantisation, checked (on the same pool thread); ``video``: the plane's stream, for
    H.264 blobs."""
    target = _Target(height, width, out, scratch, video)
    plane, header = _decode_blob(name, blob, target)
    _check_plane(name, plane, header, objects)
    return plane, header


@dataclass(frozen=True)
class _Target:
    """Where a blob's plane goes, and what decodes it."""

    height: int
    width: int
    out: NDArray[np.uint32] | None
    scratch: PlaneScratch
    video: VideoDecoder | None


def _decode_blob(
    name: str, blob: bytes, target: _Target
) -> tuple[NDArray[np.uint32], dict[str, Any]]:
    height, width, out, video = target.height, target.width, target.out, target.video

    def plane(body: memoryview) -> NDArray[np.uint32]:
        return decode_plane(body, height, width, name, out, target.scratch)

    (kind,), rest = split_header(blob, "<B", name)
    expected = _FORMATS[name]
    if kind not in expected:
        raise corrupt(name, f"has format {kind}, expected one of {sorted(expected)}")
    if kind == BlobFormat.LOG:
        (step,), rest = split_header(rest, "<d", name)
        if not (np.isfinite(step) and 1e-7 <= step <= 1.0):
            raise corrupt(name, f"has log step {step}")
        return plane(rest), {"step": step}
    if kind in (BlobFormat.VIDEO_LOG, BlobFormat.VIDEO_OCTAHEDRAL, BlobFormat.VIDEO_LABELS):
        codes = video if isinstance(video, VideoCodesDecoder) else None
        header: dict[str, Any] = {}
        if kind == BlobFormat.VIDEO_LOG:
            words, header["step"] = decode_log_blob(rest, height, width, name, codes)
        elif kind == BlobFormat.VIDEO_OCTAHEDRAL:
            words, header["bits"] = decode_normal_blob(rest, height, width, name, codes)
        else:
            words = decode_label_blob(rest, height, width, name, codes)
        if out is None:
            return words, header
        out[...] = words
        return out, header
    if kind == BlobFormat.FLOAT32:
        (mantissa,), rest = split_header(rest, "<B", name)
        if not 1 <= mantissa <= 23:
            raise corrupt(name, f"keeps {mantissa} mantissa bits, expected 1..23")
        return plane(rest), {"step": None, "mantissa": mantissa}
    if kind in (BlobFormat.OCTAHEDRAL, BlobFormat.COLOR):
        (bits,), rest = split_header(rest, "<B", name)
        low, high = (4, 16) if kind == BlobFormat.OCTAHEDRAL else (1, 8)
        if not low <= bits <= high:
            raise corrupt(name, f"has {bits} bits per code, expected {low}..{high}")
        return plane(rest), {"bits": bits}
    if kind in (BlobFormat.JPEG, BlobFormat.VIDEO):
        if kind == BlobFormat.JPEG:
            words = _decode_jpeg(rest, height, width, name)
        else:
            colors = video if isinstance(video, VideoColorDecoder) else None
            words = _decode_video(rest, height, width, name, colors)
        if out is None:
            return words, {"bits": 8, "jpeg": True}
        out[...] = words
        return out, {"bits": 8, "jpeg": True}
    return plane(rest), {}


_FORMATS = {
    "id_flags": {BlobFormat.WORDS, BlobFormat.VIDEO_LABELS},
    "depth": {BlobFormat.FLOAT32, BlobFormat.LOG, BlobFormat.VIDEO_LOG},
    "reflected_distance": {BlobFormat.FLOAT32, BlobFormat.LOG, BlobFormat.VIDEO_LOG},
    "normal": {BlobFormat.OCTAHEDRAL, BlobFormat.VIDEO_OCTAHEDRAL},
    "reflection_normal": {BlobFormat.OCTAHEDRAL},
    "exit_direction": {BlobFormat.OCTAHEDRAL},
    "exit_distance": {BlobFormat.FLOAT32, BlobFormat.LOG},
    "refracted_distance": {BlobFormat.FLOAT32, BlobFormat.LOG},
    "refracted_color": {BlobFormat.COLOR, BlobFormat.JPEG, BlobFormat.VIDEO},
    "diffuse_color": {BlobFormat.COLOR, BlobFormat.JPEG, BlobFormat.VIDEO},
    "reflected_color": {BlobFormat.COLOR, BlobFormat.JPEG, BlobFormat.VIDEO},
}


def _decode_jpeg(rest: memoryview, height: int, width: int, name: str) -> NDArray[np.uint32]:
    (length,), rest = split_header(rest, "<I", name)
    if length > len(rest):
        raise corrupt(name, f"declares a {length}-byte JPEG in {len(rest)} bytes")
    try:
        with Image.open(io.BytesIO(rest[:length]), formats=["JPEG"]) as image:
            if image.size != (width, height) or image.mode != "RGB":
                raise corrupt(name, f"is a {image.mode} image of {image.size}, expected RGB")
            codes = np.asarray(image.convert("RGB"), np.uint8)
    except ProtocolError:
        raise
    except Exception as error:  # Pillow raises many types for corrupt images
        raise corrupt(name, f"is not a readable JPEG ({type(error).__name__})") from error
    return _with_exponents(codes, rest[length:], height, width, name)


def _decode_video(
    rest: memoryview, height: int, width: int, name: str, video: VideoColorDecoder | None
) -> NDArray[np.uint32]:
    (intra, x0, y0, length), rest = split_header(rest, "<BHHI", name)
    if intra > 1 or length > len(rest):
        raise corrupt(name, f"declares a {length}-byte H.264 packet in {len(rest)} bytes")
    if video is None:
        raise corrupt(name, "is an H.264 frame, but this decoder keeps no stream")
    codes = video.decode(bytes(rest[:length]), bool(intra), height, width, name, (x0, y0))
    return _with_exponents(codes, rest[length:], height, width, name)


def _with_exponents(
    codes: NDArray[np.uint8], coded: memoryview, height: int, width: int, name: str
) -> NDArray[np.uint32]:
    """Colour words from (H, W, 3) codes and the zstd frame of their exponent bytes."""
    exponents = np.frombuffer(decompress(coded, height * width, name), np.uint8)
    words = np.empty((height, width, 4), np.uint8)
    words[..., :3] = codes
    words[..., 3] = exponents.reshape(height, width)
    plane: NDArray[np.uint32] = words.view(np.uint32)[..., 0]
    return plane


def quantisation_of(decoded: dict[str, tuple[NDArray[np.uint32], dict[str, Any]]]) -> Quantisation:
    normal_bits = decoded["normal"][1]["bits"]
    for name in NORMAL_PLANES[1:]:
        if name in decoded and decoded[name][1]["bits"] != normal_bits:
            raise corrupt(name, "has other bits than normal")
    color = decoded["diffuse_color"][1]
    for name in ("reflected_color", "refracted_color"):
        if name in decoded and decoded[name][1] != color:
            raise corrupt(name, "is coded otherwise than diffuse_color")
    depth = decoded["depth"][1]
    absent: dict[str, Any] = {"step": None, "mantissa": Quantisation().distance_mantissa}
    distance = decoded.get("reflected_distance", (None, absent))[1]
    for name in DISTANCE_PLANES[2:]:
        if name in decoded and decoded[name][1] != distance:
            raise corrupt(name, "is coded otherwise than reflected_distance")
    return Quantisation(
        normal_bits=normal_bits,
        depth_step=depth["step"],
        distance_step=distance["step"],
        color_bits=color["bits"],
        jpeg_colors=bool(color.get("jpeg", False)),
        depth_mantissa=depth.get("mantissa", 23),
        distance_mantissa=distance.get("mantissa", 23),
    )


def _check_plane(
    name: str, plane: NDArray[np.uint32], header: dict[str, Any], objects: int
) -> None:
    """Reject words the warp could not use: reserved bits, ids past the reflectivity table,
    distances that decode to infinities or NaN, colour exponents or codes out of range. A
    reduction or two per plane, so a bad frame costs no more than a good one."""
    if name == "id_flags":
        if int(np.bitwise_or.reduce(plane, axis=None)) & RESERVED_MASK:
            raise corrupt(name, "sets reserved bits")
        if int(np.max(plane & np.uint32(ID_MASK), initial=0)) > objects:
            raise corrupt(name, f"holds object ids beyond the {objects}-entry table")
    elif name in DISTANCE_PLANES:
        _check_distances(plane, header["step"], header.get("mantissa", 23), name)
    elif name in ("normal", "exit_direction") and header["bits"] < 16:
        top = (1 << header["bits"]) - 1
        if int(np.bitwise_or.reduce(plane, axis=None)) & ~(top | top << 16):
            raise corrupt(name, f"codes exceed {header['bits']} bits")
    elif name.endswith("_color"):
        _check_colors(plane, header["bits"], name)


def _check_distances(
    plane: NDArray[np.uint32], step: float | None, mantissa: int, name: str
) -> None:
    if step is None:  # at most the largest finite float32 (sign bit clear), shifted down
        bad = int(plane.max(initial=0)) > (0x7F7FFFFF >> (23 - mantissa))
    else:  # exp(code * step) stays finite and positive in float32
        limit = int(80.0 / step)
        codes = plane.view(np.int32)
        bad = int(codes.max(initial=0)) > limit or int(codes.min(initial=0)) < -limit
    if bad:
        raise corrupt(name, "holds distances that are not finite and positive")


def _check_colors(plane: NDArray[np.uint32], bits: int, name: str) -> None:
    if int(plane.max(initial=0)) >> 24 > MAX_EXPONENT:
        raise corrupt(name, f"has scale exponents above {MAX_EXPONENT}")
    if bits < 8:
        top = (1 << bits) - 1
        if int(np.bitwise_or.reduce(plane, axis=None)) & 0x00FFFFFF & ~(top | top << 8 | top << 16):
            raise corrupt(name, f"codes exceed {bits} bits")
