"""Where the refraction warp fails: water (ior 1.33) of one size in the harness's room, shaped
from a sphere to the bunny, and what sets them apart (issue 21's water-like mesh target).

Usage: python bench/glass_meshes.py [--no-record]   (the bunny needs ../shared/assets)

Every scene is bench/scenes/water_bunny.json's room (coloured walls, floor, sky) with its
water replaced:

* ``sphere``: the analytic sphere of bench/scenes/glass_sphere.json at ior 1.33;
* ``sphere mesh``: the same sphere as a smooth mesh (icosphere, 5120 faces);
* ``ellipsoid mesh``: that mesh squashed to 1 x 0.55 x 0.7 (anisotropic curvature);
* ``blob mesh``: that mesh with low-frequency bumps (3 waves around, 2 up), squashed to 0.8;
* ``spot``: examples/spot (CC0, 5856 faces) at twice its size;
* ``bunny``: the 3k-triangle bunny of water_bunny.json;
* ``wavy pool``: a box of water on the floor (3 x 0.9 x 2.2) whose top carries waves 0.06
  high, 1.1 and 0.9 long, over floor tiles in the walls' colours (the OBJ's normals keep
  its edges sharp: the loader splits vertices there and smooths within each side).

For each: the harness (bench/glass_warp.py's command, --no-predict) gives refractive PSNR of
stale, diffuse and full; a packed raytrace at the harness's start camera (the room's own)
gives the share of refractive pixels whose path is direct, unfolded (one total reflection) or
held, and how far the shading normal turns from one texel to the next (median, degrees);
warps along the orbit (reference 0.19 s behind, the harness's typical age) split full's
squared error by those classes. The same orbit samples give a bound for any refraction
layer that stores light per reference texel: the light each glass texel's point shows *from
the new eye* (the nearest pixel of a 4x truth at the new camera: a light field over every
view direction, exact), resampled bilinearly to the display pixels that see the same object;
the reference's own composite resampled so is the ``diffuse`` figure it is compared with.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.glass_warp import harness_scores, scene_data
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.camera import Camera, guard_band
from rwarp.common.gl import create_context
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import HELD_BIT, ID_MASK, TRANSMISSIVE_BIT, UNFOLDED_BIT
from rwarp.harness.paths import harness_path
from rwarp.harness.settings import HarnessSettings
from rwarp.server.builtin_scenes import load_scene
from rwarp.server.raytracer import Raytracer
from tests.client.reference import clip_to_pixel, project
from tests.common.reference_codec import octahedral_vectors

ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / "bench" / "scenes" / "water_bunny.json"
WATER = {"albedo": [0.9, 0.95, 1.0], "transmission": 1.0, "ior": 1.33}
WIDTH, HEIGHT = 320, 180
COLUMNS = [
    "water", "stale", "diffuse", "full", "full - diffuse", "direct / unfolded / held px",
    "full's error: direct / unfolded / held", "normal turn per texel",
    "per-texel light: reference / exact from the new eye",
]  # fmt: skip


def write_pool(path: Path) -> list[dict[str, object]]:
    """The wavy pool as an OBJ at ``path`` (closed by position; a normal per corner, the
    waves' on top and flat on the sides and bottom), and its objects: the tiles under it,
    then the water."""
    n, (x0, x1), (z0, z1), (bottom, level, height) = 48, (-1.5, 1.5), (-1.1, 1.1), (0.02, 0.9, 0.06)
    kx, kz = 2 * np.pi / 1.1, 2 * np.pi / 0.9

    def top(x: float, z: float) -> float:
        return level + height * np.sin(kx * x) * np.cos(kz * z)

    def top_normal(x: float, z: float) -> tuple[float, ...]:
        slope_x = height * kx * np.cos(kx * x) * np.cos(kz * z)
        slope_z = -height * kz * np.sin(kx * x) * np.sin(kz * z)
        normal = np.array([-slope_x, 1.0, -slope_z])
        return tuple(normal / np.linalg.norm(normal))

    points: dict[tuple[float, ...], int] = {}
    normals: list[tuple[float, ...]] = []
    faces: list[str] = []

    def corner(point: tuple[float, float, float], normal: tuple[float, ...]) -> str:
        index = points.setdefault(tuple(np.round(point, 9)), len(points) + 1)
        normals.append(normal)
        return f"{index}//{len(normals)}"

    def quad(corners: list[tuple[float, float, float]], normal_of: object) -> None:
        ids = [corner(c, normal_of(c)) for c in corners]  # type: ignore[operator]
        faces.extend([f"f {ids[0]} {ids[1]} {ids[2]}", f"f {ids[0]} {ids[2]} {ids[3]}"])

    xs, zs = np.linspace(x0, x1, n + 1), np.linspace(z0, z1, n + 1)
    for i, j in itertools.product(range(n), range(n)):
        a, b, c, d = xs[i], xs[i + 1], zs[j], zs[j + 1]
        quad([(a, top(a, c), c), (a, top(a, d), d), (b, top(b, d), d), (b, top(b, c), c)],
             lambda p: top_normal(p[0], p[2]))  # fmt: skip
        quad([(a, bottom, c), (b, bottom, c), (b, bottom, d), (a, bottom, d)],
             lambda p: (0.0, -1.0, 0.0))  # fmt: skip
    edges = [
        ([(x, z1) for x in xs], (0.0, 0.0, 1.0)),
        ([(x, z0) for x in xs[::-1]], (0.0, 0.0, -1.0)),
        ([(x1, z) for z in zs[::-1]], (1.0, 0.0, 0.0)),
        ([(x0, z) for z in zs], (-1.0, 0.0, 0.0)),
    ]
    for along, outward in edges:
        for (a, c), (b, d) in itertools.pairwise(along):
            quad([(a, bottom, c), (b, bottom, d), (b, top(b, d), d), (a, top(a, c), c)],
                 lambda p, o=outward: o)  # fmt: skip
    lines = [f"v {p[0]:.9f} {p[1]:.9f} {p[2]:.9f}" for p in points]
    lines += [f"vn {v[0]:.9f} {v[1]:.9f} {v[2]:.9f}" for v in normals]
    path.write_text("\n".join(lines + faces) + "\n")
    colours = [[0.85, 0.2, 0.2], [0.95, 0.8, 0.2], [0.2, 0.7, 0.3], [0.2, 0.35, 0.85]]
    tiles: list[dict[str, object]] = [
        {"type": "quad", "corner": [x0 + 0.5 * i, 0.001, z1 - 0.55 * j], "edge_u": [0.5, 0, 0],
         "edge_v": [0, 0, -0.55], "material": {"albedo": colours[(i + j) % 4]}}
        for i, j in itertools.product(range(6), range(4))
    ]  # fmt: skip
    return [*tiles, {"type": "mesh", "path": str(path), "smooth": True, "material": WATER}]


def write_meshes(folder: Path) -> dict[str, list[dict[str, object]]]:
    """The water objects of the scenes (with what else a scene adds), meshes written as OBJ
    into ``folder``."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    v = sphere.vertices
    theta, phi = np.arccos(np.clip(v[:, 1], -1, 1)), np.arctan2(v[:, 2], v[:, 0])
    bumps = 1 + 0.12 * np.sin(2 * theta) * np.cos(3 * phi) + 0.06 * np.cos(3 * theta)
    shapes = {
        "sphere mesh": v,
        "ellipsoid mesh": v * (1.0, 0.55, 0.7),
        "blob mesh": v * bumps[:, None] * (1.0, 0.8, 1.0),
    }
    objects: dict[str, dict[str, object]] = {
        "sphere": {"type": "sphere", "center": [0, 1.1, 0], "radius": 1.0, "material": WATER},
    }
    for name, vertices in shapes.items():
        path = folder / (name.replace(" ", "_") + ".obj")
        trimesh.Trimesh(vertices, sphere.faces, process=False).export(path)
        objects[name] = {"type": "mesh", "path": str(path), "translate": [0, 1.1, 0],
                         "smooth": True, "material": WATER}  # fmt: skip
    spot = ROOT / "examples" / "spot" / "spot_triangulated.obj"
    objects["spot"] = {"type": "mesh", "path": str(spot), "scale": 2.0, "translate": [0, 1.4, 0],
                       "smooth": True, "material": WATER}  # fmt: skip
    objects["bunny"] = scene_data(ROOM)["objects"][-1]
    scenes = {name: [water] for name, water in objects.items()}
    scenes["wavy pool"] = write_pool(folder / "wavy_pool.obj")
    return scenes


def scene_file(folder: Path, name: str, water: list[dict[str, object]]) -> Path:
    room = scene_data(ROOM)
    room["objects"][-1:] = water
    path = folder / (name.replace(" ", "_") + ".json")
    path.write_text(json.dumps(room))
    return path


def classes(flags: np.ndarray) -> dict[str, np.ndarray]:
    glass = (flags & TRANSMISSIVE_BIT) != 0
    held = glass & ((flags & HELD_BIT) != 0)
    unfolded = glass & ((flags & UNFOLDED_BIT) != 0)
    return {"direct": glass & ~held & ~unfolded, "unfolded": unfolded, "held": held}


def harness_start(scene_path: Path) -> Camera:
    """The camera the harness starts its paths at for this scene (the room's own)."""
    settings = HarnessSettings(methods=()).at_scene_camera(load_scene(scene_path).camera)
    return settings.start_camera()


def normal_turn(ctx: object, scene_path: Path) -> float:
    """Median angle (degrees) between the shading normals of neighbouring glass texels at the
    harness's start camera."""
    tracer = Raytracer(load_scene(scene_path), ctx)  # type: ignore[arg-type]
    frame = tracer.render_packed(harness_start(scene_path), WIDTH, HEIGHT, "off", "lossless")
    tracer.release()
    flags = frame.planes["id_flags"]
    normals = octahedral_vectors(frame.planes["normal"], frame.quantisation.normal_bits)
    glass = (flags & TRANSMISSIVE_BIT) != 0
    angles = []
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):  # fmt: skip
        pair = glass[a] & glass[b] & ((flags[a] & ID_MASK) == (flags[b] & ID_MASK))
        cos = np.clip(np.sum(normals[a][pair] * normals[b][pair], axis=-1), -1.0, 1.0)
        angles.append(np.degrees(np.arccos(cos)))
    return float(np.median(np.concatenate(angles)))


def error_by_class(ctx: object, scene_path: Path) -> tuple[dict[str, float], dict[str, float]]:
    """Share of refractive pixels, and of full's squared error on them, per path class."""
    tracer = Raytracer(load_scene(scene_path), ctx)  # type: ignore[arg-type]
    pipeline = WarpPipeline(ctx)  # type: ignore[arg-type]
    orbit = harness_path("orbit", harness_start(scene_path))
    pixels = dict.fromkeys(("direct", "unfolded", "held"), 0.0)
    error = dict(pixels)
    for t in np.linspace(0.3, 1.5, 6):
        reference, current = orbit.at(t - 0.19), orbit.at(t)
        camera, width, height = guard_band(reference, WIDTH, HEIGHT, 0.3)
        pipeline.upload(tracer.render_packed(camera, width, height, "off", "lossless"))
        truth = tracer.render(current, WIDTH, HEIGHT, "off")
        flags = tracer.render_packed(current, WIDTH, HEIGHT, "off", "lossless").planes["id_flags"]
        result = pipeline.warp(current, WIDTH, HEIGHT, WarpSettings("full"))
        squared = np.mean((result.color - truth.final) ** 2, axis=-1)
        for name, mask in classes(flags).items():
            mask &= ~result.undefined
            pixels[name] += float(mask.sum())
            error[name] += float(squared[mask].sum())
    pipeline.release()
    tracer.release()
    total_px, total_error = sum(pixels.values()), sum(error.values())
    return ({k: v / total_px for k, v in pixels.items()},
            {k: v / total_error for k, v in error.items()})  # fmt: skip


def _pixel_coordinates(points: np.ndarray, layers: LayerSet) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (column, row) of world points in ``layers``' image, texel centres integral."""
    clip = project(points.astype(np.float64), 1.0, layers.view, layers.proj)
    row, col = np.moveaxis(clip_to_pixel(clip, layers.width, layers.height), -1, 0)
    return col - 0.5, row - 0.5


def _bilinear(image: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    c0 = np.floor(col).astype(int)
    r0 = np.floor(row).astype(int)
    total = np.zeros((*col.shape, 3))
    for dr, dc in itertools.product((0, 1), (0, 1)):
        weight = (col - c0 if dc else 1 - (col - c0)) * (row - r0 if dr else 1 - (row - r0))
        r = np.clip(r0 + dr, 0, image.shape[0] - 1)
        c = np.clip(c0 + dc, 0, image.shape[1] - 1)
        total += weight[..., None] * image[r, c]
    return total


def per_texel_bound(ctx: object, scene_path: Path, scale: int = 4) -> tuple[float, float]:
    """Refractive PSNR of light stored per reference texel and resampled to the display: the
    reference's composite, and the exact light each texel's point shows from the new eye."""
    scene = load_scene(scene_path)
    glass = [i for i, o in enumerate(scene.objects) if o.material.transmission > 0]
    tracer = Raytracer(scene, ctx)  # type: ignore[arg-type]
    orbit = harness_path("orbit", harness_start(scene_path))
    count, error = 0, np.zeros(2)
    for t in np.linspace(0.3, 1.5, 6):
        reference, current = orbit.at(t - 0.19), orbit.at(t)
        ref = tracer.render(*guard_band(reference, WIDTH, HEIGHT, 0.3), "off")
        truth = tracer.render(current, WIDTH, HEIGHT, "off")
        fine = tracer.render(current, scale * WIDTH, scale * HEIGHT, "off")
        col, row = _pixel_coordinates(ref.diffuse_position, fine)
        c = np.clip(np.round(col).astype(int), 0, fine.width - 1)
        r = np.clip(np.round(row).astype(int), 0, fine.height - 1)
        depth = np.linalg.norm(ref.diffuse_position - ref.eye, axis=-1)
        seen = (
            (fine.object_id[r, c] == ref.object_id)
            & (np.linalg.norm(fine.diffuse_position[r, c] - ref.diffuse_position, axis=-1)
               < 0.02 * depth)
            & np.isin(ref.object_id, glass)
        )  # fmt: skip
        exact = np.where(seen[..., None], fine.final[r, c], ref.final)
        col, row = _pixel_coordinates(truth.diffuse_position, ref)
        nearest = (np.clip(np.round(row).astype(int), 0, ref.height - 1),
                   np.clip(np.round(col).astype(int), 0, ref.width - 1))  # fmt: skip
        mask = np.isin(truth.object_id, glass) & (ref.object_id[nearest] == truth.object_id)
        want = np.clip(truth.final[mask], 0.0, 1.0)
        for k, light in enumerate((ref.final, exact)):
            got = np.clip(_bilinear(light, col, row)[mask], 0.0, 1.0)
            error[k] += float(np.sum(np.mean((got - want) ** 2, axis=-1)))
        count += int(mask.sum())
    tracer.release()
    psnr = 10.0 * np.log10(count / error)
    return float(psnr[0]), float(psnr[1])


def chart(names: list[str], gains: list[float], turns: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.8))
    bars = ax.bar(names, gains, color="tab:blue")
    ax.tick_params(axis="x", labelrotation=20)
    ax.axhline(3.0, color="tab:red", linestyle="--", label="target: full - diffuse >= 3 dB")
    for bar, turn in zip(bars, turns, strict=True):
        ax.annotate(f"{turn:.1f}°/texel", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                    ha="center", va="bottom", fontsize=8)  # fmt: skip
    ax.set_ylabel("refractive PSNR, full - diffuse (dB)")
    ax.set_title("Water (ior 1.33) in the harness's orbit: gain over the refraction on the surface")
    ax.legend(fontsize=8)
    save_chart(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    rows, gains, turns = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        for name, water in write_meshes(Path(folder)).items():
            path = scene_file(Path(folder), name, water)
            scores = harness_scores(path, False, [])
            share, error = error_by_class(ctx, path)
            turn = normal_turn(ctx, path)
            bound = per_texel_bound(ctx, path)
            gain = scores["full"] - scores["diffuse"]
            gains.append(gain)
            turns.append(turn)
            rows.append([
                name, *(f"{scores[m]:.2f}" for m in ("stale", "diffuse", "full")), f"{gain:+.2f}",
                " / ".join(f"{100 * share[k]:.0f} %" for k in share),
                " / ".join(f"{100 * error[k]:.0f} %" for k in error), f"{turn:.2f}°",
                f"{bound[0]:.2f} / {bound[1]:.2f}",
            ])  # fmt: skip
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    chart([r[0] for r in rows], gains, turns, ROOT / "bench" / "charts" / "glass_meshes.png")
    body = (
        "Water (ior 1.33) of one size in bench/scenes/water_bunny.json's room, the harness "
        "(`rwarp harness` with bench/glass_warp.py's arguments, --no-predict): refractive "
        "PSNR. Path classes of the refractive pixels (direct: light leaves at the first "
        "surface it meets inside; unfolded: after one total reflection; held: after more, or "
        "never) and full's squared error split by them, from warps along the orbit with the "
        "reference 0.19 s behind; the normal's turn between neighbouring glass texels at the "
        "start camera; light stored per reference texel and resampled to the display (the "
        "reference's composite, and the exact light each texel's point shows from the new eye: "
        "what any layer of light sampled per texel gives at best). The harness starts at the "
        "room's own camera (its default since 2026-12-24; earlier sections: the built-in "
        "scenes' start camera 0,5,9).\n\n"
        + markdown_table(COLUMNS, rows)
        + "\n\n![glass_meshes.png](bench/charts/glass_meshes.png)"
    )
    print(body)
    if not args.no_record:
        append_section("Refraction: where the warp fails", "python bench/glass_meshes.py",
                       machine_description(ctx), body)  # fmt: skip


if __name__ == "__main__":
    main()
