"""Where the client decodes frames: in a thread beside the render thread, or in a process of
its own with shared memory -- measured while the render thread warps without pause.

Usage: python bench/decode_beside_warp.py [--width 960 --height 540 --decodes 12] [--no-record]

The frame is the viewer's default reference (thesis, guard band 0.2) at the given display
size, lossless. The main thread warps it (full, 20 steps, with readback, as the headless
viewer does) in a loop, while a second thread hands the encoded frame to the decoder every
0.15 s and times how long the decoded arrays take to be ready (the latency a received frame
waits before it can be shown). Variants:

* alone: the decoder's own time, no warp running;
* thread, GL holding the lock: a decoding thread, warps through moderngl (which holds the
  interpreter lock for every GL call: the client before this change);
* thread: a decoding thread, warps through ``rwarp.common.gl.gl_calls`` (the client now);
* process: a child process decodes into shared memory (the encoded blobs go down a pipe),
  warps through ``gl_calls``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.client.warp_upload import UploadArrays, decode_targets, finish
from rwarp.common.camera import guard_band
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.frame_codec import FrameDecoder, encode_frame
from rwarp.common.gl import create_context, gl_calls
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

PERIOD_S = 0.15
WARP = WarpSettings("full", steps=20)


def shared_arrays(memory: shared_memory.SharedMemory, width: int, height: int) -> UploadArrays:
    """Geometry and colours of one frame laid over a shared-memory block."""
    pixels = width * height
    geometry = np.ndarray((height, width, 4), np.uint32, memory.buf, 0)
    colors = np.ndarray((height, width, 2), np.uint32, memory.buf, 16 * pixels)
    return UploadArrays(geometry, colors, None, np.zeros(1, np.float32))


def child(conn: Connection, name: str, width: int, height: int) -> None:
    """The decoding process: decode what arrives into the shared block, answer 'done'."""
    memory = shared_memory.SharedMemory(name)
    arrays = shared_arrays(memory, width, height)
    decoder = FrameDecoder()
    while (message := conn.recv()) is not None:
        decoded = decoder.decode(
            EncodedLayers(width, height, "lossless", message), decode_targets(arrays)
        )
        finish(arrays, decoded)
        conn.send("done")
    del arrays
    memory.close()


def run(
    decode: Callable[[], None], warp: Callable[[], float] | None, decodes: int
) -> tuple[list[float], list[float]]:
    """Decode latencies while ``warp`` runs in a loop on this thread (if given)."""
    latencies: list[float] = []
    done = threading.Event()

    def driver() -> None:
        for _ in range(decodes):
            start = time.perf_counter()
            decode()
            latencies.append(1e3 * (time.perf_counter() - start))
            time.sleep(PERIOD_S)
        done.set()

    thread = threading.Thread(target=driver)
    thread.start()
    warps = []
    while not done.is_set():
        if warp is None:
            time.sleep(0.01)
        else:
            warps.append(warp())
    thread.join()
    return latencies, warps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=960)
    parser.add_argument("--height", type=int, default=540)
    parser.add_argument("--decodes", type=int, default=12)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    scene = builtin_scene("thesis")
    tracer = Raytracer(scene, ctx)
    camera, ref_width, ref_height = guard_band(scene.camera, args.width, args.height, 0.2)
    frame = tracer.render_packed(camera, ref_width, ref_height)
    encoded = encode_frame(frame)
    pipeline = WarpPipeline(ctx)
    pipeline.upload(frame)
    moved = moved_camera(scene.camera)

    def warp() -> float:
        start = time.perf_counter()
        pipeline.warp(moved, args.width, args.height, WARP)
        return 1e3 * (time.perf_counter() - start)

    warp()
    decoder = FrameDecoder()
    arrays = UploadArrays.allocate(ref_width, ref_height, False)

    def decode_here() -> None:
        finish(arrays, decoder.decode(encoded, decode_targets(arrays)))

    memory = shared_memory.SharedMemory(create=True, size=24 * ref_width * ref_height)
    context = multiprocessing.get_context("spawn")
    parent_end, child_end = context.Pipe()
    process = context.Process(target=child, args=(child_end, memory.name, ref_width, ref_height))
    process.start()
    blobs = dict(encoded.layers)

    def decode_there() -> None:
        parent_end.send(blobs)
        parent_end.recv()

    decode_there()  # the child's first decode compiles nothing but allocates: warm it up
    calls = gl_calls(ctx)
    rows: list[list[str]] = []
    variants: list[tuple[str, Callable[[], None], Callable[[], float] | None, bool]] = [
        ("alone", decode_here, None, True),
        ("thread, GL holding the lock", decode_here, warp, False),
        ("thread", decode_here, warp, True),
        ("process", decode_there, warp, True),
    ]
    try:
        for label, decode, warp_loop, lock_free in variants:
            calls.lock_free = lock_free
            latencies, warps = run(decode, warp_loop, args.decodes)
            p95 = statistics.quantiles(latencies, n=20)[-1] if len(latencies) > 1 else latencies[0]
            rows.append([
                label, f"{statistics.median(latencies):.1f}", f"{p95:.1f}",
                f"{statistics.median(warps):.1f}" if warps else "-", str(len(warps)),
            ])  # fmt: skip
            print(" | ".join(rows[-1]), flush=True)
    finally:
        calls.lock_free = True
        parent_end.send(None)
        process.join(10)
        memory.close()
        memory.unlink()
    body = (
        f"Decoding a lossless {ref_width}x{ref_height} thesis frame "
        f"({encoded.total_bytes / 1e3:.0f} kB, the viewer's reference at "
        f"{args.width}x{args.height} with guard band 0.2) every "
        f"{PERIOD_S} s, {args.decodes} times, while the main thread warps it without pause (full, "
        "20 steps, readback). Latency = from handing over the encoded frame to the warp's "
        "arrays being ready.\n\n"
        + markdown_table(
            ["decoder", "latency median ms", "latency p95 ms", "warp median ms", "warps"], rows
        )
        + "\n"
    )
    if not args.no_record:
        append_section(
            "Decoding beside the warp",
            "python bench/decode_beside_warp.py",
            machine_description(ctx),
            body,
        )


if __name__ == "__main__":
    main()
