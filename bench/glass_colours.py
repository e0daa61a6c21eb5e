"""The lossy codec's colour planes in a scene with glass: bytes and fidelity of each, as a
session's stream (H.264, each frame against the one before) and as frames alone (JPEG).

Usage: python bench/glass_colours.py [--scene examples/glass.json --width 320 --height 180
    --frames 12 --no-record]

The scene's camera orbits at 20°/s; one lossy reference per display frame at 30 fps goes
through the server's ``FrameEncoder`` and one client ``FrameDecoder`` (the stream), and
through ``encode_frame`` without streams (JPEG, what a frame alone gets). Each colour is
scored where the warp reads it (diffuse: every surface pixel; reflected: reflective pixels;
refracted: the glass's) against the same raytrace's lossless words, PSNR as the harness
clips it. Bytes per frame: the stream's from its second frame on (the first is its intra
frame), JPEG's over all frames.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from rwarp.client.camera_path import OrbitPath
from rwarp.common.frame_codec import COLOR_PLANES, FrameDecoder, FrameEncoder, encode_frame
from rwarp.common.gl import create_context
from rwarp.common.packed_frame import ID_MASK, REFLECTIVE_BIT, TRANSMISSIVE_BIT, PackedFrame
from rwarp.harness.metrics import psnr
from rwarp.server.raytracer import Raytracer
from rwarp.server.scene_loader import load_scene_file
from tests.common.codec_cases import decode_frame
from tests.common.reference_codec import color_values

ROOT = Path(__file__).resolve().parent
CHART = ROOT / "charts" / "glass_colours.png"
FPS, QUALITY = 30.0, 90
READ_BITS = {"diffuse_color": ID_MASK, "reflected_color": REFLECTIVE_BIT,
             "refracted_color": TRANSMISSIVE_BIT}  # fmt: skip
CODINGS = ("stream", "alone")


def colour_scores(
    pairs: list[tuple[PackedFrame, PackedFrame]],
) -> dict[tuple[str, str], tuple[float, float]]:
    """(plane, coding) -> (bytes per frame, PSNR over all frames) for the (lossless, lossy)
    raytraces ``pairs`` of one camera path."""
    encoder, decoder = FrameEncoder(), FrameDecoder()
    sizes: dict[tuple[str, str], list[int]] = {}
    values: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for number, (exact, lossy) in enumerate(pairs):
        payload, base = encoder.encode(lossy, "lossy", QUALITY, number)
        alone = encode_frame(lossy, "lossy", QUALITY)
        decoded = {
            "stream": (payload, decoder.decode(payload, None, number, base)),
            "alone": (alone, decode_frame(alone)),
        }
        flags = exact.planes["id_flags"]
        for name in COLOR_PLANES:
            read = (flags & np.uint32(READ_BITS[name])) != 0
            want = color_values(exact.planes[name][read])
            for coding, (blobs, frame) in decoded.items():
                if coding == "alone" or number > 0:
                    sizes.setdefault((name, coding), []).append(len(blobs.layers[name]))
                got = color_values(frame.planes[name][read])
                values.setdefault((name, coding), []).append((got, want))
    scores = {}
    for key, pieces in values.items():
        got, want = (np.concatenate(part) for part in zip(*pieces, strict=True))
        scores[key] = (float(np.mean(sizes[key])), psnr(got[:, None], want[:, None]))
    return scores


def chart(scores: dict[tuple[str, str], tuple[float, float]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    x = np.arange(len(COLOR_PLANES))
    for offset, coding in zip((-0.2, 0.2), CODINGS, strict=True):
        label = {"stream": "stream (H.264)", "alone": "frame alone (JPEG)"}[coding]
        for axis, index in zip(axes, (1, 0), strict=True):
            heights = [scores[(name, coding)][index] for name in COLOR_PLANES]
            axis.bar(x + offset, heights, 0.4, label=label)
    for axis, ylabel in zip(axes, ("PSNR where read (dB)", "bytes per frame"), strict=True):
        axis.set_xticks(x, [name.replace("_color", "") for name in COLOR_PLANES])
        axis.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    figure.suptitle(title, fontsize=9)
    save_chart(figure, CHART)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(ROOT.parent / "examples" / "glass.json"))
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    scene = load_scene_file(args.scene)
    tracer, path = Raytracer(scene, ctx), OrbitPath(scene.camera)
    pairs = []
    for k in range(args.frames):
        camera = path.at(k / FPS)
        pairs.append(tuple(tracer.render_packed(camera, args.width, args.height, "off", codec)
                           for codec in ("lossless", "lossy")))  # fmt: skip
        print(f"glass_colours: traced {k + 1}/{args.frames}", file=sys.stderr)
    scores = colour_scores(pairs)  # type: ignore[arg-type]
    rows = [
        [name, coding, f"{scores[(name, coding)][0]:.0f}", f"{scores[(name, coding)][1]:.2f}"]
        for name in COLOR_PLANES for coding in CODINGS
    ]  # fmt: skip
    scene_name = Path(args.scene).name
    body = (
        f"{scene_name}, {args.frames} frames of its orbit at {args.width}x{args.height}, lossy "
        f"quality {QUALITY}: each colour where the warp reads it against the lossless words "
        "(PSNR clipped to [0, 1] as the harness scores); bytes per frame (the stream's "
        "without its intra frame).\n\n"
        + markdown_table(["plane", "coding", "bytes/frame", "PSNR dB"], rows)
        + f"\n\n![{CHART.name}](bench/charts/{CHART.name})\n"
    )
    print(body)
    chart(scores, f"{scene_name}, {args.width}x{args.height}, quality {QUALITY}")
    if not args.no_record:
        command = "python bench/glass_colours.py " + " ".join(sys.argv[1:])
        append_section("Lossy colours with glass", command.strip(), machine_description(ctx), body)


if __name__ == "__main__":
    main()
