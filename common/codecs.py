"""Layer codecs: a ``LayerSet`` <-> the compressed blobs of a ``Frame`` (``EncodedLayers``).

Two codecs (``docs/protocol.md`` documents every blob byte by byte, with error bounds):

* ``lossless`` (lossless up to stated quantisation): colours as 8-bit codes, depth and
  reflected distance as exact float32, normals as 16-bit octahedral codes;
* ``lossy``: colours as JPEG at ``quality``, depth and distance as quantised log values,
  normals as 10-bit octahedral codes.

What is sent instead of each layer: ``diffuse_position`` -> the distance ``t`` from the eye
along the pixel's primary ray (background pixels are the ray direction itself, rebuilt from
the camera); ``reflected_position`` -> the distance ``s`` from the surface point along
``r = reflect(d, reflection_normal)``, only where the reflection hit something (escaped
reflections are ``r`` itself); ``reflection_normal`` -> only where its octahedral code differs
from ``normal``'s, and no blob at all when it never does; reflection layers only for
reflective pixels (``reflectivity > 0``) and not at all when nothing reflects; ``final`` is
never sent: the decoder recomputes ``(1 - k) * diffuse_color + k * reflected_color``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from common.codec_blobs import (
    BlobFormat,
    codes_outside,
    decode_bits,
    decode_colors,
    decode_distances,
    decode_ids,
    decode_octahedral,
    decode_reflectivity,
    encode_bits,
    encode_colors,
    encode_distances,
    encode_ids,
    encode_reflectivity,
)
from common.codec_format import CODECS as CODECS
from common.codec_format import EncodedLayers as EncodedLayers
from common.codec_packing import corrupt, encode_grid, octahedral_decode, octahedral_encode
from common.layers import LayerFormatError, LayerSet
from common.protocol_checks import ProtocolError

FloatT = TypeVar("FloatT", np.float32, np.float64)


@dataclass(frozen=True)
class CodecParameters:
    """How a codec quantises; ``None`` steps mean exact float32."""

    image_colors: bool  # JPEG at the session's quality instead of 8-bit codes + zstd
    normal_bits: int
    depth_step: float | None  # step of ln(t), i.e. relative error <= step / 2
    distance_step: float | None


CODEC_PARAMETERS = {
    "lossless": CodecParameters(False, 16, None, None),
    "lossy": CodecParameters(True, 10, 5e-4, 4e-3),  # from the sweep of bench/codec.py
}
CORE_BLOBS = ("background", "object_id", "reflectivity", "diffuse_color", "depth", "normal")
REFLECTION_BLOBS = ("reflected_color", "reflection_escaped", "reflected_distance")
BLOB_NAMES = (*CORE_BLOBS, "reflection_normal", *REFLECTION_BLOBS)


def encode_layers(
    layers: LayerSet,
    codec: str = "lossless",
    quality: int = 90,
    parameters: CodecParameters | None = None,
) -> EncodedLayers:
    """Compress ``layers`` for a ``Frame``; ``parameters`` overrides the codec's (benchmarks)."""
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    if not 1 <= quality <= 100:
        raise ValueError(f"quality must be in 1..100, got {quality}")
    params = parameters or CODEC_PARAMETERS[codec]
    surface = ~layers.background
    reflective = layers.reflectivity > 0.0
    position = layers.diffuse_position.astype(np.float64)  # float64: quieter low bits of t
    depth = _length(position - layers.eye)  # over all pixels; only the surface is sent
    normal_codes = octahedral_encode(layers.normal, params.normal_bits)
    normal_grid = np.moveaxis(normal_codes, -1, 0).view(np.uint32)
    bits = struct.pack("<BB", BlobFormat.OCTAHEDRAL_GRID, params.normal_bits)
    blobs = {
        "background": encode_bits(layers.background),
        "object_id": encode_ids(layers.object_id),
        "reflectivity": encode_reflectivity(layers.reflectivity),
        "diffuse_color": encode_colors(layers.diffuse_color, None, params.image_colors, quality),
        "depth": encode_distances(depth, surface, params.depth_step),
        "normal": bits + encode_grid(normal_grid, surface),
    }
    if not np.array_equal(layers.reflection_normal, layers.normal):
        reflection_codes = octahedral_encode(layers.reflection_normal, params.normal_bits)
        delta = np.where(surface[..., None], reflection_codes - normal_codes, 0)
        if delta.any():
            delta_grid = np.moveaxis(delta, -1, 0).astype(np.int32).view(np.uint32)
            blobs["reflection_normal"] = bits + encode_grid(delta_grid, surface)
    if reflective.any():
        escaped = layers.reflection_escaped & reflective
        hits = reflective & ~escaped
        blobs["reflected_color"] = encode_colors(
            layers.reflected_color, reflective, params.image_colors, quality
        )
        blobs["reflection_escaped"] = encode_bits(escaped[reflective])
        if hits.any():
            distance = _length(layers.reflected_position - position)
            blobs["reflected_distance"] = encode_distances(distance, hits, params.distance_step)
    return EncodedLayers(layers.width, layers.height, codec, blobs)


def decode_layers(
    encoded: EncodedLayers,
    view: NDArray[np.float64],
    proj: NDArray[np.float64],
    eye: NDArray[np.float64],
    smooth_normals: str,
) -> LayerSet:
    """Rebuild the layer set of a ``Frame`` (its header gives the camera and smoothing mode).

    Raises ``ProtocolError`` (``INVALID_DATA``, naming the blob) for missing, unknown,
    truncated or corrupt blobs and for layers that contradict each other.
    """
    width, height = encoded.width, encoded.height
    blobs = encoded.layers
    unknown = sorted(set(blobs) - set(BLOB_NAMES))
    if unknown:
        raise corrupt(unknown[0], "is not a layer blob of this protocol version")
    missing = [name for name in CORE_BLOBS if name not in blobs]
    if missing:
        raise corrupt(missing[0], "is missing")
    background = decode_bits(blobs["background"], width * height, "background").reshape(
        height, width
    )
    surface = ~background
    object_id = decode_ids(blobs["object_id"], (height, width))
    if np.any((object_id == -1) != background):
        raise corrupt("object_id", "must be -1 exactly on background pixels")
    reflectivity = decode_reflectivity(blobs["reflectivity"], (height, width))
    reflective = reflectivity > 0.0
    if np.any(reflective & background):
        raise corrupt("reflectivity", "must be 0 on background pixels")
    diffuse_color = decode_colors(blobs["diffuse_color"], None, (height, width), "diffuse_color")
    rays = pixel_rays(view, proj, width, height)
    depth = decode_distances(blobs["depth"], surface, "depth")
    on_surface = surface.astype(np.float32)[..., None]
    position = rays * depth[..., None]  # depth is 1 on background: the ray itself
    position += on_surface * eye.astype(np.float32)
    normal_bits, normal_codes = decode_octahedral(blobs["normal"], surface, "normal")
    normal = octahedral_decode(normal_codes, normal_bits)
    normal *= on_surface
    reflection_normal = normal
    if "reflection_normal" in blobs:
        bits, delta = decode_octahedral(blobs["reflection_normal"], surface, "reflection_normal")
        codes = normal_codes.astype(np.int64) + delta.view(np.int32)
        if bits != normal_bits or codes_outside(codes, bits, surface):
            raise corrupt("reflection_normal", "codes leave the octahedral range")
        decoded = octahedral_decode(codes, bits)
        reflection_normal = decoded * on_surface
    if reflective.any():
        reflected_color, reflected_position, escaped = _decode_reflections(
            blobs, reflective, rays, position, reflection_normal
        )
    else:
        extra = [name for name in REFLECTION_BLOBS if name in blobs]
        if extra:
            raise corrupt(extra[0], "is sent although no pixel reflects")
        reflected_color = np.zeros((height, width, 3), np.float32)
        reflected_position = np.zeros((height, width, 3), np.float32)
        escaped = np.zeros((height, width), np.bool_)
    k = reflectivity[..., None]
    try:
        return LayerSet(
            diffuse_color=diffuse_color,
            diffuse_position=position,
            normal=normal,
            reflection_normal=reflection_normal,
            reflected_color=reflected_color,
            reflected_position=reflected_position,
            reflectivity=reflectivity,
            object_id=object_id,
            background=background,
            reflection_escaped=escaped,
            final=(diffuse_color + k * (reflected_color - diffuse_color)).astype(np.float32),
            view=np.asarray(view, np.float64),
            proj=np.asarray(proj, np.float64),
            eye=np.asarray(eye, np.float64),
            smooth_normals=smooth_normals,
        )
    except LayerFormatError as error:
        raise ProtocolError(f"payload: {error}") from error


def _decode_reflections(
    blobs: dict[str, bytes],
    reflective: NDArray[np.bool_],
    rays: NDArray[np.float32],
    position: NDArray[np.float32],
    reflection_normal: NDArray[np.float32],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]]:
    """Reflected colour, position and escaped flag (all zero where nothing reflects)."""
    for name in REFLECTION_BLOBS[:2]:
        if name not in blobs:
            raise corrupt(name, "is missing although pixels reflect")
    shape = reflective.shape
    reflected_color = np.zeros((*shape, 3), np.float32)
    reflected_color[reflective] = decode_colors(
        blobs["reflected_color"], reflective, shape, "reflected_color"
    )
    escaped = np.zeros(shape, np.bool_)
    count = int(reflective.sum())
    escaped[reflective] = decode_bits(blobs["reflection_escaped"], count, "reflection_escaped")
    n = reflection_normal
    r = rays - np.float32(2.0) * np.einsum("...i,...i->...", rays, n)[..., None] * n
    r /= _length(r)[..., None]
    hits = reflective & ~escaped
    if hits.any():
        if "reflected_distance" not in blobs:
            raise corrupt("reflected_distance", "is missing although reflections hit")
        distance = decode_distances(blobs["reflected_distance"], hits, "reflected_distance")
        # hits: x + s r; escaped: r; elsewhere 0 (distance is 1 off the hits)
        on_hit = hits.astype(np.float32)
        r *= (distance * on_hit + escaped)[..., None]
        r += position * on_hit[..., None]
    elif "reflected_distance" in blobs:
        raise corrupt("reflected_distance", "is sent although every reflection escaped")
    else:
        r *= escaped.astype(np.float32)[..., None]
    return reflected_color, r, escaped


def pixel_rays(
    view: NDArray[np.float64], proj: NDArray[np.float64], width: int, height: int
) -> NDArray[np.float32]:
    """``common.camera.primary_ray_directions`` in float32 (the decoder's hot path)."""
    x = ((np.arange(width) + 0.5) * (2.0 / width) - 1.0) / proj[0, 0]
    y = (1.0 - (np.arange(height) + 0.5) * (2.0 / height)) / proj[1, 1]
    right, up, back = (row.astype(np.float32) for row in view[:3, :3])
    rays = x.astype(np.float32)[None, :, None] * right + y.astype(np.float32)[:, None, None] * up
    rays -= back
    rays /= _length(rays)[..., None]
    unit: NDArray[np.float32] = rays
    return unit


def _length(vectors: NDArray[FloatT]) -> NDArray[FloatT]:
    """Euclidean length along the last axis (faster than ``np.linalg.norm``)."""
    length: NDArray[FloatT] = np.sqrt(np.einsum("...i,...i->...", vectors, vectors))
    return length
