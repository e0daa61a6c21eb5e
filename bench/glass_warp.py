"""Refraction in the warp: accuracy on the refractive pixels against raytraced truth, and what
glass costs the warp and the packed raytrace (issue 21's targets), each comparison in one run.

Usage: python bench/glass_warp.py [--skip-harness] [--runs 5] [--no-record]

1. After a move (5 % of the viewing distance sideways + 3 deg, and 10 % + 6 deg) at 480x270:
   PSNR on the refractive pixels of stale, diffuse (the refraction kept on the surface) and
   full, for a glass sphere, a slab, a thick block and a thin sheet in front of coloured
   stripes (tests/glass_scenes.py). Target: full >= diffuse + 4 dB (sphere, slab, mesh).
2. Time: the built-in ``glass`` room against the same room with every transmission set to 0,
   alternating: the packed raytrace at 1280x720 (target <= 2x), the reference's upload (its
   textures and the unpack passes), the full warp at 1280x720 from a reference with the
   guard band, after the 5 % + 3 deg move (target <= 1.3x), and upload and warp together
   (held to the warp's target too: a received frame is uploaded before it is warped).
3. The harness on bench/scenes/glass_sphere.json, small_glass_sphere.json and water_bunny.json
   (striped walls, a glass sphere of ior 1.5, the same at half its size, a water bunny of ior
   1.33; the bunny needs ../shared/assets), plain_room_glass.json (a glass sphere and water
   spot before three plain walls, red, grey and green) and examples/glass.json (a glass
   sphere, water spot and a sheet before coloured walls, lit by the studio HDR): orbit from
   each scene's own camera (the harness's default) and from the built-in scenes' start
   camera, 320x180, 50 ms one way, server 60 ms, --no-predict, then with prediction.
   Targets: full's refractive PSNR >= diffuse's + 3 dB and >= stale's + 6 dB; with
   prediction at least as good as without.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.warp import GUARD_BAND, moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.client.warp_upload import upload_arrays
from rwarp.common.camera import Camera, guard_band
from rwarp.common.gl import create_context
from rwarp.common.layers import LayerSet
from rwarp.common.scene import Scene
from rwarp.harness.metrics import psnr
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
from tests.glass_scenes import glass_camera, glass_room

ROOT = Path(__file__).resolve().parents[1]
MOVES = ((0.05, 3.0), (0.1, 6.0))
KINDS = ("sphere", "slab", "mesh", "sheet")
HARNESS = [
    "--path", "orbit", "--seconds", "1.5", "--width", "320", "--height", "180",
    "--latency-ms", "50", "--render-ms", "60", "--methods", "stale,diffuse,full",
    "--no-report", "--no-flip",
]  # fmt: skip


ACCURACY_COLUMNS = [
    "glass", "move", "stale", "diffuse", "full", "full - diffuse", "full - stale", "target",
]  # fmt: skip
HARNESS_COLUMNS = [
    "scene", "start camera", "stale", "diffuse", "full", "full - diffuse", "full - stale",
    "full, predicting", "target",
]  # fmt: skip


@dataclasses.dataclass(frozen=True)
class MovedView:
    """One glass room warped to one move: its tracer, the pipeline holding the lossless
    reference from the room's camera, the moved camera and the truth raytraced there."""

    kind: str
    move: str
    tracer: Raytracer
    pipeline: WarpPipeline
    glass_id: int
    target: Camera
    truth: LayerSet


def moved_views(
    ctx: object, width: int, height: int, kinds: tuple[str, ...] = KINDS
) -> Iterator[MovedView]:
    """The rooms of tests/glass_scenes.py (``kinds``) after each of ``MOVES``."""
    for kind in kinds:
        camera = glass_camera()
        scene = glass_room(kind, camera)
        tracer = Raytracer(scene, ctx)  # type: ignore[arg-type]
        pipeline = WarpPipeline(ctx)  # type: ignore[arg-type]
        try:
            pipeline.upload(tracer.render_packed(camera, width, height, "off", "lossless"))
            for share, degrees in MOVES:
                target = moved_camera(camera, share, degrees)
                truth = tracer.render(target, width, height, "off")
                move = f"{100 * share:g} % + {degrees:g}°"
                yield MovedView(kind, move, tracer, pipeline, len(scene.objects) - 1, target, truth)
        finally:
            pipeline.release()
            tracer.release()


def accuracy_rows(ctx: object, width: int, height: int) -> list[list[str]]:
    rows = []
    for view in moved_views(ctx, width, height):
        scores = {}
        for method in ("stale", "diffuse", "full"):
            result = view.pipeline.warp(view.target, width, height, WarpSettings(method))
            mask = (view.truth.object_id == view.glass_id) & ~result.undefined
            scores[method] = psnr(result.color, view.truth.final, mask)
        gain = scores["full"] - scores["diffuse"]
        verdict = "-" if view.kind == "sheet" else ("met" if gain >= 4.0 else "MISSED")
        rows.append([
            view.kind, view.move, *(f"{scores[m]:.2f}" for m in scores),
            f"{gain:+.2f}", f"{scores['full'] - scores['stale']:+.2f}", verdict,
        ])  # fmt: skip
        print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    return rows


def without_glass(scene: Scene) -> Scene:
    objects = tuple(
        dataclasses.replace(o, material=dataclasses.replace(o.material, transmission=0.0))
        for o in scene.objects
    )
    return dataclasses.replace(scene, objects=objects, name=scene.name + " made diffuse")


def timing_rows(ctx: object, runs: int) -> list[list[str]]:
    """Packed raytrace and full warp, glass against none: both scenes held at once and timed
    in alternation, so that the machine's drift falls on both alike."""
    width, height = 1280, 720
    held = {}
    for glass in (False, True):
        scene = builtin_scene("glass")
        scene = scene if glass else without_glass(scene)
        tracer = Raytracer(scene, ctx)  # type: ignore[arg-type]
        reference, ref_w, ref_h = guard_band(scene.camera, width, height, GUARD_BAND)
        out = tracer.allocate_packed_frame(ref_w, ref_h)
        frame = tracer.render_packed(reference, ref_w, ref_h, "off", "lossless", out)  # compiles
        pipeline = WarpPipeline(ctx)  # type: ignore[arg-type]
        pipeline.upload(frame)
        target = moved_camera(scene.camera)
        pipeline.warp(target, width, height, WarpSettings("full"))  # compiles
        held[glass] = (tracer, reference, ref_w, ref_h, out, pipeline, target)
    found: dict[tuple[str, bool], list[float]] = {}
    for _ in range(runs):
        for glass, (tracer, reference, ref_w, ref_h, out, pipeline, target) in held.items():
            start = time.perf_counter()
            frame = tracer.render_packed(reference, ref_w, ref_h, "off", "lossless", out)
            found.setdefault(("raytrace", glass), []).append(time.perf_counter() - start)
            arrays = upload_arrays(frame)  # as the receiver's decoder leaves them
            pipeline.upload(frame, arrays)
            found.setdefault(("upload", glass), []).append(pipeline.upload_ms / 1e3)
            start = time.perf_counter()
            pipeline.warp(target, width, height, WarpSettings("full"))
            found.setdefault(("warp", glass), []).append(time.perf_counter() - start)
            per_frame = found[("upload", glass)][-1] + found[("warp", glass)][-1]
            found.setdefault(("upload + warp", glass), []).append(per_frame)
    for tracer, *_, pipeline, _ in held.values():
        pipeline.release()
        tracer.release()
    rows = []
    limits = (("raytrace", 2.0), ("upload", None), ("warp", 1.3), ("upload + warp", 1.3))
    for what, limit in limits:
        plain = 1e3 * statistics.median(found[(what, False)])
        glassy = 1e3 * statistics.median(found[(what, True)])
        ratio = glassy / plain
        verdict = "" if limit is None else "met" if ratio <= limit else "MISSED"
        rows.append([
            what, f"{plain:.1f}", f"{glassy:.1f}", f"{ratio:.2f}",
            "" if limit is None else f"<= {limit:g}x", verdict,
        ])  # fmt: skip
        print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    return rows


# The harness starts at the scene file's camera; the built-in scenes' start camera, from which
# these spheres are small, is measured too.
START_CAMERAS = {
    "the scene's": [],
    "built-in": ["--eye", "0,5,9", "--target", "0,1,-1", "--fov", "60"],
}


def harness_scores(scene: Path, predict: bool, camera: list[str]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as out:
        args = ["--scene", str(scene), *HARNESS, *camera, "--out", out]
        args += [] if predict else ["--no-predict"]
        subprocess.run([sys.executable, "-m", "rwarp", "harness", *args], check=True)
        summary = json.loads((Path(out) / "summary.json").read_text())
    return {m: float(v["psnr_refractive"]) for m, v in summary["methods"].items()}


def scene_data(scene: Path) -> dict[str, Any]:
    """A scene file's JSON with its file paths (meshes, environment) made absolute, so that a
    copy of it, or of its objects, may live in another folder."""
    data: dict[str, Any] = json.loads(scene.read_text())
    for item in [data.get("environment", {}), *data["objects"]]:
        if "path" in item:
            item["path"] = str((scene.parent / item["path"]).resolve())
    return data


def renamed_copy(scene: Path, folder: Path, name: str) -> Path:
    """``scene`` as ``folder/name.json``: a server offers a file by its stem, and
    examples/glass.json's is a built-in scene's name."""
    copy = folder / f"{name}.json"
    copy.write_text(json.dumps(scene_data(scene)))
    return copy


def harness_rows() -> tuple[list[list[str]], dict[str, dict[str, float]]]:
    rows, charted = [], {}
    with tempfile.TemporaryDirectory() as folder:
        copies = Path(folder)
        scenes = {name: ROOT / "bench" / "scenes" / f"{name}.json"
                  for name in ("glass_sphere", "small_glass_sphere", "water_bunny",
                               "plain_room_glass")}  # fmt: skip
        # A glass sphere, water (spot) and a sheet before coloured walls, in the studio HDR.
        scenes["examples/glass"] = renamed_copy(ROOT / "examples" / "glass.json", copies, "example")
        for (name, scene), (camera, options) in itertools.product(
            scenes.items(), START_CAMERAS.items()
        ):
            plain = harness_scores(scene, False, options)
            predicted = harness_scores(scene, True, options)
            charted[f"{name}, {camera}"] = plain
            over_diffuse = plain["full"] - plain["diffuse"]
            over_stale = plain["full"] - plain["stale"]
            met = over_diffuse >= 3.0 and over_stale >= 6.0 and predicted["full"] >= plain["full"]
            rows.append([
                name, camera, *(f"{plain[m]:.2f}" for m in ("stale", "diffuse", "full")),
                f"{over_diffuse:+.2f}", f"{over_stale:+.2f}", f"{predicted['full']:.2f}",
                "met" if met else "MISSED",
            ])  # fmt: skip
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    return rows, charted


def chart(accuracy: list[list[str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(MOVES), figsize=(10, 3.6), sharey=True)
    for ax, move in zip(axes, sorted({row[1] for row in accuracy}), strict=True):
        rows = [row for row in accuracy if row[1] == move]
        x = np.arange(len(rows))
        for offset, (column, method) in enumerate(((2, "stale"), (3, "diffuse"), (4, "full"))):
            values = [float(row[column]) for row in rows]
            ax.bar(x + 0.27 * (offset - 1), values, 0.27, label=method)
        ax.set_xticks(x, [row[0] for row in rows])
        ax.set_title(f"after {move}")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("refractive PSNR (dB)")
    axes[0].legend(fontsize="small")
    fig.suptitle("Refraction in the warp: refractive pixels against raytraced truth")
    save_chart(fig, path)


def example_figures(ctx: object, width: int = 480, height: int = 270) -> str:
    """examples/glass.json rendered (docs/images/glass_example.png) and warped after the 5 % +
    3 deg move (docs/images/glass_warp.png: truth, stale, diffuse, full); the caption's dB are
    PSNR on the refractive pixels."""
    from PIL import Image

    from rwarp.server.builtin_scenes import load_scene

    scene = load_scene(str(ROOT / "examples" / "glass.json"))
    tracer = Raytracer(scene, ctx)  # type: ignore[arg-type]
    images = ROOT / "docs" / "images"

    def png(color: np.ndarray) -> Image.Image:
        return Image.fromarray((np.clip(color, 0.0, 1.0) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8))

    png(tracer.render(scene.camera, width, height, "off").final).save(images / "glass_example.png")
    pipeline = WarpPipeline(ctx)  # type: ignore[arg-type]
    reference, ref_w, ref_h = guard_band(scene.camera, width, height, GUARD_BAND)
    pipeline.upload(tracer.render_packed(reference, ref_w, ref_h, "off", "lossless"))
    target = moved_camera(scene.camera)
    truth = tracer.render(target, width, height, "off")
    glass = np.isin(
        truth.object_id, [i for i, o in enumerate(scene.objects) if o.material.transmission > 0]
    )
    panels, caption = [truth.final], []
    for method in ("stale", "diffuse", "full"):
        result = pipeline.warp(target, width, height, WarpSettings(method))
        panels.append(result.color.copy())
        caption.append(
            f"{method} {psnr(result.color, truth.final, glass & ~result.undefined):.2f} dB"
        )
    png(np.concatenate(panels, axis=1)).save(images / "glass_warp.png")
    pipeline.release()
    tracer.release()
    return ", ".join(caption)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--skip-harness", action="store_true")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    accuracy = accuracy_rows(ctx, 480, 270)
    timing = timing_rows(ctx, args.runs)
    body = (
        "Refractive pixels (primary hit on glass) after a move at 480x270, PSNR against a "
        "fresh raytrace; lossless reference, full with its defaults (20 steps). Target: full "
        ">= diffuse + 4 dB on the sphere, slab and mesh.\n\n"
        + markdown_table(ACCURACY_COLUMNS, accuracy)
        + "\n\n![glass_warp.png](bench/charts/glass_warp.png)\n\nTime, the built-in glass room "
        "against the same room with its transmission set to 0, both held at once and timed "
        f"in alternation, median of {args.runs} after a warm-up: the packed raytrace "
        "of the reference (1280x720 with the guard band of bench/warp.py), its upload to the "
        "client's textures with the unpack passes (once per received frame), the full warp to "
        "1280x720 after the 5 % + 3° move, and upload and warp together (what a display frame "
        "that shows a new reference costs the client).\n\n"
        + markdown_table(["stage", "no glass ms", "glass ms", "ratio", "target", ""], timing)
    )
    chart(accuracy, ROOT / "bench" / "charts" / "glass_warp.png")
    caption = example_figures(ctx)
    body += (
        "\n\nexamples/glass.json at 480x270, warped after the 5 % + 3° move "
        f"(docs/images/glass_warp.png: truth, stale, diffuse, full), refractive PSNR: {caption}."
    )
    if not args.skip_harness:
        rows, _ = harness_rows()
        body += (
            "\n\nThe harness (`rwarp harness --scene bench/scenes/S.json "
            + " ".join(HARNESS)
            + " --no-predict`; examples/glass.json as a copy named example.json), "
            "refractive PSNR (psnr_refractive), from the scene's own "
            "camera (the default) and from the built-in scenes' start camera (`--eye 0,5,9 "
            "--target 0,1,-1 --fov 60`); the last column with prediction on. Targets: full "
            ">= diffuse + 3 dB and >= stale + 6 dB, prediction not worse.\n\n"
            + markdown_table(HARNESS_COLUMNS, rows)
        )
    print(body)
    if not args.no_record:
        command = "python bench/glass_warp.py" + (" --skip-harness" if args.skip_harness else "")
        append_section("Refraction in the warp", command, machine_description(ctx), body)


if __name__ == "__main__":
    main()
