"""x264 presets and qualities of the lossy codec's streams, on a moving camera.

Usage: python bench/video_presets.py [--frames 12 --sizes 384x216,1280x720 --no-record]

The thesis orbit (20°/s, one reference per frame at 30 fps, bench/codec_motion.py's path) is
rendered once per size and coded as one session's stream (``FrameEncoder``) with each preset
of the geometry streams (``rwarp.common.video_codes.PRESET``) and each preset and quality of
the colour streams (``rwarp.common.video_colors.PRESET``, ``crf_of``), the others at their
defaults. Per variant: bits per pixel of the geometry planes (ids, depth, normals,
reflected distance) and of the colours, the PSNR of the decoded colour codes against the
packed ones (where the warp reads them), the median encode and decode time of a whole frame
(all but the first, intra frame), and, for reference, the geometry coded frame by frame
(``encode_frame``: no streams). What the defaults were chosen from; the warp's PSNR through
the harness is in BENCHMARKS.md, "Thin links".
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table
from rwarp.client.camera_path import OrbitPath
from rwarp.common import video_codes, video_colors
from rwarp.common.frame_codec import FrameDecoder, FrameEncoder, encode_frame, read_masks
from rwarp.common.gl import create_context
from rwarp.common.packed_frame import PackedFrame
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

FPS = 30.0
GEOMETRY = ("id_flags", "depth", "normal", "reflected_distance")
COLOURS = (("diffuse_color", None), ("reflected_color", "reflective"))
GEOMETRY_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast")
COLOUR_VARIANTS = (
    ("ultrafast", 90), ("ultrafast", 80), ("ultrafast", 70),
    ("superfast", 90), ("veryfast", 80), ("veryfast", 90), ("veryfast", 100), ("faster", 90),
)  # fmt: skip
QUALITY = 90


def orbit_frames(width: int, height: int, count: int) -> list[PackedFrame]:
    ctx = create_context()
    scene = builtin_scene("thesis")
    tracer = Raytracer(scene, ctx)
    path = OrbitPath(scene.camera)
    frames = [tracer.render_packed(path.at(k / FPS), width, height, "off", "lossy")
              for k in range(count)]  # fmt: skip
    tracer.release()
    ctx.release()
    return frames


def code_psnr(decoded: PackedFrame, frame: PackedFrame) -> float:
    masks = read_masks(frame)
    errors = []
    for name, mask in COLOURS:
        shape = (frame.height, frame.width, 4)
        a = decoded.planes[name].view(np.uint8).reshape(shape)[..., :3].astype(np.float64)
        b = frame.planes[name].view(np.uint8).reshape(shape)[..., :3].astype(np.float64)
        read = np.ones(shape[:2], bool) if mask is None else masks[mask]
        errors.append(np.mean((a - b)[read] ** 2))
    return float(10.0 * np.log10(255.0**2 / max(float(np.mean(errors)), 1e-12)))


def run(frames: list[PackedFrame], quality: int) -> dict[str, float]:
    """One session's stream of ``frames``: bits per pixel, colour-code PSNR, times."""
    encoder, decoder = FrameEncoder(), FrameDecoder()
    geometry, colours, scores, encode_s, decode_s = [], [], [], [], []
    pixels = frames[0].width * frames[0].height
    for number, frame in enumerate(frames):
        start = time.perf_counter()
        payload, base = encoder.encode(frame, "lossy", quality, number)
        encoded = time.perf_counter()
        decoded = decoder.decode(payload, None, number, base)
        done = time.perf_counter()
        if number == 0:
            continue
        sizes = payload.nbytes()
        geometry.append(8.0 * sum(sizes[name] for name in GEOMETRY) / pixels)
        colours.append(8.0 * sum(sizes[name] for name, _ in COLOURS) / pixels)
        scores.append(code_psnr(decoded, frame))
        encode_s.append(encoded - start)
        decode_s.append(done - encoded)
    return {
        "geometry": float(np.mean(geometry)),
        "colours": float(np.mean(colours)),
        "psnr": float(np.mean(scores)),
        "encode_ms": 1e3 * statistics.median(encode_s),
        "decode_ms": 1e3 * statistics.median(decode_s),
    }


def per_frame_geometry(frames: list[PackedFrame]) -> float:
    pixels = frames[0].width * frames[0].height
    sizes = [encode_frame(frame, "lossy", QUALITY).nbytes() for frame in frames[1:]]
    return float(np.mean([8.0 * sum(s[name] for name in GEOMETRY) / pixels for s in sizes]))


def colour_preset(preset: str):  # type: ignore[no-untyped-def]
    """``open_x264`` with the colour streams' preset replaced."""
    original = video_colors.open_x264

    def opened(encoder, width, height, pix_fmt, options):  # type: ignore[no-untyped-def]
        if encoder == video_colors.ENCODER:
            options = {**options, "preset": preset}
        return original(encoder, width, height, pix_fmt, options)

    return mock.patch.object(video_colors, "open_x264", opened)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--sizes", default="384x216,1280x720")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    columns = ["size", "streams", "variant", "geometry bit/px", "colour bit/px",
               "colour code PSNR dB", "encode ms", "decode ms"]  # fmt: skip
    rows: list[list[str]] = []

    def row(size: str, streams: str, variant: str, result: dict[str, float]) -> None:
        rows.append([
            size, streams, variant, f"{result['geometry']:.3f}", f"{result['colours']:.3f}",
            f"{result['psnr']:.2f}", f"{result['encode_ms']:.1f}", f"{result['decode_ms']:.1f}",
        ])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)

    for size in args.sizes.split(","):
        width, height = (int(value) for value in size.split("x"))
        frames = orbit_frames(width, height, args.frames)
        print(f"{size}: geometry coded frame by frame {per_frame_geometry(frames):.3f} bit/px",
              flush=True)  # fmt: skip
        rows.append([size, "per frame", "zstd (no streams)", f"{per_frame_geometry(frames):.3f}",
                     "", "", "", ""])  # fmt: skip
        for preset in GEOMETRY_PRESETS:
            with mock.patch.object(video_codes, "PRESET", preset):
                row(size, "geometry", preset, run(frames, QUALITY))
        for preset, quality in COLOUR_VARIANTS:
            with colour_preset(preset):
                row(size, "colours", f"{preset}, quality {quality} (crf "
                    f"{video_colors.crf_of(quality):.1f})", run(frames, quality))  # fmt: skip
    body = (
        f"The thesis orbit, {args.frames} references at 30 fps per size, coded as one "
        "session's stream; each geometry preset with the colours at their default, each "
        "colour preset and quality with the geometry at its default. Bits per reference "
        "pixel (all frames but the first), PSNR of the decoded colour codes against the "
        f"packed ones, median times of a whole frame.\n\n{markdown_table(columns, rows)}"
    )
    if args.no_record:
        print(body)
        return
    append_section(
        "x264 presets of the lossy streams",
        "python bench/video_presets.py",
        machine_description(create_context()),
        body,
    )


if __name__ == "__main__":
    main()
