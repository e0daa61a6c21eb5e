"""Entropy coding of one plane of 32-bit words: prediction, zigzag, byte shuffle, zstd.

A *plane* is an (H, W) array of uint32 words, row-major, one word per pixel (the server's
GPU writes them, ``rwarp.common.packed_frame``). A word holds 1, 2 or 4 *fields* of 32, 16 or 8
bits (little-endian: field 0 in the low bits). Coding one plane (docs/protocol.md, "Planes"):

1. prediction per field, modulo the field's width: ``NONE`` keeps the values, ``LEFT``
   subtracts the pixel to the left, ``GRADIENT`` the mixed second difference
   ``x[i][j] - x[i-1][j] - x[i][j-1] + x[i-1][j-1]`` (zero on planes of constant slope);
   pixels outside the image count as 0;
2. zigzag (after a prediction): residual ``r`` read as signed -> ``(r << 1) xor (r >> bits-1)``;
3. bytes: *shuffled* -- every word's byte 0, then every word's byte 1, ... (so each field's
   low bytes sit together) -- or the words as they are, little-endian;
4. one zstd frame (content size and checksum included).

Decoding inverts each step and writes the words where the caller wants them (a strided view
of an interleaved array is fine). All steps are a handful of numpy passes over contiguous
arrays.
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from rwarp.common.protocol_checks import CloseCode, ProtocolError

if sys.byteorder != "little":  # the wire is little-endian and words are viewed in place
    raise ImportError("rwarp's frame codec needs a little-endian machine")

UINT_BY_SIZE: dict[int, Any] = {1: np.uint8, 2: np.uint16, 4: np.uint32}
INT_BY_SIZE: dict[int, Any] = {1: np.int8, 2: np.int16, 4: np.int32}
PLANE_HEADER = "<BBB"  # fields per word, predictor, shuffled


class Predictor(IntEnum):
    NONE = 0
    LEFT = 1
    GRADIENT = 2


@dataclass(frozen=True)
class PlaneCoding:
    """How the encoder codes a plane; the first three fields travel in the plane header."""

    fields: int = 1  # 1, 2 or 4 fields per word
    predictor: Predictor = Predictor.GRADIENT
    shuffle: bool = True
    level: int = 3  # zstd level (the decoder does not need it)


Words = NDArray[np.uint32]


def corrupt(blob: str, problem: str) -> ProtocolError:
    return ProtocolError(f"payload.{blob}: {problem}", CloseCode.INVALID_DATA)


def encode_plane(words: Words, coding: PlaneCoding) -> bytes:
    """The plane header and the zstd frame of one (H, W) uint32 plane."""
    if coding.fields not in UINT_BY_SIZE:
        raise ValueError(f"fields must be 1, 2 or 4, got {coding.fields}")
    fields = _split_fields(np.ascontiguousarray(words, np.uint32), coding.fields)
    residual = _predict(fields, coding.predictor)
    if coding.predictor != Predictor.NONE:
        _zigzag(residual)
    data = _shuffle(residual) if coding.shuffle else _join_fields(residual)
    header = struct.pack(PLANE_HEADER, coding.fields, coding.predictor, int(coding.shuffle))
    compressor = zstandard.ZstdCompressor(level=coding.level, write_checksum=True)
    return header + compressor.compress(data.data)


class PlaneScratch:
    """Working memory of one plane decoder, reused from frame to frame (fresh pages cost a
    quarter of a plane's decode time at 720p). Not for two threads at once."""

    def __init__(self) -> None:
        self._arrays: dict[tuple[str, tuple[int, ...], str], NDArray[Any]] = {}

    def array(self, role: str, shape: tuple[int, ...], dtype: Any) -> NDArray[Any]:
        key = (role, shape, np.dtype(dtype).str)
        array = self._arrays.get(key)
        if array is None:
            self._arrays = {k: v for k, v in self._arrays.items() if k[0] != role}
            array = self._arrays[key] = np.empty(shape, dtype)
        return array


def decode_plane(
    body: bytes | memoryview,
    height: int,
    width: int,
    name: str,
    out: Words | None = None,
    scratch: PlaneScratch | None = None,
) -> Words:
    """Inverse of ``encode_plane``: the (H, W) uint32 words (written into ``out`` when given,
    which may be a strided view); ``ProtocolError`` naming ``name`` for anything malformed
    (header, zstd frame, size)."""
    (fields, predictor, shuffled), data = split_header(body, PLANE_HEADER, name)
    if fields not in UINT_BY_SIZE or predictor not in Predictor.__members__.values():
        raise corrupt(name, f"has fields {fields} and predictor {predictor}")
    if shuffled not in (0, 1):
        raise corrupt(name, f"has shuffle flag {shuffled}")
    scratch = scratch or PlaneScratch()
    pixels = height * width
    raw = scratch.array("raw", (4 * pixels,), np.uint8)
    decompress_into(data, raw, name)
    size = 4 // fields
    if shuffled:
        planes = raw.reshape(4, pixels)
        split = scratch.array("split", (fields, pixels, size), np.uint8)
        for byte in range(4):  # word byte 4c + b is byte b of field c
            split[byte // size, :, byte % size] = planes[byte]
        residual = split.view(UINT_BY_SIZE[size]).reshape(fields, height, width)
    elif fields == 1:
        residual = raw.view(np.uint32).reshape(1, height, width)
    else:
        residual = _split_fields(raw.view(np.uint32).reshape(height, width), fields)
    if predictor != Predictor.NONE:
        _unzigzag(residual, scratch.array("low", residual.shape, residual.dtype))
        np.cumsum(residual, axis=-1, dtype=residual.dtype, out=residual)
    if fields == 1:
        target = np.empty((height, width), np.uint32) if out is None else out
        rows = residual[0]
        if predictor == Predictor.GRADIENT:
            _integrate_rows(rows, target)
        else:
            target[...] = rows
        return target
    if predictor == Predictor.GRADIENT:
        for field in residual:
            _integrate_rows(field, field)
    words = _join_fields_to_words(residual)
    if out is None:
        return words.copy()
    out[...] = words
    return out


def _integrate_rows(differences: NDArray[Any], out: NDArray[Any]) -> None:
    """``out[i] = out[i - 1] + differences[i]`` down the rows (``out`` may be a strided view
    or ``differences`` itself). One call per row: numpy's cumulative sum down a column
    strides through memory and is three times slower (720 rows: 1.4 ms against 4.5 ms)."""
    out[0] = differences[0]
    for row in range(1, differences.shape[0]):
        np.add(differences[row], out[row - 1], out=out[row])


def split_header(
    blob: bytes | memoryview, fmt: str, name: str
) -> tuple[tuple[Any, ...], memoryview]:
    """Unpack a little-endian ``struct`` header and return it with the rest of the blob."""
    size = struct.calcsize(fmt)
    if len(blob) < size:
        raise corrupt(name, f"is {len(blob)} bytes, shorter than its {size}-byte header")
    return struct.unpack_from(fmt, blob), memoryview(blob)[size:]


def compress(data: bytes | memoryview, level: int = 3) -> bytes:
    return zstandard.ZstdCompressor(level=level, write_checksum=True).compress(data)


def decompress(data: bytes | memoryview, size: int, name: str) -> bytes:
    """Inflate one zstd frame that must hold exactly ``size`` bytes and nothing after it."""
    out = np.empty(size, np.uint8)
    decompress_into(data, out, name)
    return out.tobytes()


def decompress_into(data: bytes | memoryview, out: NDArray[np.uint8], name: str) -> None:
    """Inflate one zstd frame into ``out``, which it must fill exactly; the frame must end
    the blob (checked by walking its block headers) and its checksum must match."""
    size = out.size
    try:
        params = zstandard.get_frame_parameters(data)
    except zstandard.ZstdError as error:
        raise corrupt(name, f"bad zstd data ({_first_line(error)})") from error
    if params.content_size != size:
        raise corrupt(name, f"declares {params.content_size} bytes, expected {size}")
    length = _frame_length(data, params.has_checksum, name)
    if length > len(data):
        raise corrupt(name, "ends inside its zstd frame")
    if length < len(data):
        raise corrupt(name, f"has {len(data) - length} bytes after its zstd frame")
    try:
        with zstandard.ZstdDecompressor().stream_reader(data) as reader:
            filled = reader.readinto(out)
    except zstandard.ZstdError as error:
        raise corrupt(name, f"bad zstd data ({_first_line(error)})") from error
    if filled != size:
        raise corrupt(name, f"holds {filled} bytes, expected {size}")


def _frame_length(data: bytes | memoryview, has_checksum: bool, name: str) -> int:
    """Bytes of the zstd frame at the start of ``data``: its header, blocks and checksum
    (RFC 8878 section 3.1.1)."""
    view = memoryview(data)
    position = zstandard.frame_header_size(view)
    while True:
        if position + 3 > len(view):
            raise corrupt(name, "ends inside its zstd frame")
        header = view[position] | view[position + 1] << 8 | view[position + 2] << 16
        kind, block_size = (header >> 1) & 3, header >> 3
        if kind == 3:
            raise corrupt(name, "has a reserved zstd block type")
        position += 3 + (1 if kind == 1 else block_size)  # RLE blocks carry one byte
        if header & 1:
            return position + (4 if has_checksum else 0)


def _first_line(error: Exception) -> str:
    return str(error).splitlines()[0][:60] if str(error) else type(error).__name__


def _split_fields(words: Words, fields: int, copy: bool = False) -> NDArray[Any]:
    """(H, W) words -> (fields, H, W) contiguous field values (a view for one field)."""
    if fields == 1:
        return words[None].copy() if copy else words[None]
    height, width = words.shape
    values = words.view(UINT_BY_SIZE[4 // fields]).reshape(height, width, fields)
    return np.ascontiguousarray(np.moveaxis(values, -1, 0))


def _join_fields(fields: NDArray[Any]) -> Words:
    """Field values (fields, H, W) as words in pixel order (a buffer zstd reads as is)."""
    return np.ascontiguousarray(_join_fields_to_words(fields))


def _shuffle(fields: NDArray[Any]) -> NDArray[np.uint8]:
    """Field values (fields, H, W) -> the four byte planes, word byte 0 first."""
    count, size = fields.shape[0], fields.itemsize
    pixels = fields[0].size
    planes = np.empty((4, pixels), np.uint8)
    for field in range(count):
        as_bytes = fields[field].reshape(-1).view(np.uint8).reshape(pixels, size)
        for byte in range(size):
            planes[field * size + byte] = as_bytes[:, byte]
    return planes


def _join_fields_to_words(fields: NDArray[Any]) -> Words:
    if fields.shape[0] == 1:
        words: Words = fields[0].view(np.uint32)
        return words
    interleaved = np.ascontiguousarray(np.moveaxis(fields, 0, -1))
    joined: Words = interleaved.view(np.uint32)[..., 0]
    return joined


def _predict(fields: NDArray[Any], predictor: Predictor) -> NDArray[Any]:
    if predictor == Predictor.NONE:
        return fields
    source = fields
    if predictor == Predictor.GRADIENT:
        source = np.empty_like(fields)
        source[:, 0] = fields[:, 0]
        np.subtract(fields[:, 1:], fields[:, :-1], out=source[:, 1:])
    residual = np.empty_like(fields)
    residual[..., 0] = source[..., 0]
    np.subtract(source[..., 1:], source[..., :-1], out=residual[..., 1:])
    return residual


def _zigzag(values: NDArray[Any]) -> None:
    """In place: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ... (per field width)."""
    bits = 8 * values.itemsize
    sign = values.view(INT_BY_SIZE[values.itemsize]) >> (bits - 1)
    np.left_shift(values, 1, out=values)
    np.bitwise_xor(values, sign.view(values.dtype), out=values)


def _unzigzag(values: NDArray[Any], low: NDArray[Any]) -> None:
    """In place, ``low`` a scratch array of the same shape and type."""
    np.bitwise_and(values, values.dtype.type(1), out=low)
    np.right_shift(values, 1, out=values)
    signed = low.view(INT_BY_SIZE[values.itemsize])
    np.negative(signed, out=signed)
    np.bitwise_xor(values, low, out=values)
