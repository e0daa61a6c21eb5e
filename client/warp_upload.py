"""A reference frame laid out as the warp's textures take it (``client/shaders/reference.glsl``).

The planes of a ``PackedFrame`` travel one word per pixel each; the warp reads the words a
gather needs together, so they are interleaved here, off the render thread: ``geometry``
(depth, reflection normal codes, reflected distance, id flags), ``colors`` (diffuse,
reflected) and, only when the reflection normals were smoothed, ``shading`` (the shading
normal codes); in scenes with glass ``glass`` (refracted colour, exit distance, exit
direction, refracted distance). A decoder can write its planes straight into
``decode_targets(...)``, views of these arrays, so that a received frame is interleaved in
the same pass that decodes it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rwarp.common.frame_codec import FrameDecoder
from rwarp.common.packed_frame import GLASS_PLANES, PackedFrame
from rwarp.common.protocol import Frame

Words = NDArray[np.uint32]


@dataclass
class UploadArrays:
    """Host copies of the textures of one reference frame, row 0 at the top."""

    geometry: Words  # (H, W, 4)
    colors: Words  # (H, W, 2)
    shading: Words | None  # (H, W), only for smoothed reflection normals
    reflectivity: NDArray[np.float32]  # (n + 1,): k of id + 1, 0 for the background
    glass: Words | None = None  # (H, W, 4), the glass planes in GLASS_PLANES order
    glass_table: NDArray[np.float32] | None = None  # (n + 1, 4): transmission, ior, thin, 0

    @classmethod
    def allocate(cls, width: int, height: int, smoothed: bool, glass: bool = False) -> UploadArrays:
        return cls(
            np.empty((height, width, 4), np.uint32),
            np.empty((height, width, 2), np.uint32),
            np.empty((height, width), np.uint32) if smoothed else None,
            np.zeros(1, np.float32),
            np.empty((height, width, 4), np.uint32) if glass else None,
        )

    @property
    def width(self) -> int:
        return int(self.geometry.shape[1])

    @property
    def height(self) -> int:
        return int(self.geometry.shape[0])


def decode_targets(arrays: UploadArrays) -> dict[str, Words]:
    """Where each plane of a frame goes: views into ``arrays`` (the reflection normal
    deltas are decoded apart and folded in by ``finish``)."""
    targets = {
        "depth": arrays.geometry[..., 0],
        "reflected_distance": arrays.geometry[..., 2],
        "id_flags": arrays.geometry[..., 3],
        "diffuse_color": arrays.colors[..., 0],
        "reflected_color": arrays.colors[..., 1],
    }
    targets["normal"] = arrays.geometry[..., 1] if arrays.shading is None else arrays.shading
    if arrays.glass is not None:
        targets.update({name: arrays.glass[..., i] for i, name in enumerate(GLASS_PLANES)})
    return targets


def finish(arrays: UploadArrays, frame: PackedFrame) -> UploadArrays:
    """Complete ``arrays`` after ``frame``'s planes were decoded into ``decode_targets``:
    the reflectivity table, zeros for reflection planes a frame without reflections lacks,
    and the reflection normal codes (shading codes plus deltas, per 16-bit field)."""
    arrays.reflectivity = np.concatenate([[0.0], frame.reflectivity]).astype(np.float32)
    if frame.glass is not None:
        table = np.zeros((len(frame.glass) + 1, 4), np.float32)
        table[0, 1] = 1.0  # the background: no glass
        table[1:, :3] = frame.glass
        arrays.glass_table = table
    for name, index in (("reflected_distance", 2), ("reflected_color", 1)):
        if name not in frame.planes:
            target = arrays.geometry[..., 2] if index == 2 else arrays.colors[..., 1]
            target[...] = 0
    if arrays.shading is not None:
        delta = frame.planes.get("reflection_normal")
        if delta is None:
            arrays.geometry[..., 1] = arrays.shading
        else:
            arrays.geometry[..., 1] = add_codes(arrays.shading, delta)
    return arrays


def add_codes(codes: Words, delta: Words) -> Words:
    """Octahedral codes plus deltas, each 16-bit field modulo 2**16."""
    low = (codes + delta) & np.uint32(0xFFFF)
    high = ((codes >> np.uint32(16)) + (delta >> np.uint32(16))) << np.uint32(16)
    summed: Words = low | high
    return summed


def upload_arrays(frame: PackedFrame) -> UploadArrays:
    """The arrays of a frame whose planes are already in memory (e.g. straight from the
    raytracer): one interleaving copy per plane."""
    arrays = UploadArrays.allocate(
        frame.width, frame.height, frame.smoothed, frame.glass is not None
    )
    targets = decode_targets(arrays)
    for name, plane in frame.planes.items():
        if name in targets:
            targets[name][...] = plane
    return finish(arrays, frame)


def decode_received(decoder: FrameDecoder, frame: Frame) -> tuple[PackedFrame, UploadArrays]:
    """A received frame's planes with its camera, and the arrays for the warp's textures
    (decoded into them directly). ``ProtocolError`` (a ``ValueError``) for a bad payload."""
    payload = frame.payload
    smoothed = "reflection_normal" in payload.layers
    arrays = UploadArrays.allocate(
        payload.width, payload.height, smoothed, "glass" in payload.layers
    )
    decoded = decoder.decode(payload, decode_targets(arrays), frame.frame_number, frame.base_frame)
    decoded = dataclasses.replace(
        decoded,
        view=frame.view,
        proj=frame.proj,
        smooth_normals=frame.smooth_normals,
    )
    return decoded, finish(arrays, decoded)
