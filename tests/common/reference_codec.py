"""Numpy reference of the frame codec: float layers <-> words <-> blobs (docs/protocol.md).

Independent of the product's code path: the server's GPU quantises inside the raytrace
(``server/shaders/packing.glsl``) and ``rwarp.common.frame_codec`` entropy-codes with its own
optimised passes; this module does each step the plain way, from the documentation, so that
tests can ask for equality bit for bit (lossless) or within the documented bounds (lossy).

* ``quantise(layers, q)``: a ``LayerSet`` -> ``PackedFrame`` (the words the GPU writes);
* ``dequantise(frame, ...)``: words -> a ``LayerSet`` (what a client's warp sees);
* ``encode_blobs(frame, codec, quality)``: words -> ``EncodedLayers``, byte for byte what
  ``rwarp.common.frame_codec.encode_frame`` sends.
"""

from __future__ import annotations

import io
import struct

import numpy as np
import zstandard
from numpy.typing import NDArray
from PIL import Image

from rwarp.common.camera import primary_ray_directions
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import (
    ESCAPED_BIT,
    ID_MASK,
    MAX_EXPONENT,
    REFLECTIVE_BIT,
    PackedFrame,
    Quantisation,
)

F32 = NDArray[np.float32]
U32 = NDArray[np.uint32]
one = np.float32(1.0)

# --- quantisation (what packing.glsl computes, float32 operation for operation) ---------------


def octahedral_codes(normals: F32, bits: int) -> U32:
    """Octahedral codes ``u | v << 16`` of (..., 3) vectors (zero -> +Z)."""
    n = np.array(normals, np.float32)
    l1 = (np.abs(n[..., 0]) + np.abs(n[..., 1])) + np.abs(n[..., 2])
    p = n / np.where(l1 > 0.0, l1, one)[..., None]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    u = np.where(z < 0.0, (one - np.abs(y)) * np.where(x >= 0.0, one, -one), x)
    v = np.where(z < 0.0, (one - np.abs(x)) * np.where(y >= 0.0, one, -one), y)
    top = np.float32((1 << bits) - 1)
    half = np.float32(0.5)
    cu = np.rint((u * half + half) * top).astype(np.uint32)
    cv = np.rint((v * half + half) * top).astype(np.uint32)
    codes: U32 = cu | (cv << np.uint32(16))
    return codes


def octahedral_vectors(codes: U32, bits: int) -> F32:
    """Unit vectors of octahedral codes (docs/protocol.md)."""
    scale = np.float32(2.0 / ((1 << bits) - 1))
    u = (codes & np.uint32(0xFFFF)).astype(np.float32) * scale - one
    v = (codes >> np.uint32(16)).astype(np.float32) * scale - one
    z = one - np.abs(u) - np.abs(v)
    fold = np.maximum(-z, np.float32(0.0))
    u = u - np.where(u >= 0.0, fold, -fold)
    v = v - np.where(v >= 0.0, fold, -fold)
    n = np.stack([u, v, z], axis=-1)
    unit: F32 = n / np.sqrt(np.sum(n * n, axis=-1, keepdims=True))
    return unit


def color_words(color: F32, bits: int = 8) -> U32:
    """``r | g << 8 | b << 16 | e << 24`` with codes of colour / 2**e."""
    c = np.maximum(np.asarray(color, np.float32), np.float32(0.0))
    largest = c.max(axis=-1)
    mantissa, exponent = np.frexp(largest)
    e = np.where(mantissa == 0.5, exponent - 1, exponent)
    e = np.where(largest > 1.0, np.minimum(e, MAX_EXPONENT), 0).astype(np.int32)
    scaled = np.minimum(np.ldexp(c, -e[..., None]), one)
    codes = np.rint(scaled * np.float32((1 << bits) - 1)).astype(np.uint32)
    words: U32 = (
        codes[..., 0]
        | (codes[..., 1] << np.uint32(8))
        | (codes[..., 2] << np.uint32(16))
        | (e.astype(np.uint32) << np.uint32(24))
    )
    return words


def color_values(words: U32, bits: int = 8) -> F32:
    top = np.float32((1 << bits) - 1)
    channels = [
        ((words >> np.uint32(8 * k)) & np.uint32(0xFF)).astype(np.float32) for k in range(3)
    ]
    scale = np.ldexp(one, (words >> np.uint32(24)).astype(np.int32)) / top
    colors: F32 = (np.stack(channels, axis=-1) * scale[..., None]).astype(np.float32)
    return colors


def distance_words(a: F32, b: F32, step: float | None, mantissa: int = 23) -> U32:
    """``|b - a|`` as float32 bits rounded to ``mantissa`` bits and shifted down by the
    bits dropped, or ``round(ln(|b - a|) / step)`` as int32."""
    d = np.asarray(b, np.float32) - np.asarray(a, np.float32)
    length = np.sqrt((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2])
    if step is None:
        bits = length.astype(np.float32).view(np.uint32).astype(np.uint64)
        dropped = 23 - mantissa
        if dropped > 0:  # round to nearest, ties to even, on the bit pattern
            bits = (bits + (1 << (dropped - 1)) - 1 + ((bits >> dropped) & 1)) >> dropped
        words: U32 = bits.astype(np.uint32)
        return words
    with np.errstate(divide="ignore"):
        codes = np.rint(np.log(length.astype(np.float64)) / step)
    codes = np.where(length > 0, codes, 0.0)
    return codes.astype(np.int32).view(np.uint32)


def distance_values(words: U32, step: float | None, mantissa: int = 23) -> F32:
    if step is None:
        values: F32 = (words << np.uint32(23 - mantissa)).view(np.float32)
        return values
    return np.exp(words.view(np.int32).astype(np.float64) * step).astype(np.float32)


def quantise(
    layers: LayerSet, q: Quantisation | None = None, table: F32 | None = None
) -> PackedFrame:
    """The words the raytracer writes for ``layers`` (``table``: k per object id, by default
    read off the layers, which must then hold one reflectivity per object)."""
    q = q or Quantisation()
    surface = ~layers.background
    reflective = layers.reflectivity > 0.0
    escaped = layers.reflection_escaped & reflective
    hits = reflective & ~escaped
    eye = layers.eye.astype(np.float32)
    zero = np.uint32(0)
    position = layers.diffuse_position
    shading = octahedral_codes(layers.normal, q.normal_bits)
    planes = {
        "id_flags": np.where(surface, (layers.object_id + 1).astype(np.uint32), zero)
        | np.where(reflective, np.uint32(REFLECTIVE_BIT), zero)
        | np.where(escaped, np.uint32(ESCAPED_BIT), zero),
        "depth": np.where(
            surface,
            distance_words(
                np.broadcast_to(eye, position.shape), position, q.depth_step, q.depth_mantissa
            ),
            zero,
        ),
        "normal": np.where(surface, shading, zero),
        "diffuse_color": color_words(layers.diffuse_color, q.color_bits),
        "reflected_color": np.where(
            reflective, color_words(layers.reflected_color, q.color_bits), zero
        ),
        "reflected_distance": np.where(
            hits,
            distance_words(
                position, layers.reflected_position, q.distance_step, q.distance_mantissa
            ),
            zero,
        ),
    }
    if layers.smooth_normals != "off":
        mirror = octahedral_codes(layers.reflection_normal, q.normal_bits)
        low = (mirror - shading) & np.uint32(0xFFFF)
        high = ((mirror >> np.uint32(16)) - (shading >> np.uint32(16))) & np.uint32(0xFFFF)
        planes["reflection_normal"] = np.where(surface, low | (high << np.uint32(16)), zero)
    if table is None:
        table = reflectivity_table(layers)
    planes = {name: np.ascontiguousarray(plane, np.uint32) for name, plane in planes.items()}
    return PackedFrame(layers.width, layers.height, planes, table, q)


def reflectivity_table(layers: LayerSet) -> F32:
    """k per object id, read off the layers (one value per object, 0 for unseen ids)."""
    count = max(1, int(layers.object_id.max(initial=-1)) + 1)
    table = np.zeros(count, np.float32)
    surface = ~layers.background
    table[layers.object_id[surface]] = layers.reflectivity[surface]
    if not np.array_equal(table[layers.object_id[surface]], layers.reflectivity[surface]):
        raise ValueError("reflectivity must be one value per object")
    return table


def dequantise(
    frame: PackedFrame,
    view: NDArray[np.float64],
    proj: NDArray[np.float64],
    eye: NDArray[np.float64],
    smooth_normals: str,
) -> LayerSet:
    """The layers the words stand for, rebuilt as docs/protocol.md describes."""
    q, planes = frame.quantisation, frame.planes
    ids = (planes["id_flags"] & np.uint32(ID_MASK)).astype(np.int64)
    background = ids == 0
    surface = ~background
    k = np.concatenate([[0.0], frame.reflectivity]).astype(np.float32)[ids]
    reflective = k > 0
    escaped = reflective & ((planes["id_flags"] & np.uint32(ESCAPED_BIT)) != 0)
    d = primary_ray_directions(view, proj, frame.width, frame.height).astype(np.float32)
    t = distance_values(planes["depth"], q.depth_step, q.depth_mantissa)
    position = np.where(surface[..., None], eye.astype(np.float32) + t[..., None] * d, d)
    normal = np.where(surface[..., None], octahedral_vectors(planes["normal"], q.normal_bits), 0)
    mirror = normal
    if "reflection_normal" in planes:
        delta = planes["reflection_normal"]
        low = (planes["normal"] + delta) & np.uint32(0xFFFF)
        high = ((planes["normal"] >> np.uint32(16)) + (delta >> np.uint32(16))) & np.uint32(0xFFFF)
        codes = low | (high << np.uint32(16))
        mirror = np.where(surface[..., None], octahedral_vectors(codes, q.normal_bits), 0)
    diffuse = color_values(planes["diffuse_color"], q.color_bits)
    zeros = np.zeros((*ids.shape, 3), np.float32)
    reflected_color, reflected = zeros, zeros
    if "reflected_color" in planes:
        reflected_color = np.where(
            reflective[..., None], color_values(planes["reflected_color"], q.color_bits), 0
        )
        r = d - 2.0 * np.sum(d * mirror, axis=-1, keepdims=True) * mirror
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
        s = distance_values(planes["reflected_distance"], q.distance_step, q.distance_mantissa)
        reflected = np.where(escaped[..., None], r, position + s[..., None] * r)
        reflected = np.where(reflective[..., None], reflected, 0)
    return LayerSet(
        diffuse_color=diffuse.astype(np.float32),
        diffuse_position=position.astype(np.float32),
        normal=normal.astype(np.float32),
        reflection_normal=mirror.astype(np.float32),
        reflected_color=reflected_color.astype(np.float32),
        reflected_position=reflected.astype(np.float32),
        reflectivity=k,
        object_id=(ids - 1).astype(np.int32),
        background=background,
        reflection_escaped=escaped,
        final=(diffuse + k[..., None] * (reflected_color - diffuse)).astype(np.float32),
        view=np.asarray(view, np.float64),
        proj=np.asarray(proj, np.float64),
        eye=np.asarray(eye, np.float64),
        smooth_normals=smooth_normals,
    )


# --- entropy coding (docs/protocol.md "Planes", "Blobs of a frame") ---------------------------

# (format, header values, fields, predictor, shuffled, zstd level) per plane, as documented.
FLOAT, LOG, WORDS, OCT, COLOR, JPEG, TABLE = 2, 3, 1, 4, 5, 6, 7
LAYOUT = {
    "id_flags": (1, 0, False, 1),
    "depth": (1, 2, True, 1),
    "normal": (1, 2, False, 1),
    "reflection_normal": (1, 2, False, 1),
    "diffuse_color": (1, 1, False, 1),
    "reflected_color": (1, 1, False, 1),
    "reflected_distance": (1, 2, True, 1),
}
LOSSY_LAYOUT = {
    **{name: (*layout[:3], 9) for name, layout in LAYOUT.items()},
    "depth": (1, 1, True, 9),
    "normal": (4, 1, True, 9),
    "reflection_normal": (2, 2, True, 9),
    "reflected_distance": (1, 1, True, 9),
}


def hit_pixels(frame: PackedFrame) -> NDArray[np.bool_]:
    """Where the reflection hit something: the pixels whose reflected distance is read."""
    id_flags = frame.planes["id_flags"]
    reflective = (id_flags & np.uint32(REFLECTIVE_BIT)) != 0
    hits: NDArray[np.bool_] = reflective & ((id_flags & np.uint32(ESCAPED_BIT)) == 0)
    return hits


def filled(words: U32, keep: NDArray[np.bool_]) -> U32:
    """Pixels outside ``keep`` take the nearest kept pixel above (row 0 its own words)."""
    rows = np.arange(words.shape[0])[:, None]
    source = np.where(keep | (rows == 0), rows, 0)
    source = np.maximum.accumulate(source, axis=0)
    result: U32 = np.take_along_axis(words, source, axis=0)
    return result


def plane_bytes(words: U32, fields: int, predictor: int, shuffled: bool) -> bytes:
    """The uncompressed content of a plane: residual bytes as docs/protocol.md orders them."""
    size = 4 // fields
    height, width = words.shape
    values = [
        (
            (words.astype(np.uint64) >> np.uint64(8 * size * f)) & np.uint64((1 << (8 * size)) - 1)
        ).astype(np.int64)
        for f in range(fields)
    ]
    modulus = 1 << (8 * size)
    residuals = []
    for x in values:
        if predictor >= 1:
            padded = np.zeros((height + 1, width + 1), np.int64)
            padded[1:, 1:] = x
            left = padded[1:, :-1]
            up, up_left = padded[:-1, 1:], padded[:-1, :-1]
            r = x - left if predictor == 1 else x - up - left + up_left
            r %= modulus
            signed = np.where(r >= modulus // 2, r - modulus, r)
            x = np.where(signed >= 0, 2 * signed, -2 * signed - 1)
        residuals.append(x.astype(np.uint64))
    word = np.zeros((height, width), np.uint64)
    for f, r in enumerate(residuals):
        word |= r << np.uint64(8 * size * f)
    as_bytes = word.astype("<u4").view(np.uint8).reshape(-1, 4)
    return (as_bytes.T if shuffled else as_bytes).tobytes()


def encode_blobs(frame: PackedFrame, codec: str = "lossless", quality: int = 90) -> EncodedLayers:
    """Every blob of ``frame`` the plain way (zstd single-threaded at the documented levels)."""
    q = frame.quantisation
    lossy = q.jpeg_colors or q.depth_step is not None
    layout = LOSSY_LAYOUT if lossy else LAYOUT
    id_flags = frame.planes["id_flags"]
    reflective = (id_flags & np.uint32(REFLECTIVE_BIT)) != 0
    hits = reflective & ((id_flags & np.uint32(ESCAPED_BIT)) == 0)
    surface = (id_flags & np.uint32(0xFFFFFF)) != 0
    keep = {"depth": surface, "reflected_color": reflective, "reflected_distance": hits}
    blobs = {
        "reflectivity": struct.pack("<BI", TABLE, len(frame.reflectivity))
        + np.asarray(frame.reflectivity, "<f4").tobytes()
    }
    names = ["id_flags", "depth", "normal", "diffuse_color"]
    if "reflection_normal" in frame.planes and frame.planes["reflection_normal"].any():
        names.append("reflection_normal")
    if np.any(frame.reflectivity > 0):
        names += ["reflected_color", "reflected_distance"]
    for name in names:
        words = frame.planes[name]
        if lossy and name in keep:
            words = filled(words, keep[name])
        fields, predictor, shuffled, level = layout[name]
        if name.endswith("_color") and q.jpeg_colors:
            blobs[name] = _jpeg_blob(words, quality)
            continue
        if name in ("depth", "reflected_distance"):
            step = q.depth_step if name == "depth" else q.distance_step
            mantissa = q.depth_mantissa if name == "depth" else q.distance_mantissa
            head = (
                struct.pack("<BB", FLOAT, mantissa)
                if step is None
                else struct.pack("<Bd", LOG, step)
            )
        elif name in ("normal", "reflection_normal"):
            head = struct.pack("<BB", OCT, q.normal_bits)
        elif name.endswith("_color"):
            head = struct.pack("<BB", COLOR, q.color_bits)
        else:
            head = bytes([WORDS])
        content = plane_bytes(words, fields, predictor, shuffled)
        compressed = zstandard.ZstdCompressor(level=level, write_checksum=True).compress(content)
        blobs[name] = head + struct.pack("<BBB", fields, predictor, int(shuffled)) + compressed
    return EncodedLayers(frame.width, frame.height, codec, blobs)


def _jpeg_blob(words: U32, quality: int) -> bytes:
    codes = np.stack([(words >> np.uint32(8 * k)) & np.uint32(0xFF) for k in range(3)], -1)
    out = io.BytesIO()
    Image.fromarray(codes.astype(np.uint8), "RGB").save(
        out, "JPEG", quality=quality, subsampling=2, optimize=True
    )
    exponents = (words >> np.uint32(24)).astype(np.uint8).tobytes()
    compressed = zstandard.ZstdCompressor(level=3, write_checksum=True).compress(exponents)
    return struct.pack("<BI", JPEG, len(out.getvalue())) + out.getvalue() + compressed
