"""The blobs of an encoded frame, one pair of functions per blob format.

Every blob starts with a ``BlobFormat`` byte and a little-endian ``struct`` header; the byte
layout of each format is in docs/protocol.md. Decoders raise ``ProtocolError``
(``INVALID_DATA``) naming the blob for anything they cannot read.
"""

from __future__ import annotations

import io
import struct
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from common.codec_packing import (
    column_fill,
    compress,
    corrupt,
    decode_grid,
    decompress,
    encode_grid,
    pack_bits,
    split_header,
    unpack_bits,
)
from common.protocol_checks import ProtocolError


class BlobFormat(IntEnum):
    """First byte of every blob: how the rest is laid out (see docs/protocol.md)."""

    BITS = 1
    IDS = 2
    PALETTE = 3
    FIXED16 = 4
    RGB8 = 5
    JPEG = 6
    FLOAT32_GRID = 7
    LOG_GRID = 8
    OCTAHEDRAL_GRID = 9


def codes_outside(codes: NDArray[np.integer], bits: int, mask: NDArray[np.bool_]) -> bool:
    """Whether any code at ``mask`` leaves [0, 2**bits - 1]; codes are (H, W, 2)."""
    bad = (codes < 0) | (codes >= 1 << bits)
    return bool(np.any(bad.any(axis=-1) & mask))


def encode_bits(mask: NDArray[np.bool_]) -> bytes:
    return bytes([BlobFormat.BITS]) + pack_bits(mask)


def decode_bits(blob: bytes, count: int, name: str) -> NDArray[np.bool_]:
    (kind,), body = split_header(blob, "B", name)
    if kind != BlobFormat.BITS:
        raise corrupt(name, f"has format {kind}, expected {BlobFormat.BITS}")
    return unpack_bits(body, count, name)


def encode_ids(object_id: NDArray[np.int32]) -> bytes:
    """``object_id + 1`` (0 = background) in the narrowest of uint8/16/32."""
    shifted = object_id.astype(np.int64) + 1
    top = int(shifted.max(initial=0))
    itemsize = 1 if top < 1 << 8 else 2 if top < 1 << 16 else 4
    data = shifted.astype(f"<u{itemsize}").tobytes()
    return struct.pack("<BB", BlobFormat.IDS, itemsize) + compress(data)


def decode_ids(blob: bytes, shape: tuple[int, int]) -> NDArray[np.int32]:
    (kind, itemsize), body = split_header(blob, "BB", "object_id")
    if kind != BlobFormat.IDS or itemsize not in (1, 2, 4):
        raise corrupt("object_id", f"has format {kind} with item size {itemsize}")
    data = decompress(body, itemsize * shape[0] * shape[1], "object_id")
    shifted = np.frombuffer(data, f"<u{itemsize}").astype(np.int64).reshape(shape)
    if shifted.max(initial=0) > np.iinfo(np.int32).max:
        raise corrupt("object_id", "holds ids beyond int32")
    return (shifted - 1).astype(np.int32)


def encode_reflectivity(reflectivity: NDArray[np.float32]) -> bytes:
    """A palette of the distinct values (exact) when there are at most 256, else 16-bit codes."""
    palette = _small_palette(reflectivity)
    if palette is not None:
        index = np.searchsorted(palette, reflectivity).astype(np.uint8)
        header = struct.pack("<BH", BlobFormat.PALETTE, len(palette))
        return header + palette.astype("<f4").tobytes() + compress(index.tobytes())
    codes = np.rint(np.clip(reflectivity, 0.0, 1.0) * 65535.0)
    codes = np.where(reflectivity > 0.0, np.maximum(codes, 1.0), 0.0).astype("<u2")
    return bytes([BlobFormat.FIXED16]) + compress(codes.tobytes())


def _small_palette(values: NDArray[np.float32]) -> NDArray[np.float32] | None:
    """The sorted distinct values if at most 256 (a subsample's values, checked, usually are)."""
    guess = np.unique(values.ravel()[:: max(1, values.size // 4096)])
    if len(guess) <= 256:
        index = np.minimum(np.searchsorted(guess, values), len(guess) - 1)
        if np.array_equal(guess[index], values):
            return guess
    palette = np.unique(values)
    return palette if len(palette) <= 256 else None


def decode_reflectivity(blob: bytes, shape: tuple[int, int]) -> NDArray[np.float32]:
    pixels = shape[0] * shape[1]
    (kind,), _ = split_header(blob, "B", "reflectivity")
    if kind == BlobFormat.FIXED16:
        data = decompress(memoryview(blob)[1:], 2 * pixels, "reflectivity")
        codes = np.frombuffer(data, "<u2").astype(np.float32)
        return (codes / np.float32(65535.0)).reshape(shape)
    if kind != BlobFormat.PALETTE:
        raise corrupt("reflectivity", f"has unknown format {kind}")
    (_, count), rest = split_header(blob, "BH", "reflectivity")
    if not 1 <= count <= 256 or len(rest) < 4 * count:
        raise corrupt("reflectivity", f"has a palette of {count} entries in {len(rest)} bytes")
    palette = np.frombuffer(rest[: 4 * count], "<f4").astype(np.float32)
    if not np.all((palette >= 0.0) & (palette <= 1.0)):
        raise corrupt("reflectivity", "palette values must be in [0, 1]")
    index = np.frombuffer(decompress(rest[4 * count :], pixels, "reflectivity"), np.uint8)
    if index.max(initial=0) >= count:
        raise corrupt("reflectivity", "indexes past its palette")
    return palette[index].reshape(shape)


def encode_colors(
    color: NDArray[np.float32],
    mask: NDArray[np.bool_] | None,
    image: bool,
    quality: int,
) -> bytes:
    """8-bit codes ``round(c / scale * 255)`` with ``scale = max(1, max(c))`` (clipped at 0)."""
    values = color if mask is None else color[mask]
    scale = np.float32(max(1.0, float(values.max(initial=0.0))))
    codes = np.rint(np.clip(color, 0.0, scale) * (255.0 / scale)).astype(np.uint8)
    if not image:
        compact = codes if mask is None else codes[mask]
        return struct.pack("<Bf", BlobFormat.RGB8, scale) + compress(compact.tobytes())
    if mask is not None:  # pixels outside the mask repeat the one above: cheap for JPEG
        grid = np.moveaxis(codes, -1, 0).astype(np.int64)
        codes = np.moveaxis(column_fill(grid, mask), 0, -1).astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(codes, "RGB").save(out, "JPEG", quality=quality, subsampling=2, optimize=True)
    return struct.pack("<Bf", BlobFormat.JPEG, scale) + out.getvalue()


def decode_colors(
    blob: bytes, mask: NDArray[np.bool_] | None, shape: tuple[int, int], name: str
) -> NDArray[np.float32]:
    """Full (H, W, 3) image, or the compact (N, 3) colours at ``mask``."""
    (kind, scale), body = split_header(blob, "Bf", name)
    if not (np.isfinite(scale) and 1.0 <= scale <= 1e30):
        raise corrupt(name, f"has colour scale {scale}")
    count = shape[0] * shape[1] if mask is None else int(mask.sum())
    codes: NDArray[np.uint8]
    if kind == BlobFormat.RGB8:
        codes = np.frombuffer(decompress(body, 3 * count, name), np.uint8).reshape(-1, 3)
        if mask is None:
            codes = codes.reshape(*shape, 3)
    elif kind == BlobFormat.JPEG:
        codes = _decode_jpeg(bytes(body), shape, name)
        if mask is not None:
            codes = codes[mask]
    else:
        raise corrupt(name, f"has unknown format {kind}")
    colors: NDArray[np.float32] = codes.astype(np.float32) * np.float32(scale / 255.0)
    return colors


def _decode_jpeg(data: bytes, shape: tuple[int, int], name: str) -> NDArray[np.uint8]:
    try:
        with Image.open(io.BytesIO(data), formats=["JPEG"]) as image:
            if image.size != (shape[1], shape[0]) or image.mode != "RGB":
                raise corrupt(name, f"is a {image.mode} image of {image.size}, expected RGB")
            return np.asarray(image.convert("RGB"), np.uint8)
    except ProtocolError:
        raise
    except Exception as error:  # Pillow raises many types for corrupt images
        raise corrupt(name, f"is not a readable JPEG ({type(error).__name__})") from error


def encode_distances(
    values: NDArray[np.floating], mask: NDArray[np.bool_], step: float | None
) -> bytes:
    """(H, W) distances, positive at ``mask``: exact float32 bits, or ``round(ln(v) / step)``."""
    if step is None:
        bits = values.astype(np.float32).view(np.uint32)
        return bytes([BlobFormat.FLOAT32_GRID]) + encode_grid(bits[None], mask)
    codes = np.where(mask, np.rint(np.log(np.clip(values, 1e-30, 1e30)) / step), 0.0)
    if np.abs(codes).max(initial=0.0) >= 2**31:
        raise ValueError(f"log step {step} is too fine for distances up to {values.max()}")
    int_codes = codes.astype(np.int32).view(np.uint32)
    return struct.pack("<Bd", BlobFormat.LOG_GRID, step) + encode_grid(int_codes[None], mask)


def decode_distances(blob: bytes, mask: NDArray[np.bool_], name: str) -> NDArray[np.float32]:
    """(H, W) distances; positive and finite at ``mask``, 1 elsewhere."""
    (kind,), _ = split_header(blob, "B", name)
    if kind == BlobFormat.FLOAT32_GRID:
        values = decode_grid(memoryview(blob)[1:], mask, 1, name)[0].view(np.float32)
    elif kind == BlobFormat.LOG_GRID:
        (_, step), body = split_header(blob, "Bd", name)
        if not (np.isfinite(step) and 0.0 < step <= 1.0):
            raise corrupt(name, f"has log step {step}")
        codes = decode_grid(body, mask, 1, name)[0].view(np.int32)
        with np.errstate(over="ignore"):
            values = np.exp(codes * step).astype(np.float32)
    else:
        raise corrupt(name, f"has unknown format {kind}")
    with np.errstate(invalid="ignore"):
        values = np.where(mask, values, np.float32(1.0))
        if not np.all(np.isfinite(values) & (values > 0.0)):
            raise corrupt(name, "holds distances that are not positive and finite")
    return values


def decode_octahedral(
    blob: bytes, mask: NDArray[np.bool_], name: str
) -> tuple[int, NDArray[np.uint32]]:
    """Bits and (H, W, 2) codes of an octahedral grid blob."""
    (kind, bits), body = split_header(blob, "BB", name)
    if kind != BlobFormat.OCTAHEDRAL_GRID or not 4 <= bits <= 20:
        raise corrupt(name, f"has format {kind} with {bits} bits")
    codes = np.moveaxis(decode_grid(body, mask, 2, name), 0, -1)
    if name == "normal" and codes_outside(codes, bits, mask):
        raise corrupt(name, "codes leave the octahedral range")
    return int(bits), codes
