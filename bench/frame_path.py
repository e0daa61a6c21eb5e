"""The frame path, stage by stage: raytrace into packed words, read back, entropy-code, decode,
upload, warp -- the time a reference takes from the server's GPU to the client's display.

Usage: python bench/frame_path.py [--sizes 320x180,960x540,1280x720] [--runs 5] [--no-record]

For each scene (``thesis``, ``rough`` with aware smoothing, the 70,000-triangle ``mesh70k`` of
bench/raytrace.py) and size, the reference is traced at the scene camera (no guard band, so
the size is the size coded), the lossless codec encodes and decodes it as server and client
do (``encode_frame`` on the codec pool, a persistent ``FrameDecoder`` writing the warp's
texture layout), the client uploads it and warps it (full, 20 steps) to the moved camera of
bench/warp.py. Medians of ``--runs``. Beside it the float path ``rwarp render`` still uses
(trace into float layers and read all of them back), which is what every frame cost before
the trace wrote packed words. A stacked-bar chart goes to bench/charts/frame_path.png.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import moderngl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.raytrace import mesh70k_scene
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.client.warp_upload import UploadArrays, decode_targets, finish
from rwarp.common.frame_codec import FrameDecoder, encode_frame
from rwarp.common.gl import create_context
from rwarp.common.scene import Scene
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

CHART = Path(__file__).resolve().parent / "charts" / "frame_path.png"
STAGES = ("trace", "readback", "encode", "decode", "upload", "warp")
WARP = WarpSettings("full", steps=20)
WARM_UP = 3  # frames: a stream's steady state (the decoder's first frames fault pages in)


def scenes() -> list[tuple[str, Scene, str]]:
    return [
        ("thesis", builtin_scene("thesis"), "off"),
        ("rough", builtin_scene("rough"), "aware"),
        ("mesh70k", mesh70k_scene(), "off"),
    ]


def measure(
    ctx: moderngl.Context, scene: Scene, smooth: str, width: int, height: int, runs: int
) -> dict[str, float]:
    tracer = Raytracer(scene, ctx)
    pipeline = WarpPipeline(ctx)
    decoder = FrameDecoder()
    host = tracer.allocate_packed_frame(width, height)
    floats = tracer.allocate_host_frame(width, height)
    moved = moved_camera(scene.camera)
    samples: dict[str, list[float]] = {}

    def add(name: str, value: float) -> None:
        samples.setdefault(name, []).append(value)

    for run in range(runs + WARM_UP):  # the first runs compile and grow the heap: left out
        tracer.render(scene.camera, width, height, smooth, out=floats)
        float_timings = tracer.timings
        frame = tracer.render_packed(scene.camera, width, height, smooth, out=host)
        timings = tracer.timings
        start = time.perf_counter()
        encoded = encode_frame(frame)
        encode_ms = 1e3 * (time.perf_counter() - start)
        start = time.perf_counter()
        arrays = UploadArrays.allocate(width, height, "reflection_normal" in encoded.layers)
        decoded = decoder.decode(encoded, decode_targets(arrays))
        finish(arrays, decoded)
        decode_ms = 1e3 * (time.perf_counter() - start)
        pipeline.upload(frame, arrays)
        pipeline.warp_on_gpu(moved, width, height, WARP)
        start = time.perf_counter()
        pipeline.warp_on_gpu(moved, width, height, WARP)
        warp_ms = 1e3 * (time.perf_counter() - start)
        if run < WARM_UP:
            continue
        add("trace", timings.total_ms - timings.readback_ms)
        add("readback", timings.readback_ms)
        add("float_trace", float_timings.total_ms - float_timings.readback_ms)
        add("float_readback", float_timings.readback_ms)
        add("encode", encode_ms)
        add("bytes", float(encoded.total_bytes))
        add("decode", decode_ms)
        add("upload", pipeline.upload_ms)
        add("unpack", pipeline.unpack_ms)
        add("warp", warp_ms)
    pipeline.release()
    tracer.release()
    return {name: statistics.median(values) for name, values in samples.items()}


def chart(results: list[tuple[str, dict[str, float]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(10, 0.45 * len(results) + 1.6))
    labels = [label for label, _ in results]
    left = [0.0] * len(results)
    for stage in STAGES:
        values = [numbers[stage] for _, numbers in results]
        axes.barh(labels, values, left=left, label=stage)
        left = [a + b for a, b in zip(left, values, strict=True)]
    axes.invert_yaxis()
    axes.set_xlabel("ms per frame (median)")
    axes.set_title("Frame path per stage: server trace to client warp (lossless codec)")
    axes.legend(ncol=len(STAGES), fontsize=8, loc="lower right")
    save_chart(figure, CHART)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="320x180,960x540,1280x720")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",")]
    ctx = create_context()
    results: list[tuple[str, dict[str, float]]] = []
    rows = []
    for name, scene, smooth in scenes():
        for width, height in sizes:
            numbers = measure(ctx, scene, smooth, width, height, args.runs)
            label = f"{name} {width}x{height}"
            results.append((label, numbers))
            trace = numbers["trace"] + numbers["readback"]
            rows.append(
                [
                    name + ("" if smooth == "off" else f" ({smooth})"),
                    f"{width}x{height}",
                    *(f"{numbers[key]:.1f}" for key in ("trace", "readback", "encode")),
                    f"{numbers['bytes'] / 1e3:.0f}",
                    *(f"{numbers[key]:.1f}" for key in ("decode", "upload", "unpack", "warp")),
                    f"{numbers['encode'] / trace:.2f}",
                    f"{(numbers['decode'] + numbers['upload']) / trace:.2f}",
                    f"{(numbers['decode'] + numbers['upload'] - numbers['unpack']) / trace:.2f}",
                    f"{numbers['float_trace']:.1f} + {numbers['float_readback']:.1f}",
                ]
            )
            print(" | ".join(rows[-1]), flush=True)
    chart(results)
    columns = ["scene", "size", "trace ms", "readback", "encode", "kB", "decode", "upload"]
    columns += ["of which unpack", "warp", "encode / raytrace", "(decode + upload) / raytrace"]
    columns += ["the same without the unpack pass"]
    columns += ["float layers: trace + readback"]
    body = (
        f"Per-stage medians of {args.runs} frames (after {WARM_UP} warm-up frames) at the "
        "scene camera, no guard band, lossless "
        "codec. trace = the raytrace writing packed words (GPU, ended by glFinish); readback = "
        "the planes to host memory; encode = `encode_frame` (prediction, zstd; 2 threads); "
        "decode = a persistent `FrameDecoder` writing the warp's texture layout; upload = the "
        "textures and the unpack pass of the reflected points; warp = full, 20 steps, to the "
        "moved camera of bench/warp.py (passes, no readback). Ratios are to raytrace = trace + "
        "readback. Last column: the same frame traced into float layers and read back (the "
        "path of `rwarp render`, and of every streamed frame before packing moved into the "
        "trace).\n\n"
        + markdown_table(columns, rows)
        + "\n\n![frame_path.png](bench/charts/frame_path.png)\n"
    )
    if not args.no_record:
        append_section("Frame path", "python bench/frame_path.py", machine_description(ctx), body)


if __name__ == "__main__":
    main()
