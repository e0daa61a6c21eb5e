"""Raytracer speed: ms/frame at 1280x720, BVH build time and time to first frame.

Usage: python bench/raytrace.py [--width 1280 --height 720 --runs 7 --no-record]

Scenes: the built-in ``thesis`` and ``rough`` scenes, and ``mesh70k``: the thesis room with
its two spheres plus a generated smooth 70,000-triangle mesh (the scene measured in
MEASUREMENTS.md). Results are printed and appended to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import moderngl
import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, median_ms
from rwarp.common.gl import create_context
from rwarp.common.scene import Material, Mesh, Scene
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

STAGE_COLUMNS = ("total_ms", "primary_ms", "smoothing_ms", "reflection_ms", "readback_ms")
TARGETS_MS = {"thesis": 60.0, "mesh70k": 200.0}
BVH_TARGET_S = 0.3


def wavy_torus(rings: int = 250, segments: int = 140) -> trimesh.Trimesh:
    """A smooth torus with gentle waves: 2 * rings * segments triangles (70,000 by default)."""
    u = np.linspace(0, 2 * np.pi, rings, endpoint=False)
    v = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    tube = 0.55 + 0.06 * np.sin(5 * uu) * np.cos(3 * vv)
    x = (1.4 + tube * np.cos(vv)) * np.cos(uu)
    z = (1.4 + tube * np.cos(vv)) * np.sin(uu)
    y = tube * np.sin(vv)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = i * segments + j
    b = ((i + 1) % rings) * segments + j
    c = ((i + 1) % rings) * segments + (j + 1) % segments
    d = i * segments + (j + 1) % segments
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    return trimesh.Trimesh(vertices, faces, process=False)


def mesh70k_scene() -> Scene:
    base = builtin_scene("thesis")
    torus = wavy_torus()
    torus.apply_transform(trimesh.transformations.rotation_matrix(0.5, [1, 0, 0]))
    torus.apply_translation([0.0, 1.6, -1.0])
    mesh = Mesh(
        np.asarray(torus.vertices),
        np.asarray(torus.faces),
        np.asarray(torus.vertex_normals),
        Material((0.8, 0.7, 0.5), 0.5),
        name="wavy_torus",
    )
    return dataclasses.replace(base, objects=(*base.objects, mesh), name="mesh70k")


def bench_scene(
    ctx: moderngl.Context, scene: Scene, width: int, height: int, runs: int, smooth: str
) -> dict[str, float]:
    start = time.perf_counter()
    tracer = Raytracer(scene, ctx)
    tracer.render(scene.camera, width, height, smooth)
    first_frame_s = time.perf_counter() - start
    out = tracer.allocate_host_frame(width, height)
    tracer.render(scene.camera, width, height, smooth, out)  # warm-up
    totals, stages = [], {"primary": [], "smoothing": [], "reflection": [], "readback": []}
    for _ in range(runs):
        begin = time.perf_counter()
        tracer.render(scene.camera, width, height, smooth, out)
        totals.append(time.perf_counter() - begin)
        for stage in stages:
            stages[stage].append(getattr(tracer.timings, f"{stage}_ms") / 1e3)
    result = {
        "triangles": float(tracer.packed.counts["triangles"]),
        "bvh_build_s": tracer.packed.bvh_build_s,
        "first_frame_s": first_frame_s,
        "total_ms": median_ms(totals),
        **{f"{stage}_ms": median_ms(samples) for stage, samples in stages.items()},
    }
    tracer.release()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    scenes = {
        "thesis": builtin_scene("thesis"),
        "rough": builtin_scene("rough"),
        "mesh70k": mesh70k_scene(),
    }
    rows = []
    for name, scene in scenes.items():
        for smooth in ("off", "thesis", "aware") if name == "rough" else ("off",):
            result = bench_scene(ctx, scene, args.width, args.height, args.runs, smooth)
            target = TARGETS_MS.get(name) if smooth == "off" else None
            verdict = (
                ""
                if target is None
                else f"≤ {target:.0f}: " + ("met" if result["total_ms"] <= target else "MISSED")
            )
            row = [name, smooth, f"{result['triangles']:.0f}"]
            row += [f"{result[key]:.1f}" for key in STAGE_COLUMNS]
            row += [f"{result['bvh_build_s']:.3f}", f"{result['first_frame_s']:.2f}", verdict]
            print(" | ".join(row), flush=True)
            rows.append(row)
    header = (
        f"Raytrace at {args.width}x{args.height}, median of {args.runs} frames after one warm-up, "
        "host memory reused between frames (`render(out=...)`); stage times end with glFinish; "
        "`readback` copies all layers to numpy (without smoothing, primary and reflection run "
        f"fused and are counted as primary). Targets: thesis ≤ 60 ms, mesh70k ≤ 200 ms, "
        f"BVH build ≤ {BVH_TARGET_S} s.\n\n"
    )
    columns = ["scene", "smoothing", "triangles", "total ms", "primary", "smoothing", "reflection"]
    columns += ["readback", "BVH build s", "first frame s", "target"]
    body = header + markdown_table(columns, rows)
    if not args.no_record:
        append_section("Raytracer", "python bench/raytrace.py", machine_description(ctx), body)


if __name__ == "__main__":
    main()
