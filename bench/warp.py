"""Client warp speed and accuracy at 1280x720, next to the raytrace of the same frame.

Usage: python bench/warp.py [--width 1280 --height 720 --runs 5 --no-record]
       python bench/warp.py --baseline REVISION [--rounds 4]

With ``--baseline`` the warp of this checkout is timed against the warp of an earlier git
revision in the same run: both trees run the same timing snippet (``BASELINE_SNIPPET``, which
copes with either upload API) alternately, ``--rounds`` times each, so that both see the same
machine at the same time (these machines drift by 20 % and more within minutes).

For each scene a reference is raytraced at the scene camera (with a 10 % guard band), the
display camera then moves sideways by 5 % of the viewing distance and turns by 3 degrees,
and the warp of the reference to the moved camera is timed per pass and scored against a
fresh raytrace there: PSNR over all pixels and over reflective pixels (where both the
ground truth and the warped source reflect), coverage and failed-search share.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, median_ms
from rwarp.client.warp import WarpPipeline, WarpResult, WarpSettings
from rwarp.common.camera import Camera, guard_band
from rwarp.common.gl import create_context
from rwarp.common.layers import LayerSet
from rwarp.harness.metrics import psnr
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

GUARD_BAND = 0.2
TARGET_FULL_20_MS = 80.0


def moved_camera(camera: Camera, shift: float = 0.05, turn_deg: float = 3.0) -> Camera:
    """Shift sideways by ``shift`` x the viewing distance and turn about the vertical axis."""
    right, _, _ = camera.basis()
    moved = camera.moved(shift * camera.focus * right)
    return moved.turned((0.0, 1.0, 0.0), float(np.radians(turn_deg)))


def score(
    result: WarpResult, truth: LayerSet, warped_reflective: NDArray[np.bool_]
) -> dict[str, float]:
    defined = ~result.undefined
    reflective = defined & (truth.reflectivity > 0) & warped_reflective
    return {
        "psnr": psnr(result.color, truth.final, defined),
        "psnr_reflective": psnr(result.color, truth.final, reflective),
        **result.stats(),
    }


def time_warp(
    pipeline: WarpPipeline,
    camera: Camera,
    width: int,
    height: int,
    settings: WarpSettings,
    runs: int,
) -> tuple[WarpResult, dict[str, float]]:
    pipeline.warp(camera, width, height, settings)  # compiles the programs
    timings_per_run: list[dict[str, float]] = []
    totals = []
    for _ in range(runs):
        start = time.perf_counter()
        result = pipeline.warp(camera, width, height, settings)
        totals.append(time.perf_counter() - start)
        timings_per_run.append(result.timings_ms)
        del result  # as a display loop does; kept results make each readback fault in new pages
    stages = {key for timings in timings_per_run for key in timings}
    timings = {
        key: float(np.median([run.get(key, 0.0) for run in timings_per_run])) for key in stages
    }
    timings["total"] = median_ms(totals)
    return pipeline.warp(camera, width, height, settings), timings


def bench_scene(
    ctx: moderngl.Context, name: str, width: int, height: int, runs: int
) -> list[list[str]]:
    scene = builtin_scene(name)
    tracer = Raytracer(scene, ctx)
    display = scene.camera
    reference_camera, ref_width, ref_height = guard_band(display, width, height, GUARD_BAND)
    reference = tracer.render_packed(reference_camera, ref_width, ref_height)
    moved = moved_camera(display)
    out = tracer.allocate_packed_frame(width, height)
    tracer.render_packed(moved, width, height, "off", out=out)
    raytrace = []
    for _ in range(runs):  # the product's raytrace: packed words, read back
        start = time.perf_counter()
        tracer.render_packed(moved, width, height, "off", out=out)
        raytrace.append(time.perf_counter() - start)
    raytrace_ms = median_ms(raytrace)
    truth = tracer.render(moved, width, height)
    pipeline = WarpPipeline(ctx)
    pipeline.upload(reference)
    pipeline.upload(reference)  # the second upload reuses the buffers, as in a stream
    upload_ms = pipeline.upload_ms
    source_reflects = reflective_source_mask(pipeline, moved, width, height)
    for _, settings in settings_grid():  # warm-up: programs, and malloc's mmap threshold
        pipeline.warp(moved, width, height, settings)
    rows = []
    for label, settings in settings_grid():
        result, timings = time_warp(pipeline, moved, width, height, settings, runs)
        scores = score(result, truth, source_reflects)
        passes = sum(v for k, v in timings.items() if k.startswith("splat") or k == "blend")
        rows.append(
            [
                name,
                label,
                f"{passes:.1f}",
                f"{sum(v for k, v in timings.items() if k.startswith('splat')):.1f}",
                f"{timings.get('blend', 0):.1f}",
                f"{timings.get('readback', 0):.1f}",
                f"{timings['total']:.1f}",
                f"{raytrace_ms:.1f}",
                f"{passes / raytrace_ms:.2f}",
                f"{scores['psnr']:.2f}",
                f"{scores['psnr_reflective']:.2f}",
                f"{scores['coverage']:.4f}",
                f"{scores['failed_share']:.4f}",
                f"{scores['mean_steps']:.2f}",
            ]
        )
        print(" | ".join(rows[-1]), flush=True)
    rows.append([name, f"upload {upload_ms:.1f} ms", *[""] * 12])
    pipeline.release()
    tracer.release()
    return rows


def reflective_source_mask(
    pipeline: WarpPipeline, camera: Camera, width: int, height: int
) -> NDArray[np.bool_]:
    """Display pixels whose warped source pixel reflects (the full method's search ran)."""
    return pipeline.warp(camera, width, height, WarpSettings("full", steps=0)).reflective


def settings_grid() -> list[tuple[str, WarpSettings]]:
    grid = [("stale", WarpSettings("stale")), ("diffuse", WarpSettings("diffuse"))]
    grid += [(f"full, {steps} steps", WarpSettings("full", steps=steps)) for steps in (5, 20, 100)]
    return grid


BASELINE_SNIPPET = """
import json, sys, time
sys.path.insert(0, ".")
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.camera import guard_band
from rwarp.common.gl import create_context
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
ctx = create_context()
scene = builtin_scene("thesis")
tracer = Raytracer(scene, ctx)
width, height = int(sys.argv[1]), int(sys.argv[2])
camera, ref_width, ref_height = guard_band(scene.camera, width, height, 0.2)
render = getattr(tracer, "render_packed", tracer.render)  # before the packed path: floats
reference = render(camera, ref_width, ref_height)
pipeline = WarpPipeline(ctx)
pipeline.upload(reference)
moved = moved_camera(scene.camera)
times = {}
for method in ("stale", "diffuse", "full"):
    settings = WarpSettings(method)
    pipeline.warp(moved, width, height, settings)
    samples = []
    for _ in range(7):
        start = time.perf_counter()
        pipeline.warp(moved, width, height, settings)
        samples.append(1e3 * (time.perf_counter() - start))
    times[method] = min(samples)
print(json.dumps(times))
"""


def compare_with_baseline(revision: str, width: int, height: int, rounds: int) -> str:
    """A table of this checkout's warp against ``revision``'s, measured alternately."""
    import json
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parents[1]
    results: dict[str, list[dict[str, float]]] = {"baseline": [], "this": []}
    with tempfile.TemporaryDirectory() as folder:
        tree = Path(folder) / "baseline"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(tree), revision],
            cwd=root, check=True, capture_output=True,
        )  # fmt: skip
        for floor in ("common", "server", "client", "harness"):
            # Revisions before the floors' links in rwarp/ mapped them with an import hook,
            # which would find this checkout's files: give the old tree the links.
            link = tree / "rwarp" / floor
            if not link.exists() and (tree / floor).is_dir():
                link.symlink_to(Path("..") / floor)
        try:
            for _ in range(rounds):
                for label, cwd in (("baseline", tree), ("this", root)):
                    output = subprocess.run(
                        [sys.executable, "-c", BASELINE_SNIPPET, str(width), str(height)],
                        cwd=cwd, check=True, capture_output=True, text=True,
                    ).stdout  # fmt: skip
                    results[label].append(json.loads(output.splitlines()[-1]))
                    print(label, results[label][-1], flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=root)
    rows = []
    for method in ("stale", "diffuse", "full"):
        before = [run[method] for run in results["baseline"]]
        after = [run[method] for run in results["this"]]
        ratios = [a / b for a, b in zip(after, before, strict=True)]
        rows.append(
            [
                method,
                f"{min(before):.1f}",
                f"{min(after):.1f}",
                f"{np.median(ratios):.2f} ({min(ratios):.2f}..{max(ratios):.2f})",
                f"{100 * (1 - float(np.median(ratios))):.0f} %",
            ]
        )
    return (
        f"Warp at {width}x{height} (thesis, guard band 0.2, 5 % move + 3° turn; the call, "
        f"readback included), this checkout against {revision}, {rounds} alternating rounds of "
        "7 warps per method in each tree; ms = fastest warp of all rounds, ratio = median "
        "(range) of the per-round ratios of the fastest warps.\n\n"
        + markdown_table(
            ["method", f"{revision} ms", "this ms", "ratio this / baseline", "faster by"], rows
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--baseline", help="git revision to time the warp against")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    if args.baseline:
        body = compare_with_baseline(args.baseline, args.width, args.height, args.rounds)
        print(body)
        if not args.no_record:
            command = f"python bench/warp.py --baseline {args.baseline} --rounds {args.rounds}"
            append_section(
                "Client warp against a baseline", command, machine_description(ctx), body
            )
        return
    rows = []
    for name in ("thesis", "rough"):
        rows += bench_scene(ctx, name, args.width, args.height, args.runs)
    columns = ["scene", "method", "passes ms", "splat", "fill + blend", "readback", "call ms"]
    columns += ["raytrace ms", "passes/raytrace", "PSNR", "PSNR refl.", "coverage", "failed"]
    columns += ["steps"]
    header = (
        f"Warp at {args.width}x{args.height}: reference at the scene camera with a "
        f"{GUARD_BAND:.0%} guard band, display moved 5 % sideways and turned 3°; median of "
        f"{args.runs} warps after a warm-up; passes = splat + fill/blend, each ended by "
        "glFinish (the GPU work of a display frame); readback = colour and diagnostics to "
        "numpy (headless runs only); call = the whole warp() call; raytrace = the same frame "
        "raytraced into packed words and read back (the server's work, 1280x720 without guard "
        "band); upload = one received frame's textures to the GPU and their unpack pass. "
        f"Target: full with 20 steps ≤ {TARGET_FULL_20_MS:.0f} ms.\n\n"
    )
    body = header + markdown_table(columns, rows)
    if not args.no_record:
        append_section("Client warp", "python bench/warp.py", machine_description(ctx), body)


if __name__ == "__main__":
    main()
