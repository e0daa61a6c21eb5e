"""The frame codecs at 1280x720: bytes per blob, encode/decode time, and fidelity after the warp.

Usage: python bench/codec.py [--width 1280 --height 720 --runs 5 --frames 10 --no-sweep
    --no-motion --no-record]

For each scene the raytracer packs the reference at the scene camera (as the server does);
each codec encodes it and a persistent ``FrameDecoder`` decodes it (medians of ``--runs``).
The decoded frame is warped (full, 20 steps) to the moved camera of bench/warp.py and scored
against a fresh raytrace there. The warp reads packed words only, so the reference for the
loss is the finest frame the word format can hold (exact float32 distances, 16-bit normals,
8-bit colour codes): loss = PSNR(finest) - PSNR(codec). What the 8-bit colour codes
themselves cost is bounded separately: their error in the reference's composite, added as
independent noise to the warp's error (``colour codes`` column).

The sweep re-codes the rough/aware frame with other quantisations, zstd levels and field
layouts -- what the defaults were chosen from -- and puts the lossy codec's JPEG colours
beside colours quantised on the GPU to fewer bits and entropy-coded like the other planes
(the GPU-side alternative to JPEG). A chart of bytes against codec time goes to
bench/charts/codec_tradeoff.png.

Then the codecs on a moving camera, as one session's stream (``bench/codec_motion.py``): a
still reference says little about a codec that codes each frame against the one before.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import moderngl
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.codec_motion import MOTION_COLUMNS, motion_rows, motion_text
from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.raytrace import mesh70k_scene
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.frame_codec import BLOB_NAMES, PLANE_CODING, FrameDecoder, encode_frame
from rwarp.common.gl import create_context
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import QUANTISATION, PackedFrame, Quantisation
from rwarp.common.plane_coding import PlaneCoding
from rwarp.common.scene import Scene
from rwarp.harness.metrics import psnr
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

CHART = Path(__file__).resolve().parent / "charts" / "codec_tradeoff.png"
FINEST = Quantisation(depth_mantissa=23, distance_mantissa=23)
TARGET_BYTES = {"lossless": 951_606, "lossy": 316_000}  # BENCHMARKS.md 2026-12-12, thesis
TARGET_LOSS_DB = {"lossless": 0.1, "lossy": 0.5}  # the thin codec: within 0.5 dB (issue 19)
WARP = WarpSettings("full", steps=20)
QUALITY = 90


@dataclasses.dataclass
class Case:
    """One reference and what its warps are scored against."""

    name: str
    tracer: Raytracer
    smooth: str
    truth: LayerSet
    finest_psnr: float
    colour_noise_mse: float  # MSE of the 8-bit colour codes in the reference composite


class Bench:
    def __init__(self, ctx: moderngl.Context, width: int, height: int, runs: int) -> None:
        self.ctx, self.width, self.height, self.runs = ctx, width, height, runs
        self.pipeline = WarpPipeline(ctx)
        self.decoder = FrameDecoder()

    def case(self, name: str, scene: Scene, smooth: str) -> Case:
        tracer = Raytracer(scene, self.ctx)
        truth = tracer.render(moved_camera(scene.camera), self.width, self.height, smooth)
        self._moved = moved_camera(scene.camera)
        finest = tracer.render_packed(scene.camera, self.width, self.height, smooth, FINEST)
        finest_psnr = self.warp_psnr(finest, truth)
        floats = tracer.render(scene.camera, self.width, self.height, smooth)
        from rwarp.client.warp_upload import upload_arrays

        words = upload_arrays(finest).colors
        coded = _colours(words[..., 0]), _colours(words[..., 1])
        k = floats.reflectivity[..., None]
        composite = coded[0] + k * (coded[1] - coded[0])
        noise = float(np.mean((composite - floats.final) ** 2))
        return Case(name, tracer, smooth, truth, finest_psnr, noise)

    def warp_psnr(self, frame: PackedFrame, truth: LayerSet) -> float:
        self.pipeline.upload(frame)
        result = self.pipeline.warp(self._moved, self.width, self.height, WARP)
        return psnr(result.color, truth.final, ~result.undefined)

    def code(
        self,
        case: Case,
        codec: str,
        quantisation: Quantisation,
        coding: dict[str, PlaneCoding] | None = None,
        quality: int = QUALITY,
    ) -> dict[str, float | dict[str, int]]:
        frame = case.tracer.render_packed(
            case.tracer.scene.camera, self.width, self.height, case.smooth, quantisation
        )
        encode_s, decode_s = [], []
        encoded: EncodedLayers | None = None
        decoded: PackedFrame | None = None
        for _ in range(self.runs):
            start = time.perf_counter()
            encoded = encode_frame(frame, codec, quality, coding)
            encode_s.append(time.perf_counter() - start)
            start = time.perf_counter()
            decoded = self.decoder.decode(encoded)
            decode_s.append(time.perf_counter() - start)
        assert encoded is not None and decoded is not None
        decoded = dataclasses.replace(
            decoded, view=frame.view, proj=frame.proj, smooth_normals=case.smooth
        )
        warped = self.warp_psnr(decoded, case.truth)
        return {
            "bytes": float(encoded.total_bytes),
            "blobs": encoded.nbytes(),
            "encode_ms": 1e3 * statistics.median(encode_s),
            "decode_ms": 1e3 * statistics.median(decode_s),
            "psnr": warped,
            "loss": case.finest_psnr - warped,
        }


def _colours(words: np.ndarray) -> np.ndarray:
    codes = np.stack([(words >> np.uint32(8 * c)) & np.uint32(0xFF) for c in range(3)], -1)
    return (
        codes.astype(np.float32)
        / 255.0
        * np.exp2((words >> np.uint32(24)).astype(np.float32))[..., None]
    )


def colour_code_loss(case: Case) -> float:
    """dB the colour codes can take off the warp's PSNR: their noise added to its error."""
    warp_mse = 10.0 ** (-case.finest_psnr / 10.0)
    return float(10.0 * np.log10(1.0 + case.colour_noise_mse / warp_mse))


def sweep_variants() -> list[tuple[str, str, Quantisation, dict[str, PlaneCoding] | None, int]]:
    lossless, lossy = QUANTISATION["lossless"], QUANTISATION["lossy"]
    variants: list[tuple[str, str, Quantisation, dict[str, PlaneCoding] | None, int]] = []
    for level in (1, 3, 5):
        coding = {n: dataclasses.replace(c, level=level) for n, c in PLANE_CODING.items()}
        variants.append((f"zstd level {level}", "lossless", lossless, coding, QUALITY))
    fields = {
        n: dataclasses.replace(PLANE_CODING[n], fields=2) for n in ("normal", "reflection_normal")
    }
    variants.append(("normals as two 16-bit fields", "lossless", lossless, fields, QUALITY))
    for depth, distance in ((23, 23), (20, 20), (20, 16), (18, 16), (20, 12)):
        q = dataclasses.replace(lossless, depth_mantissa=depth, distance_mantissa=distance)
        variants.append((f"mantissa bits {depth}/{distance}", "lossless", q, None, QUALITY))
    changes: list[tuple[str, dict[str, float]]] = [
        *((f"lossy, normals {bits} bits", {"normal_bits": bits}) for bits in (7, 10)),
        *((f"lossy, depth step {step:g}", {"depth_step": step}) for step in (1e-3, 1.6e-2)),
        *((f"lossy, distance step {step:g}", {"distance_step": step}) for step in (8e-3, 0.128)),
    ]
    for label, change in changes:
        variants.append((label, "lossy", dataclasses.replace(lossy, **change), None, QUALITY))
    for quality in (70, 80, 95):
        variants.append((f"lossy, JPEG quality {quality}", "lossy", lossy, None, quality))
    for bits in (5, 6, 7):  # the GPU-side colour quantiser, entropy-coded like the other planes
        q = dataclasses.replace(lossy, jpeg_colors=False, color_bits=bits)
        variants.append((f"lossy, GPU colours {bits} bits + zstd", "lossy", q, None, QUALITY))
    return variants


def chart(points: list[tuple[str, float, float, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(9, 5.5))
    for label, megabytes, codec_ms, loss in points:
        colour = "tab:blue" if "lossy" not in label else "tab:orange"
        axes.scatter(codec_ms, megabytes, color=colour)
        axes.annotate(f"{label} ({loss:+.2f} dB)", (codec_ms, megabytes), fontsize=7,
                      xytext=(4, 2), textcoords="offset points")  # fmt: skip
    axes.set_xlabel("encode + decode ms (median)")
    axes.set_ylabel("MB per frame")
    axes.set_title("Codec variants on rough/aware 1280x720 (loss: warp PSNR lost, dB)")
    save_chart(figure, CHART)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--frames", type=int, default=10, help="of each moving-camera stream")
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--no-motion", action="store_true", help="skip the moving cameras")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    bench = Bench(ctx, args.width, args.height, args.runs)
    totals, per_blob = [], []
    sweep_case: Case | None = None
    for name, scene, smooth in (
        ("thesis", builtin_scene("thesis"), "off"),
        ("rough", builtin_scene("rough"), "off"),
        ("rough", builtin_scene("rough"), "aware"),
        ("mesh70k", mesh70k_scene(), "off"),
    ):
        case = bench.case(name, scene, smooth)
        if (name, smooth) == ("rough", "aware"):
            sweep_case = case
        for codec in ("lossless", "lossy"):
            r = bench.code(case, codec, QUANTISATION[codec])
            target = TARGET_BYTES[codec] if name == "thesis" else None
            met = r["loss"] <= TARGET_LOSS_DB[codec] and (target is None or r["bytes"] <= target)
            totals.append([
                name, smooth, codec, f"{r['bytes'] / 1e6:.3f}", f"{8 * r['bytes'] * 30 / 1e6:.0f}",
                f"{r['encode_ms']:.1f}", f"{r['decode_ms']:.1f}", f"{r['psnr']:.2f}",
                f"{case.finest_psnr:.2f}", f"{r['loss']:.3f}", f"{colour_code_loss(case):.3f}",
                "met" if met else "MISSED",
            ])  # fmt: skip
            blobs = r["blobs"]
            assert isinstance(blobs, dict)
            per_blob.append(
                [name, smooth, codec, *(f"{blobs.get(b, 0) / 1e3:.1f}" for b in BLOB_NAMES)]
            )
            print(" | ".join(totals[-1]), flush=True)
        if name != "rough" or smooth != "aware":
            case.tracer.release()
    sweep_rows: list[list[str]] = []
    points: list[tuple[str, float, float, float]] = []
    if not args.no_sweep and sweep_case is not None:
        for label, codec, q, coding, quality in sweep_variants():
            r = bench.code(sweep_case, codec, q, coding, quality)
            codec_ms = float(r["encode_ms"]) + float(r["decode_ms"])
            points.append((label, float(r["bytes"]) / 1e6, codec_ms, float(r["loss"])))
            sweep_rows.append([
                label, f"{r['bytes'] / 1e6:.3f}", f"{r['encode_ms']:.1f}", f"{r['decode_ms']:.1f}",
                f"{r['psnr']:.2f}", f"{r['loss']:.3f}",
            ])  # fmt: skip
            print(" | ".join(sweep_rows[-1]), flush=True)
        chart(points)
    columns = ["scene", "smoothing", "codec", "MB/frame", "Mbit/s at 30 fps", "encode ms"]
    columns += ["decode ms", "warp PSNR", "PSNR finest", "loss dB", "colour codes dB", "target"]
    body = (
        f"Codecs at {args.width}x{args.height}: the reference at the scene camera packed by the "
        f"raytracer, encoded and decoded (median of {args.runs}; quality {QUALITY}; encode on "
        "the codec pool, decode by a persistent FrameDecoder), then warped (full, 20 steps) to "
        "the camera of bench/warp.py (5 % sideways, 3° turn) and scored against a fresh "
        "raytrace. loss = warp PSNR of the finest frame the words can hold (float32 distances, "
        "16-bit normals) minus that of the codec; colour codes = what the 8-bit colour codes "
        "can cost at most (their error in the composite added to the warp's). Targets: thesis "
        f"bytes ≤ today's (lossless {TARGET_BYTES['lossless'] / 1e6:.3f} MB, lossy "
        f"{TARGET_BYTES['lossy'] / 1e6:.3f} MB), loss ≤ {TARGET_LOSS_DB['lossless']} dB "
        f"lossless, ≤ {TARGET_LOSS_DB['lossy']} dB lossy.\n\n"
        + markdown_table(columns, totals)
        + "\n\nkB per blob (one frame):\n\n"
        + markdown_table(["scene", "smoothing", "codec", *BLOB_NAMES], per_blob)
    )
    if sweep_rows:
        body += (
            "\n\nSweep on rough/aware (the defaults: lossless = zstd level 1, mantissa bits 20/16, "
            "normals as one word; lossy = normals 8 bits, steps 4e-3/3.2e-2, JPEG 90):\n\n"
            + markdown_table(
                ["variant", "MB/frame", "encode ms", "decode ms", "warp PSNR", "loss dB"],
                sweep_rows,
            )
            + "\n\n![codec_tradeoff.png](bench/charts/codec_tradeoff.png)\n"
        )
    if not args.no_motion:
        cases = [
            ("thesis", builtin_scene("thesis"), "off"),
            ("rough", builtin_scene("rough"), "aware"),
            ("mesh70k", mesh70k_scene(), "off"),
        ]
        rows = motion_rows(ctx, cases, args.width, args.height, args.frames)
        body += "\n\n" + motion_text(args.width, args.height, args.frames)
        body += markdown_table(MOTION_COLUMNS, rows)
    if not args.no_record:
        append_section("Frame codecs", "python bench/codec.py", machine_description(ctx), body)


if __name__ == "__main__":
    main()
