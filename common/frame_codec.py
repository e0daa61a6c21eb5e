"""The frame codec: a ``PackedFrame`` <-> the blobs of a ``Frame`` payload (``EncodedLayers``).

The server's GPU has already quantised everything into words (``common.packed_frame``);
what is left for the CPU is entropy coding, one blob per plane (``common.plane_coding``),
run on a small thread pool (numpy's loops, zstd and Pillow let go of the interpreter lock).
``docs/protocol.md`` documents every blob byte by byte. Two codecs:

* ``lossless``: depth and reflected distance as float32 with 20 and 16 mantissa bits,
  normals as 16-bit octahedral codes, colours as 8-bit codes with a power-of-two scale per
  pixel (lossless up to this stated quantisation, with the bounds of docs/protocol.md);
* ``lossy``: depth and distance as codes of their logarithm, 10-bit normals, colours as
  JPEG at the session's quality (the scale exponents beside it, losslessly).

The decoder checks what it reads (sizes, zstd frames, ids against the reflectivity table,
positive finite distances where they are used) and raises ``ProtocolError`` with
``INVALID_DATA`` naming the blob; it never hands on words the warp could not use.
"""

from __future__ import annotations

import io
import os
import struct
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from common.codec_format import CODECS, EncodedLayers
from common.packed_frame import (
    CORE_PLANES,
    ESCAPED_BIT,
    ID_MASK,
    MAX_EXPONENT,
    MAX_OBJECTS,
    PLANE_NAMES,
    REFLECTION_PLANES,
    REFLECTIVE_BIT,
    RESERVED_MASK,
    PackedFrame,
    Quantisation,
)
from common.plane_coding import (
    PlaneCoding,
    PlaneScratch,
    Predictor,
    compress,
    corrupt,
    decode_plane,
    decompress,
    encode_plane,
    split_header,
)
from common.protocol_checks import ProtocolError

BLOB_NAMES = ("reflectivity", *PLANE_NAMES)
ZSTD_LEVEL = 1  # level 3 is 2 % smaller and 20 % slower at 720p (bench/codec.py)


class BlobFormat(IntEnum):
    """First byte of every blob: how the rest is laid out (see docs/protocol.md)."""

    WORDS = 1
    FLOAT32 = 2
    LOG = 3
    OCTAHEDRAL = 4
    COLOR = 5
    JPEG = 6
    TABLE = 7


# How each plane is coded (measured in bench/codec.py: colours compress best as whole words
# in pixel order after a left difference, distances and normals as shuffled gradients, ids
# as they are; predicting the two 16-bit normal codes apart saves 15 % of their bytes but
# takes three times as long to decode).
PLANE_CODING = {
    "id_flags": PlaneCoding(1, Predictor.NONE, shuffle=True, level=ZSTD_LEVEL),
    "depth": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
    "normal": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
    "reflection_normal": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
    "diffuse_color": PlaneCoding(1, Predictor.LEFT, shuffle=False, level=ZSTD_LEVEL),
    "reflected_color": PlaneCoding(1, Predictor.LEFT, shuffle=False, level=ZSTD_LEVEL),
    "reflected_distance": PlaneCoding(1, Predictor.GRADIENT, shuffle=True, level=ZSTD_LEVEL),
}
# The lossy codec is for thin links: it spends more time for fewer bytes (bench/codec.py:
# level 5 and the normal codes predicted apart save 20 % of its bytes).
LOSSY_CODING = {
    **{name: replace(coding, level=5) for name, coding in PLANE_CODING.items()},
    "normal": PlaneCoding(2, Predictor.GRADIENT, shuffle=True, level=5),
    "reflection_normal": PlaneCoding(2, Predictor.GRADIENT, shuffle=True, level=5),
}
# Lossy planes whose pixels outside the ones read are filled from above before coding (the
# warp never reads them; a hard edge to 0 costs bytes): masks by plane, from the id flags.
FILLED = {"reflected_distance": "hits", "reflected_color": "reflective"}
_POOL = ThreadPoolExecutor(max(2, min(4, os.cpu_count() or 2)), thread_name_prefix="codec")


def encode_frame(
    frame: PackedFrame,
    codec: str = "lossless",
    quality: int = 90,
    coding: dict[str, PlaneCoding] | None = None,
) -> EncodedLayers:
    """Entropy-code ``frame`` (its words already quantised for ``codec``); ``coding``
    overrides the per-plane choices (benchmarks)."""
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
    jobs: dict[str, Future[bytes]] = {
        name: _POOL.submit(_encode_blob, name, frame, codings[name], quality) for name in names
    }
    blobs = {"reflectivity": _encode_table(frame.reflectivity)}
    blobs.update({name: job.result() for name, job in jobs.items()})
    return EncodedLayers(frame.width, frame.height, codec, blobs)


def _filled(frame: PackedFrame) -> PackedFrame:
    """``frame`` with the planes of ``FILLED`` filled down their columns outside their masks."""
    id_flags = frame.planes["id_flags"]
    reflective = (id_flags & np.uint32(REFLECTIVE_BIT)) != 0
    masks = {"reflective": reflective, "hits": reflective & (id_flags < np.uint32(ESCAPED_BIT))}
    planes = dict(frame.planes)
    for name, mask in FILLED.items():
        if name in planes:
            planes[name] = fill_down(planes[name], masks[mask])
    return replace(frame, planes=planes)


def fill_down(words: NDArray[np.uint32], keep: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """A copy of ``words`` where every pixel outside ``keep`` repeats the pixel above it
    (row 0 keeps its words): constant runs down a column cost the gradient nothing."""
    out = words.copy()
    for row in range(1, words.shape[0]):
        np.copyto(out[row], out[row - 1], where=~keep[row])
    return out


def _encode_blob(name: str, frame: PackedFrame, coding: PlaneCoding, quality: int) -> bytes:
    plane, q = frame.planes[name], frame.quantisation
    if name in ("depth", "reflected_distance"):
        step = q.depth_step if name == "depth" else q.distance_step
        if step is None:
            mantissa = q.depth_mantissa if name == "depth" else q.distance_mantissa
            return struct.pack("<BB", BlobFormat.FLOAT32, mantissa) + encode_plane(plane, coding)
        return struct.pack("<Bd", BlobFormat.LOG, step) + encode_plane(plane, coding)
    if name in ("normal", "reflection_normal"):
        return struct.pack("<BB", BlobFormat.OCTAHEDRAL, q.normal_bits) + encode_plane(
            plane, coding
        )
    if name.endswith("_color"):
        if q.jpeg_colors:
            return _encode_jpeg(plane, quality)
        return struct.pack("<BB", BlobFormat.COLOR, q.color_bits) + encode_plane(plane, coding)
    return bytes([BlobFormat.WORDS]) + encode_plane(plane, coding)


def _encode_table(table: NDArray[np.float32]) -> bytes:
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


class FrameDecoder:
    """Decodes one frame after another, reusing its working memory (one decode at a time)."""

    def __init__(self) -> None:
        self._scratch = {name: PlaneScratch() for name in PLANE_NAMES}
        self._lock = threading.Lock()

    def decode(
        self, encoded: EncodedLayers, out: Mapping[str, NDArray[np.uint32]] | None = None
    ) -> PackedFrame:
        """The planes of a ``Frame`` payload, written into ``out[name]`` where given ((H, W)
        uint32 arrays, strided views allowed), else into fresh arrays.

        Raises ``ProtocolError`` (``INVALID_DATA``) naming the blob for missing, unknown,
        truncated, oversized or corrupt blobs and for words the warp could not use.
        """
        with self._lock:
            return self._decode(encoded, out or {})

    def _decode(self, encoded: EncodedLayers, out: Mapping[str, NDArray[np.uint32]]) -> PackedFrame:
        width, height, blobs = encoded.width, encoded.height, encoded.layers
        unknown = sorted(set(blobs) - set(BLOB_NAMES))
        if unknown:
            raise corrupt(unknown[0], "is not a blob of this protocol version")
        missing = [name for name in ("reflectivity", *CORE_PLANES) if name not in blobs]
        if missing:
            raise corrupt(missing[0], "is missing")
        table = _decode_table(blobs["reflectivity"])
        reflects = bool(np.any(table > 0.0))
        for name in REFLECTION_PLANES:
            if reflects and name not in blobs:
                raise corrupt(name, "is missing although objects reflect")
            if not reflects and name in blobs:
                raise corrupt(name, "is sent although no object reflects")
        jobs = {
            name: _POOL.submit(
                _decode_checked,
                name,
                blobs[name],
                height,
                width,
                out.get(name),
                self._scratch[name],
                len(table),
            )
            for name in PLANE_NAMES
            if name in blobs
        }
        decoded = {name: job.result() for name, job in jobs.items()}  # re-raises ProtocolError
        planes = {name: plane for name, (plane, _) in decoded.items()}
        return PackedFrame(width, height, planes, table, _quantisation(decoded))


def decode_frame(encoded: EncodedLayers) -> PackedFrame:
    """``FrameDecoder().decode(encoded)``: one frame into fresh arrays."""
    return FrameDecoder().decode(encoded)


def _decode_table(blob: bytes) -> NDArray[np.float32]:
    (kind, count), rest = split_header(blob, "<BI", "reflectivity")
    if kind != BlobFormat.TABLE:
        raise corrupt("reflectivity", f"has format {kind}, expected {BlobFormat.TABLE}")
    if not 1 <= count <= MAX_OBJECTS or len(rest) != 4 * count:
        raise corrupt("reflectivity", f"has a table of {count} entries in {len(rest)} bytes")
    table = np.frombuffer(rest, "<f4").astype(np.float32)
    if not np.all((table >= 0.0) & (table <= 1.0)):
        raise corrupt("reflectivity", "values must be in [0, 1]")
    return table


def _decode_checked(
    name: str,
    blob: bytes,
    height: int,
    width: int,
    out: NDArray[np.uint32] | None,
    scratch: PlaneScratch,
    objects: int,
) -> tuple[NDArray[np.uint32], dict[str, Any]]:
    """``_decode_blob`` followed by the checks of its plane (on the same pool thread)."""
    plane, header = _decode_blob(name, blob, height, width, out, scratch)
    _check_plane(name, plane, header, objects)
    return plane, header


def _decode_blob(
    name: str,
    blob: bytes,
    height: int,
    width: int,
    out: NDArray[np.uint32] | None,
    scratch: PlaneScratch,
) -> tuple[NDArray[np.uint32], dict[str, Any]]:
    """The plane of one blob and what its header says about the quantisation."""

    def plane(body: memoryview) -> NDArray[np.uint32]:
        return decode_plane(body, height, width, name, out, scratch)

    (kind,), rest = split_header(blob, "<B", name)
    expected = _FORMATS[name]
    if kind not in expected:
        raise corrupt(name, f"has format {kind}, expected one of {sorted(expected)}")
    if kind == BlobFormat.LOG:
        (step,), rest = split_header(rest, "<d", name)
        if not (np.isfinite(step) and 1e-7 <= step <= 1.0):
            raise corrupt(name, f"has log step {step}")
        return plane(rest), {"step": step}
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
    if kind == BlobFormat.JPEG:
        words = _decode_jpeg(rest, height, width, name)
        if out is None:
            return words, {"bits": 8, "jpeg": True}
        out[...] = words
        return out, {"bits": 8, "jpeg": True}
    return plane(rest), {}


_FORMATS = {
    "id_flags": {BlobFormat.WORDS},
    "depth": {BlobFormat.FLOAT32, BlobFormat.LOG},
    "reflected_distance": {BlobFormat.FLOAT32, BlobFormat.LOG},
    "normal": {BlobFormat.OCTAHEDRAL},
    "reflection_normal": {BlobFormat.OCTAHEDRAL},
    "diffuse_color": {BlobFormat.COLOR, BlobFormat.JPEG},
    "reflected_color": {BlobFormat.COLOR, BlobFormat.JPEG},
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
    exponents = np.frombuffer(decompress(rest[length:], height * width, name), np.uint8)
    words = np.empty((height, width, 4), np.uint8)
    words[..., :3] = codes
    words[..., 3] = exponents.reshape(height, width)
    plane: NDArray[np.uint32] = words.view(np.uint32)[..., 0]
    return plane


def _quantisation(decoded: dict[str, tuple[NDArray[np.uint32], dict[str, Any]]]) -> Quantisation:
    normal_bits = decoded["normal"][1]["bits"]
    if "reflection_normal" in decoded and decoded["reflection_normal"][1]["bits"] != normal_bits:
        raise corrupt("reflection_normal", "has other bits than normal")
    color = decoded["diffuse_color"][1]
    if "reflected_color" in decoded and decoded["reflected_color"][1] != color:
        raise corrupt("reflected_color", "is coded otherwise than diffuse_color")
    depth = decoded["depth"][1]
    absent: dict[str, Any] = {"step": None, "mantissa": Quantisation().distance_mantissa}
    distance = decoded.get("reflected_distance", (None, absent))[1]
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
    elif name in ("depth", "reflected_distance"):
        _check_distances(plane, header["step"], header.get("mantissa", 23), name)
    elif name == "normal" and header["bits"] < 16:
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
