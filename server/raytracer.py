"""The layered G-buffer raytracer: GLSL compute programs run through a moderngl context.

One ``Raytracer`` holds one scene on the GPU (or llvmpipe): spheres and quads are
intersected analytically, all mesh triangles go through one BVH built in numpy
(``server.bvh``). A frame is three steps: the primary pass writes diffuse colour,
positions and normals; optional normal smoothing (``server.smoothing``) rewrites the normals
the reflection rays use; the reflection pass traces one mirror bounce per reflective pixel
and writes the composite. The images are then read back into a ``LayerSet``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from common.camera import Camera, normalize
from common.layers import SMOOTHING_MODES, LayerSet
from common.scene import Mesh, Quad, Scene, Sphere
from server.bvh import NODE_DTYPE, build_bvh
from server.gl import compute_program, create_context
from server.smoothing import NormalSmoother

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (8, 8)
MAX_IMAGE_SIDE = 8192
# Image units of the frame's working images (bindings in raytrace.glsl).
COLOR, POSITION, NORMAL, REFLECTION_NORMAL, REFLECTED_COLOR, REFLECTED_POSITION, FINAL = range(7)


@dataclass
class RenderTimings:
    """Milliseconds per stage of the last frame (wall clock, each stage ended by glFinish)."""

    primary_ms: float = 0.0
    smoothing_ms: float = 0.0
    reflection_ms: float = 0.0
    readback_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.primary_ms + self.smoothing_ms + self.reflection_ms + self.readback_ms


@dataclass
class PackedScene:
    """Scene data as the float32 arrays the shader's storage buffers hold."""

    spheres: NDArray[np.float32]
    quads: NDArray[np.float32]
    materials: NDArray[np.float32]
    triangle_positions: NDArray[np.float32]
    triangle_normals: NDArray[np.float32]
    nodes: NDArray[np.void]
    bvh_build_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)


def pack_scene(scene: Scene) -> PackedScene:
    """Flatten a scene for upload; mesh triangles are reordered by a freshly built BVH."""
    spheres: list[list[float]] = []
    quads: list[list[float]] = []
    materials: list[list[float]] = []
    meshes: list[tuple[int, Mesh]] = []
    for object_id, obj in enumerate(scene.objects):
        materials.append([*obj.material.albedo, obj.material.reflectivity])
        if isinstance(obj, Sphere):
            spheres += [[*obj.center, obj.radius], [object_id, 0.0, 0.0, 0.0]]
        elif isinstance(obj, Quad):
            normal = np.cross(obj.edge_u, obj.edge_v)
            w = normal / np.dot(normal, normal)
            quads += [[*obj.corner, object_id], [*obj.edge_u, 0.0], [*obj.edge_v, 0.0], [*w, 0.0]]
        else:
            meshes.append((object_id, obj))
    positions, normals, nodes, build_s = _pack_triangles(meshes)
    return PackedScene(
        spheres=np.array(spheres or [[0.0] * 4], np.float32),
        quads=np.array(quads or [[0.0] * 4], np.float32),
        materials=np.array(materials or [[0.0] * 4], np.float32),
        triangle_positions=positions,
        triangle_normals=normals,
        nodes=nodes,
        bvh_build_s=build_s,
        counts={
            "spheres": len(spheres) // 2,
            "quads": len(quads) // 4,
            "triangles": len(positions) // 3 if len(meshes) else 0,
            "objects": len(scene.objects),
        },
    )


def _pack_triangles(
    meshes: list[tuple[int, Mesh]],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.void], float]:
    if not meshes:
        empty = np.zeros((1, 4), np.float32)
        return empty, empty, np.zeros(1, NODE_DTYPE), 0.0
    corners = np.concatenate([mesh.vertices[mesh.faces] for _, mesh in meshes])  # (T, 3, 3)
    corner_normals = np.concatenate([mesh.vertex_normals[mesh.faces] for _, mesh in meshes])
    ids = np.concatenate([np.full(len(mesh.faces), object_id) for object_id, mesh in meshes])
    start = time.perf_counter()
    bvh = build_bvh(corners[:, 0], corners[:, 1], corners[:, 2])
    build_s = time.perf_counter() - start
    corners, corner_normals, ids = corners[bvh.order], corner_normals[bvh.order], ids[bvh.order]
    positions = np.zeros((len(ids), 3, 4), np.float32)
    positions[..., :3] = corners
    positions[:, 0, 3] = ids
    normals = np.zeros((len(ids), 3, 4), np.float32)
    normals[..., :3] = corner_normals
    return positions.reshape(-1, 4), normals.reshape(-1, 4), bvh.nodes, build_s


class Raytracer:
    """Renders layer sets of one scene for any camera and resolution."""

    def __init__(self, scene: Scene, ctx: moderngl.Context | None = None) -> None:
        self.scene = scene
        self.ctx = ctx or create_context()
        self.packed = pack_scene(scene)
        self.timings = RenderTimings()
        defines = {
            "NUM_SPHERES": self.packed.counts["spheres"],
            "NUM_QUADS": self.packed.counts["quads"],
            "NUM_TRIANGLES": self.packed.counts["triangles"],
            "NUM_OBJECTS": self.packed.counts["objects"],
            "LOCAL_X": LOCAL_SIZE[0],
            "LOCAL_Y": LOCAL_SIZE[1],
        }
        self.primary = compute_program(self.ctx, SHADER_DIR, "raytrace", {**defines, "PRIMARY_PASS": 1})
        self.reflection = compute_program(
            self.ctx, SHADER_DIR, "raytrace", {**defines, "REFLECTION_PASS": 1}
        )
        self.smoother = NormalSmoother(self.ctx)
        self._buffers = [
            self.ctx.buffer(array.tobytes())
            for array in (
                self.packed.nodes,
                self.packed.triangle_positions,
                self.packed.triangle_normals,
                self.packed.spheres,
                self.packed.quads,
                self.packed.materials,
            )
        ]
        self.environment = self._upload_environment(scene.environment.image)
        self._images: list[moderngl.Texture] = []
        self._set_scene_uniforms()

    def _upload_environment(self, image: NDArray[np.float32]) -> moderngl.Texture:
        rgba = np.ones((*image.shape[:2], 4), np.float32)
        rgba[..., :3] = image
        texture = self.ctx.texture((image.shape[1], image.shape[0]), 4, rgba.tobytes(), dtype="f4")
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def _set_scene_uniforms(self) -> None:
        light = self.scene.light
        light_to = -normalize(np.asarray(light.direction, np.float64))
        for program in (self.primary, self.reflection):
            program["light_to"] = tuple(light_to)
            program["light_color"] = tuple(light.color)
            program["ambient"] = float(light.ambient)
            program["environment"] = 0

    def _working_images(self, width: int, height: int) -> list[moderngl.Texture]:
        if not self._images or self._images[0].size != (width, height):
            for image in self._images:
                image.release()
            self._images = [self.ctx.texture((width, height), 4, dtype="f4") for _ in range(7)]
        return self._images

    def render(
        self, camera: Camera, width: int, height: int, smooth_normals: str = "off"
    ) -> LayerSet:
        """Trace one layer set for ``camera`` at ``width`` x ``height`` pixels."""
        if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
            raise ValueError(f"resolution must be within 1..{MAX_IMAGE_SIDE}, got {width}x{height}")
        if smooth_normals not in SMOOTHING_MODES:
            raise ValueError(f"smooth_normals must be one of {SMOOTHING_MODES}, got {smooth_normals!r}")
        images = self._working_images(width, height)
        view = camera.view()
        proj = camera.proj(width / height)
        groups = (-(-width // LOCAL_SIZE[0]), -(-height // LOCAL_SIZE[1]))
        for binding, buffer in enumerate(self._buffers):
            buffer.bind_to_storage_buffer(binding)
        self.environment.use(0)

        start = time.perf_counter()
        self._run_primary(camera, view, proj, width, height, images, groups)
        after_primary = time.perf_counter()
        reflection_normals = images[NORMAL]
        if smooth_normals != "off":
            self.smoother.run(smooth_normals, images[NORMAL], images[POSITION], images[REFLECTION_NORMAL])
            self.ctx.memory_barrier()
            reflection_normals = images[REFLECTION_NORMAL]
        self.ctx.finish()
        after_smoothing = time.perf_counter()
        self._run_reflection(camera, width, height, images, reflection_normals, groups)
        after_reflection = time.perf_counter()
        layers = self._read_back(images, reflection_normals is not images[NORMAL], view, proj, camera)
        layers.smooth_normals = smooth_normals
        end = time.perf_counter()
        self.timings = RenderTimings(
            primary_ms=1e3 * (after_primary - start),
            smoothing_ms=1e3 * (after_smoothing - after_primary),
            reflection_ms=1e3 * (after_reflection - after_smoothing),
            readback_ms=1e3 * (end - after_reflection),
        )
        return layers

    def _run_primary(
        self,
        camera: Camera,
        view: NDArray[np.float64],
        proj: NDArray[np.float64],
        width: int,
        height: int,
        images: list[moderngl.Texture],
        groups: tuple[int, int],
    ) -> None:
        right, up, back = camera.basis()
        program = self.primary
        program["eye"] = tuple(camera.eye)
        program["pixel_right"] = tuple(right / proj[0, 0])
        program["pixel_up"] = tuple(up / proj[1, 1])
        program["forward"] = tuple(-back)
        program["image_size"] = (width, height)
        for unit in (COLOR, POSITION, NORMAL):
            images[unit].bind_to_image(unit, read=False, write=True)
        program.run(*groups)
        self.ctx.memory_barrier()
        self.ctx.finish()

    def _run_reflection(
        self,
        camera: Camera,
        width: int,
        height: int,
        images: list[moderngl.Texture],
        reflection_normals: moderngl.Texture,
        groups: tuple[int, int],
    ) -> None:
        program = self.reflection
        program["eye"] = tuple(camera.eye)
        program["image_size"] = (width, height)
        for unit in (COLOR, POSITION, NORMAL):
            images[unit].bind_to_image(unit, read=True, write=False)
        reflection_normals.bind_to_image(REFLECTION_NORMAL, read=True, write=False)
        for unit in (REFLECTED_COLOR, REFLECTED_POSITION, FINAL):
            images[unit].bind_to_image(unit, read=False, write=True)
        program.run(*groups)
        self.ctx.memory_barrier()
        self.ctx.finish()

    def _read_back(
        self,
        images: list[moderngl.Texture],
        smoothed: bool,
        view: NDArray[np.float64],
        proj: NDArray[np.float64],
        camera: Camera,
    ) -> LayerSet:
        width, height = images[0].size

        def read(unit: int) -> NDArray[np.float32]:
            array = np.empty((height, width, 4), np.float32)
            images[unit].read_into(array)
            return array

        color, position, normal = read(COLOR), read(POSITION), read(NORMAL)
        reflected_color, reflected_position, final = read(REFLECTED_COLOR), read(REFLECTED_POSITION), read(FINAL)
        reflection_normal = read(REFLECTION_NORMAL)[..., :3] if smoothed else normal[..., :3]
        return LayerSet(
            diffuse_color=color[..., :3],
            diffuse_position=position[..., :3],
            normal=normal[..., :3],
            reflection_normal=reflection_normal,
            reflected_color=reflected_color[..., :3],
            reflected_position=reflected_position[..., :3],
            reflectivity=color[..., 3],
            object_id=normal[..., 3].astype(np.int32),
            background=position[..., 3] < 0.0,
            reflection_escaped=reflected_color[..., 3] > 0.5,
            final=final[..., :3],
            view=view,
            proj=proj,
            eye=camera.eye.copy(),
        )

    def release(self) -> None:
        for resource in [*self._buffers, *self._images, self.environment]:
            resource.release()
        self._images = []
