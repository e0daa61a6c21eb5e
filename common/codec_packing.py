"""Pure packing helpers of the layer codecs: octahedral normals, bit masks, integer grids, zstd.

Conventions: images are row-major (row 0 on top); a *compact* array holds one entry per pixel
where a mask is set, in row-major order (``values[mask]``); every multi-byte number on the
wire is little-endian. Corrupt input to any ``decode_``/``unpack_`` helper raises
``ProtocolError`` with ``INVALID_DATA`` naming the blob, never another exception.

The integer grid coder (``encode_grid``) is the workhorse for depth, distances and normals:
the compact values are scattered into their image positions, pixels outside the mask take the
value of the nearest masked pixel above them in their column (so a masked-out region costs
nothing but its edges), the grid is replaced by its mixed second difference
``x[i, j] - x[i - 1, j] - x[i, j - 1] + x[i - 1, j - 1]`` (zero on planes of constant slope),
all modulo 2**32, zigzag-mapped (as int32) to unsigned, stored in the narrowest of
uint8/16/32, byte-shuffled (all low
bytes, then the next, ...) and zstd-compressed. Decoding is two cumulative sums: exact.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from common.protocol_checks import CloseCode, ProtocolError

ZSTD_LEVEL = 3  # chosen by bench/codec.py: level 9 saves ~10 % at 5x the time
UINT_BY_SIZE = {1: np.uint8, 2: np.uint16, 4: np.uint32}
_COMPRESSOR = zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_checksum=True)


def corrupt(blob: str, problem: str) -> ProtocolError:
    return ProtocolError(f"payload.{blob}: {problem}", CloseCode.INVALID_DATA)


def compress(data: bytes | memoryview) -> bytes:
    """zstd frame with content size and checksum (so corruption is detected)."""
    return _COMPRESSOR.compress(data)


def decompress(data: bytes | memoryview, size: int, blob: str) -> bytes:
    """Inflate a zstd frame that must hold exactly ``size`` bytes."""
    try:
        inflated = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    except zstandard.ZstdError as error:
        raise corrupt(blob, f"bad zstd data ({str(error).splitlines()[0][:60]})") from error
    if len(inflated) != size:
        raise corrupt(blob, f"holds {len(inflated)} bytes, expected {size}")
    return inflated


def split_header(blob: bytes, fmt: str, name: str) -> tuple[tuple[Any, ...], memoryview]:
    """Unpack a ``struct`` header (little-endian ``fmt``) and return it with the rest."""
    size = struct.calcsize("<" + fmt)
    if len(blob) < size:
        raise corrupt(name, f"is {len(blob)} bytes, shorter than its {size}-byte header")
    return struct.unpack_from("<" + fmt, blob), memoryview(blob)[size:]


def octahedral_encode(normals: NDArray[np.floating], bits: int) -> NDArray[np.int32]:
    """(..., 3) vectors -> (..., 2) integer codes in [0, 2**bits - 1] (zero -> +Z); float32
    arithmetic, ample for up to 20 bits."""
    n = np.array(normals, np.float32)
    l1 = np.abs(n).sum(axis=-1, keepdims=True)
    n /= np.where(l1 > 0.0, l1, np.float32(1.0))  # a zero vector stays 0: codes of +Z
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    one = np.float32(1.0)
    u = np.where(z < 0.0, (one - np.abs(y)) * np.where(x >= 0.0, one, -one), x)
    v = np.where(z < 0.0, (one - np.abs(x)) * np.where(y >= 0.0, one, -one), y)
    top = np.float32((1 << bits) - 1)
    uv = np.stack([u, v], axis=-1).astype(np.float32)
    codes: NDArray[np.int32] = np.rint((uv * np.float32(0.5) + np.float32(0.5)) * top).astype(
        np.int32
    )
    return codes


def octahedral_decode(codes: NDArray[np.integer], bits: int) -> NDArray[np.float32]:
    """(..., 2) codes from ``octahedral_encode`` -> (..., 3) unit float32 vectors."""
    uv = np.asarray(codes, np.float32) * np.float32(2.0 / ((1 << bits) - 1)) - np.float32(1.0)
    u, v = uv[..., 0], uv[..., 1]
    z = np.float32(1.0) - np.abs(u) - np.abs(v)
    fold = np.maximum(-z, np.float32(0.0))
    u = u - np.where(u >= 0.0, fold, -fold)
    v = v - np.where(v >= 0.0, fold, -fold)
    n = np.stack([u, v, z], axis=-1)
    unit: NDArray[np.float32] = n / np.sqrt(np.einsum("...i,...i->...", n, n))[..., None]
    return unit


def pack_bits(mask: NDArray[np.bool_]) -> bytes:
    """Booleans, row-major, 8 per byte, first pixel in the high bit (``np.packbits``)."""
    return compress(np.packbits(mask.ravel()).tobytes())


def unpack_bits(blob: bytes | memoryview, count: int, name: str) -> NDArray[np.bool_]:
    data = decompress(blob, (count + 7) // 8, name)
    bits = np.unpackbits(np.frombuffer(data, np.uint8), count=count)
    return bits.astype(np.bool_)


def zigzag(values: NDArray[np.uint32]) -> NDArray[np.uint32]:
    """Residuals read as int32: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ... (small stays small)."""
    signed = values.view(np.int32)
    return ((signed << 1) ^ (signed >> 31)).view(np.uint32)


def unzigzag(values: NDArray[np.uint32]) -> NDArray[np.uint32]:
    decoded: NDArray[np.uint32] = (values >> np.uint32(1)) ^ (
        np.uint32(0) - (values & np.uint32(1))
    )
    return decoded


def shuffle_bytes(values: NDArray[np.unsignedinteger]) -> bytes:
    """Byte planes of a flat array: every element's byte 0, then byte 1, ... (little-endian)."""
    flat = np.ascontiguousarray(values.ravel(), values.dtype.newbyteorder("<"))
    return np.ascontiguousarray(flat.view(np.uint8).reshape(-1, flat.itemsize).T).tobytes()


def unshuffle_bytes(data: bytes, itemsize: int) -> NDArray[np.uint32]:
    planes = np.frombuffer(data, np.uint8).reshape(itemsize, -1)
    if itemsize == 1:
        widened: NDArray[np.uint32] = planes[0].astype(np.uint32)
        return widened
    dtype = np.dtype(UINT_BY_SIZE[itemsize]).newbyteorder("<")
    values: NDArray[np.uint32] = np.ascontiguousarray(planes.T).view(dtype).ravel()
    return values.astype(np.uint32)


def column_fill(grid: NDArray[np.integer], mask: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """(C, H, W) grid where pixels outside ``mask`` copy the nearest masked pixel above (or 0)."""
    height, width = mask.shape
    source = np.where(mask, np.arange(height, dtype=np.int32)[:, None], -1)
    np.maximum.accumulate(source, axis=0, out=source)
    flat = (np.maximum(source, 0) * width + np.arange(width, dtype=np.int32)).ravel()
    filled = grid.reshape(grid.shape[0], -1)[:, flat].reshape(grid.shape).astype(np.uint32)
    filled[:, source < 0] = 0
    return filled


def second_difference(grid: NDArray[np.uint32]) -> NDArray[np.uint32]:
    """Mixed second difference along the last two axes, modulo 2**32 (outside the grid: 0)."""
    rows = np.diff(grid, axis=-2, prepend=np.uint32(0))
    return np.diff(rows, axis=-1, prepend=np.uint32(0))


def integrate(residuals: NDArray[np.uint32]) -> NDArray[np.uint32]:
    """Inverse of ``second_difference`` (cumulative sums wrap modulo 2**32 as well)."""
    rows = np.cumsum(residuals, axis=-2, dtype=np.uint32)
    return np.cumsum(rows, axis=-1, dtype=np.uint32, out=rows)


def encode_grid(grid: NDArray[np.uint32], mask: NDArray[np.bool_]) -> bytes:
    """(C, H, W) 32-bit values, of which only those at ``mask`` matter -> blob: header
    (itemsize u8, channels u8) and zstd of the shuffled residuals. Signed values travel as
    their two's complement (``.view(np.uint32)``)."""
    residuals = zigzag(second_difference(column_fill(grid, mask)))
    top = int(residuals.max()) if residuals.size else 0
    itemsize = next(size for size in (1, 2, 4) if top < 1 << (8 * size))
    body = shuffle_bytes(residuals.astype(UINT_BY_SIZE[itemsize]))
    return struct.pack("<BB", itemsize, grid.shape[0]) + compress(body)


def decode_grid(
    blob: bytes | memoryview, mask: NDArray[np.bool_], channels: int, name: str
) -> NDArray[np.uint32]:
    """Blob from ``encode_grid`` -> the (C, H, W) grid; pixels outside ``mask`` hold filler."""
    (itemsize, stored_channels), body = split_header(bytes(blob), "BB", name)
    if itemsize not in (1, 2, 4) or stored_channels != channels:
        raise corrupt(name, f"has item size {itemsize} and {stored_channels} channel(s)")
    data = decompress(body, itemsize * channels * mask.size, name)
    residuals = unzigzag(unshuffle_bytes(data, int(itemsize))).reshape(channels, *mask.shape)
    return integrate(residuals)
