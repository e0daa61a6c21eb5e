"""Cases of the codec tests: the built-in scenes rendered, and random layers that keep the
conventions of common.layers (one reflectivity per object)."""

from __future__ import annotations

import math
from collections.abc import Callable

import moderngl
import numpy as np

from rwarp.common.camera import Camera, primary_ray_directions
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.frame_codec import FrameDecoder
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import (
    GLASS_BITS,
    HELD_BIT,
    ID_MASK,
    THROUGH_ESCAPED_BIT,
    TRANSMISSIVE_BIT,
    PackedFrame,
)
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

CASES = (("thesis", "off"), ("rough", "aware"), ("rough", "thesis"))
Corruption = Callable[[dict[str, bytes]], None]  # damage done to a payload's blobs


# Glass bits against the glass table: the warp reads a pixel's glass words and table row by
# them (the background has no row: a frame so damaged warped to NaN before it was refused).
GLASS_FLAG_DAMAGE = (
    "refractive bit on the background", "refractive bit on an opaque object",
    "held bit on an opaque object", "escaped bit on the background", "glass pixels unmarked",
)  # fmt: skip


def damage_glass_flags(flags: np.ndarray, glass: np.ndarray, damage: str) -> None:
    """Damage the id flags ``flags`` of a frame with the glass table ``glass`` in place."""
    if damage == "glass pixels unmarked":
        flags &= np.uint32(~GLASS_BITS & 0xFFFFFFFF)
        return
    ids = flags & np.uint32(ID_MASK)
    opaque = (ids > 0) & ~np.concatenate(([False], glass[:, 0] > 0))[ids]
    where, bit = {
        "refractive bit on the background": (ids == 0, TRANSMISSIVE_BIT),
        "refractive bit on an opaque object": (opaque, TRANSMISSIVE_BIT),
        "held bit on an opaque object": (opaque, HELD_BIT),
        "escaped bit on the background": (ids == 0, THROUGH_ESCAPED_BIT),
    }[damage]
    assert where.any()
    flags[where] |= np.uint32(bit)


def truncate(name: str, keep: int) -> Corruption:
    """Keep the first ``keep`` bytes of blob ``name`` (negative: drop that many)."""

    def corrupt(blobs: dict[str, bytes]) -> None:
        blobs[name] = blobs[name][:keep]

    return corrupt


def flip(name: str, index: int) -> Corruption:
    """Flip bits of one byte of blob ``name``."""

    def corrupt(blobs: dict[str, bytes]) -> None:
        blob = bytearray(blobs[name])
        blob[index % len(blob)] ^= 0x5A
        blobs[name] = bytes(blob)

    return corrupt


def synthetic(
    height: int = 20,
    width: int = 28,
    seed: int = 1,
    reflect: float = 0.5,
    escape: float = 0.3,
    objects: int = 300,
    brightest: float = 1.3,
) -> LayerSet:
    """Layers that keep the conventions of common.layers (one reflectivity per object)."""
    rng = np.random.default_rng(seed)
    camera = Camera.look_at(eye=np.array([0.5, 1.5, 4.0]), target=np.array([0.0, 0.5, 0.0]))
    view, proj = camera.view(), camera.proj(width / height)
    d = primary_ray_directions(view, proj, width, height)
    background = rng.random((height, width)) < 0.2
    t = rng.uniform(0.5, 40.0, (height, width))
    x = camera.eye + t[..., None] * d
    n = rng.normal(size=(height, width, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n *= -np.sign(np.sum(n * d, axis=-1, keepdims=True))  # facing the viewer
    object_id = np.where(background, -1, rng.integers(0, objects, (height, width)))
    per_object = np.where(rng.random(objects) < reflect, rng.uniform(0.05, 1.0, objects), 0.0)
    k = np.where(background, 0.0, per_object[np.maximum(object_id, 0)]).astype(np.float32)
    reflective = k > 0
    escaped = reflective & (rng.random((height, width)) < escape)
    r = d - 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n
    s = rng.uniform(1e-3, 20.0, (height, width))
    reflected = np.where(escaped[..., None], r, x + s[..., None] * r)
    reflected = np.where(reflective[..., None], reflected, 0.0)
    diffuse = rng.uniform(0.0, brightest, (height, width, 3)).astype(np.float32)
    reflected_color = np.where(reflective[..., None], rng.uniform(0, 1, (height, width, 3)), 0)
    return LayerSet(
        diffuse_color=diffuse,
        diffuse_position=np.where(background[..., None], d, x).astype(np.float32),
        normal=np.where(background[..., None], 0.0, n).astype(np.float32),
        reflection_normal=np.where(background[..., None], 0.0, n).astype(np.float32),
        reflected_color=reflected_color.astype(np.float32),
        reflected_position=reflected.astype(np.float32),
        reflectivity=k,
        object_id=object_id.astype(np.int32),
        background=background,
        reflection_escaped=escaped,
        final=((1 - k[..., None]) * diffuse + k[..., None] * reflected_color).astype(np.float32),
        view=view,
        proj=proj,
        eye=camera.eye,
    )


def orbit_frames(
    ctx: moderngl.Context,
    count: int,
    degrees: float,
    width: int,
    height: int,
    scene_name: str = "thesis",
) -> list[PackedFrame]:
    """``count`` lossy frames of a built-in scene's start camera circling its target
    ``degrees`` a frame (a session's stream of references)."""
    scene = builtin_scene(scene_name)
    tracer = Raytracer(scene, ctx)
    start = scene.camera
    offset = start.eye - start.target
    frames = []
    for k in range(count):
        c, s = math.cos(math.radians(degrees * k)), math.sin(math.radians(degrees * k))
        eye = start.target + np.array(
            [c * offset[0] + s * offset[2], offset[1], -s * offset[0] + c * offset[2]]
        )
        camera = Camera.look_at(eye, start.target, (0.0, 1.0, 0.0), start.fov_y_deg)
        frames.append(tracer.render_packed(camera, width, height, "off", "lossy"))
    tracer.release()
    return frames


def decode_frame(encoded: EncodedLayers) -> PackedFrame:
    """One frame into fresh arrays, by a decoder of its own (it holds no stream)."""
    return FrameDecoder().decode(encoded)
