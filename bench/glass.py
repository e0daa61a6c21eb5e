"""What glass costs the raytracer: a scene with glass against the same scene with its glass
made diffuse, in one run (issue 21's target: at most 2x at 1280x720).

Usage: python bench/glass.py [--width 1280 --height 720 --runs 5 --no-record]

Scenes: the built-in ``thesis`` room with a glass sphere (ior 1.5) in front of the mirror
spheres and a thin glass sheet (ior 1.5), then with a closed glass torus mesh (ior 1.33,
17,500 triangles) too; "diffuse" is the same scene with every transmission set to 0. The
float layers' composite (``Raytracer.render``, what ``rwarp render`` and the harness's
ground truth use), median of ``--runs`` frames after a warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table
from bench.raytrace import bench_scene, wavy_torus
from rwarp.common.gl import create_context
from rwarp.common.scene import Material, Mesh, Quad, Scene, Sphere
from rwarp.server.builtin_scenes import builtin_scene


def glass_scene(glass: bool, torus_too: bool = True) -> Scene:
    base = builtin_scene("thesis")
    transmission = 1.0 if glass else 0.0
    ball = Sphere(np.array([-0.9, 0.9, 1.2]), 0.8, Material((0.9, 0.9, 0.9), 0.0, transmission))
    sheet = Quad(
        np.array([0.6, 0.0, 1.6]),
        np.array([1.6, 0.0, -0.4]),
        np.array([0.0, 1.8, 0.0]),
        Material((0.9, 0.95, 0.9), 0.0, 0.8 * transmission),
    )
    torus = wavy_torus(125, 70)
    torus.apply_transform(trimesh.transformations.rotation_matrix(0.9, [1, 0, 0]))
    torus.apply_translation([1.2, 1.2, -0.2])
    mesh = Mesh(
        np.asarray(torus.vertices),
        np.asarray(torus.faces),
        np.asarray(torus.vertex_normals),
        Material((0.8, 0.9, 0.95), 0.0, transmission, 1.33),
        name="glass_torus",
    )
    name = ("glass" if glass else "glass made diffuse") + (", torus too" if torus_too else "")
    extra = (ball, sheet, mesh) if torus_too else (ball, sheet)
    return dataclasses.replace(base, objects=(*base.objects, *extra), name=name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    rows, verdicts = [], []
    for torus_too in (False, True):
        results: dict[bool, list[float]] = {}
        for glass in (False, True, False, True):  # alternating: the machine's drift cancels
            scene = glass_scene(glass, torus_too)
            measured = bench_scene(ctx, scene, args.width, args.height, args.runs, "off")
            results.setdefault(glass, []).append(measured["total_ms"])
            print(f"{scene.name}: {measured['total_ms']:.1f} ms", file=sys.stderr, flush=True)
        plain, glassy = min(results[False]), min(results[True])
        what = "sphere and sheet" + (" and torus" if torus_too else "")
        verdict = "met" if glassy <= 2 * plain else "MISSED"
        rows.append([what, f"{plain:.1f}", f"{glassy:.1f}", f"{glassy / plain:.2f}", verdict])
        verdicts.append(verdict)
    body = (
        f"Raytrace of the float layers at {args.width}x{args.height}: the thesis room with a "
        "glass sphere and a thin glass sheet, then with a 17,500-triangle glass torus (ior "
        f"1.33) too; median of {args.runs} frames, best of two alternating rounds. Target: "
        "glass at most 2x the same scene with its glass made diffuse.\n\n"
        + markdown_table(["glass", "diffuse ms", "glass ms", "ratio", "<= 2x"], rows)
    )
    print(body)
    if not args.no_record:
        command = f"python bench/glass.py --width {args.width} --height {args.height}"
        append_section("Glass in the raytracer", command, machine_description(ctx), body)


if __name__ == "__main__":
    main()
