"""Scenes, camera moves, metrics and the ``Bench`` the warp tests share.

Real GL through EGL, real raytraced frames at 160 x 90, packed by the raytracer as the server
streams them (lossless codec); the tests see them as ``LayerSet`` s rebuilt by the numpy
reference of the codec (``tests.common.reference_codec``), i.e. exactly the values the warp
reads. Ground truth for a warped frame is a fresh raytrace at the display camera (DESIGN.md
section 6), seen the same way. The numbers quoted in the tests'
comments were measured on llvmpipe (Mesa 22.3.6, 2 cores); the assertions leave headroom.

Camera moves: ``moved(c, f)`` shifts eye and target sideways (to the camera's right) by ``f``
times the viewing distance, ``turned(c, deg)`` turns about the world's up axis through the
eye (positive turns left), ``approached(c, f)`` moves the eye ``f`` of the way to the target.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import moderngl
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from rwarp.client.warp import NONE, WarpPipeline, WarpResult, WarpSettings
from rwarp.common.camera import Camera, normalize
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import PackedFrame
from rwarp.common.scene import Environment, Light, Material, Quad, Scene, Sphere
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.environment import procedural_sky
from rwarp.server.raytracer import Raytracer
from tests.client import reference
from tests.common.reference_codec import dequantise

WIDTH, HEIGHT = 160, 90
LIGHT = Light(ambient=0.3)
SKY = Environment(image=procedural_sky(256, 128), source="sky")
STEP_COUNTS = (0, 1, 2, 5, 20, 50)
# Largest error of a colour against its analytic value: the codec's 8-bit colour codes.
COLOR_CODE_ERROR = 0.5 / 255 + 1e-5

Image = NDArray[np.float32]
Mask = NDArray[np.bool_]


# --- scenes ------------------------------------------------------------------------------------

FLOOR_MIRROR = Material((0.5, 0.55, 0.6), 0.9)
WALL = Material((0.8, 0.3, 0.2))
WALL_ID = 0  # the wall is the first object of wall_scene
WALL_NORMAL = np.array([0.0, 0.0, 1.0])


def _quad(
    corner: tuple[float, ...], u: tuple[float, ...], v: tuple[float, ...], material: Material
) -> Quad:
    return Quad(np.array(corner, float), np.array(u, float), np.array(v, float), material)


def _sphere(center: tuple[float, float, float], radius: float, material: Material) -> Sphere:
    return Sphere(np.array(center, float), radius, material)


def _scene(name: str, camera: Camera, *objects: Quad | Sphere) -> Scene:
    return Scene(camera=camera, light=LIGHT, environment=SKY, objects=objects, name=name)


def mirror_floor_scene() -> Scene:
    """A planar mirror (the floor y = 0, object 0) under three diffuse spheres and the sky."""
    camera = Camera.look_at(eye=np.array([0.0, 2.5, 6.0]), target=np.array([0.0, 0.7, 0.0]))
    return _scene(
        "mirror_floor",
        camera,
        _quad((-6, 0, 6), (12, 0, 0), (0, 0, -12), FLOOR_MIRROR),
        _sphere((0.0, 1.0, 0.0), 1.0, Material((0.9, 0.4, 0.2))),
        _sphere((-2.2, 0.6, -1.5), 0.6, Material((0.2, 0.5, 0.9))),
        _sphere((2.0, 0.8, -2.5), 0.8, Material((0.3, 0.8, 0.3))),
    )


def mirror_ball_scene() -> Scene:
    """A curved mirror: a reflective sphere on a diffuse floor, two diffuse spheres, a wall."""
    camera = Camera.look_at(eye=np.array([0.0, 2.2, 5.5]), target=np.array([0.0, 1.0, 0.0]))
    return _scene(
        "mirror_ball",
        camera,
        _quad((-6, 0, 6), (12, 0, 0), (0, 0, -12), Material((0.6, 0.6, 0.55))),
        _sphere((0.0, 1.2, 0.0), 1.2, Material((0.9, 0.9, 0.9), 0.9)),
        _sphere((-2.4, 0.6, -0.5), 0.6, Material((0.2, 0.5, 0.9))),
        _sphere((2.2, 0.7, -1.0), 0.7, Material((0.9, 0.4, 0.2))),
        _quad((-6, 0, -6), (12, 0, 0), (0, 4, 0), Material((0.3, 0.7, 0.4))),
    )


def wall_scene() -> Scene:
    """A diffuse wall z = 0 (3 x 2, facing +Z) before a green back wall z = -6 and the sky."""
    camera = Camera.look_at(
        eye=np.array([0.6, 1.6, 5.0]), target=np.array([0.0, 1.0, 0.0]), fov_y_deg=50.0
    )
    return _scene(
        "wall",
        camera,
        _quad((-1.5, 0, 0), (3, 0, 0), (0, 2, 0), WALL),
        _quad((-8, -3, -6), (16, 0, 0), (0, 10, 0), Material((0.2, 0.7, 0.3))),
    )


SCENES: dict[str, Callable[[], Scene]] = {
    "thesis": lambda: builtin_scene("thesis"),
    "rough": lambda: builtin_scene("rough"),
    "mirror_floor": mirror_floor_scene,
    "mirror_ball": mirror_ball_scene,
    "wall": wall_scene,
}

# --- camera moves ------------------------------------------------------------------------------


def viewing_distance(camera: Camera) -> float:
    return float(np.linalg.norm(camera.target - camera.eye))


def moved(camera: Camera, right_fraction: float) -> Camera:
    offset = right_fraction * viewing_distance(camera) * camera.basis()[0]
    return camera.moved(offset)


def turned(camera: Camera, degrees: float) -> Camera:
    return camera.turned((0.0, 1.0, 0.0), float(np.radians(degrees)))


def approached(camera: Camera, fraction: float) -> Camera:
    closer = camera.placed(camera.eye + fraction * (camera.target - camera.eye))
    return dataclasses.replace(closer, focus=(1.0 - fraction) * camera.focus)


# --- metrics -----------------------------------------------------------------------------------


def psnr(image: Image, truth: Image, mask: Mask) -> float:
    """PSNR in dB over the masked pixels, peak 1 (linear RGB)."""
    assert mask.any()
    mse = float(np.mean((image[mask].astype(np.float64) - truth[mask]) ** 2))
    return float(10.0 * np.log10(1.0 / max(mse, 1e-20)))


def near_depth_edges(object_id: NDArray[np.int32], radius: int = 1) -> Mask:
    """Pixels whose object id differs from a 4-neighbour's, grown by ``radius - 1`` pixels:
    a band ``radius`` pixels wide on each side of silhouettes and creases."""
    edges = np.zeros(object_id.shape, bool)
    horizontal = object_id[:, 1:] != object_id[:, :-1]
    vertical = object_id[1:] != object_id[:-1]
    edges[:, 1:] |= horizontal
    edges[:, :-1] |= horizontal
    edges[1:] |= vertical
    edges[:-1] |= vertical
    if radius > 1:
        edges = ndimage.binary_dilation(edges, iterations=radius - 1)
    return np.asarray(edges)


def lambert(material: Material, normal: NDArray[np.float64]) -> NDArray[np.float64]:
    """The diffuse colour of a flat surface under ``LIGHT`` (docs/scenes.md)."""
    light_to = -normalize(np.asarray(LIGHT.direction, float))
    shade = LIGHT.ambient + max(0.0, float(normal @ light_to))
    return np.asarray(material.albedo) * shade * np.asarray(LIGHT.color)


def colour_error(image: Image, colour: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(np.abs(image - colour).max(axis=-1))


# --- fixtures ----------------------------------------------------------------------------------


@dataclasses.dataclass
class Bench:
    """Raytracers for the test scenes (built on first use) and one warp pipeline."""

    ctx: moderngl.Context
    pipeline: WarpPipeline
    tracers: dict[str, Raytracer] = dataclasses.field(default_factory=dict)
    references: dict[str, LayerSet] = dataclasses.field(default_factory=dict)
    # The packed frame behind each rendered LayerSet (keyed by id; the value keeps it alive).
    frames: dict[int, tuple[LayerSet, PackedFrame]] = dataclasses.field(default_factory=dict)

    def tracer(self, scene: str) -> Raytracer:
        if scene not in self.tracers:
            self.tracers[scene] = Raytracer(SCENES[scene](), self.ctx)
        return self.tracers[scene]

    def camera(self, scene: str) -> Camera:
        return self.tracer(scene).scene.camera

    def render(
        self, scene: str, camera: Camera, width: int = WIDTH, height: int = HEIGHT, **kw: Any
    ) -> LayerSet:
        """The scene at ``camera`` as a client receives it: packed, seen as float layers."""
        frame = self.tracer(scene).render_packed(camera, width, height, **kw)
        view, proj, eye = frame.camera()
        layers = dequantise(frame, view, proj, eye, frame.smooth_normals)
        self.frames[id(layers)] = (layers, frame)
        return layers

    def packed(self, layers: LayerSet) -> PackedFrame:
        """The packed frame ``layers`` were rebuilt from."""
        return self.frames[id(layers)][1]

    def reference(self, scene: str) -> LayerSet:
        """The scene rendered at its own camera (cached)."""
        if scene not in self.references:
            self.references[scene] = self.render(scene, self.camera(scene))
        return self.references[scene]

    def warp(self, layers: LayerSet, camera: Camera, **settings: Any) -> WarpResult:
        frame = self.packed(layers)
        if self.pipeline.reference is not frame:
            self.pipeline.upload(frame)
        return self.pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings(**settings))

    def splat_index(self, target: str) -> NDArray[np.int64]:
        """The last warp's splat winners per display pixel (``reference.NO_INDEX`` for none)."""
        raw = np.frombuffer(self.pipeline._out[f"{target}_index"].read(), np.uint32)
        index = np.where(raw == NONE, reference.NO_INDEX, raw.astype(np.int64))
        return index.reshape(HEIGHT, WIDTH)

    def release(self) -> None:
        self.pipeline.release()
        for tracer in self.tracers.values():
            tracer.release()
