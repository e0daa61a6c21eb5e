"""Layer codecs at 1280x720: bytes per layer, encode/decode time, and fidelity after the warp.

Usage: python bench/codec.py [--width 1280 --height 720 --runs 5 --no-sweep --no-record]

For each scene and smoothing mode a reference is raytraced at the scene camera; each codec
encodes and decodes it (median of ``--runs``). The original and the decoded layers are then
both warped (full method, 20 steps) to the moved camera of bench/warp.py and compared with
each other (PSNR of the decoded warp against the original warp) and with a fresh raytrace at
the moved camera (the PSNR loss the codec adds to the warp). The sweep re-encodes one frame
with other quantisation settings and zstd levels: the measurements the defaults come from.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import moderngl
import numpy as np
import zstandard
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common.codec_packing as packing
from common.codecs import (
    BLOB_NAMES,
    CODEC_PARAMETERS,
    CODECS,
    CodecParameters,
    EncodedLayers,
    decode_layers,
    encode_layers,
)

from bench.common import append_section, machine_description, markdown_table, median_ms
from bench.warp import moved_camera
from client.warp import WarpPipeline, WarpSettings
from common.camera import Camera
from common.gl import create_context
from common.layers import LayerSet
from common.metrics import psnr
from server.builtin_scenes import builtin_scene
from server.raytracer import Raytracer

CASES = (("thesis", "off"), ("thesis", "aware"), ("rough", "off"), ("rough", "aware"))
TARGET_BYTES = {"lossless": 1.5e6, "lossy": 0.4e6}
TARGET_LOSS_DB = 1.0
WARP = WarpSettings("full", steps=20)
WarpedImage = tuple[NDArray[np.float32], NDArray[np.bool_]]
QUALITY = 90


class Warper:
    """Warps layer sets to one display camera and scores them against its raytrace."""

    def __init__(self, ctx: moderngl.Context, camera: Camera, truth: LayerSet) -> None:
        self.pipeline = WarpPipeline(ctx)
        self.camera, self.truth = camera, truth

    def warp(self, layers: LayerSet) -> WarpedImage:
        self.pipeline.upload(layers)
        result = self.pipeline.warp(self.camera, self.truth.width, self.truth.height, WARP)
        return result.color, ~result.undefined


def coded(
    layers: LayerSet, codec: str, runs: int, params: CodecParameters | None = None
) -> tuple[EncodedLayers, LayerSet, float, float]:
    encode_s, decode_s = [], []
    for _ in range(runs):
        start = time.perf_counter()
        encoded = encode_layers(layers, codec, QUALITY, params)
        encode_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        decoded = decode_layers(
            encoded, layers.view, layers.proj, layers.eye, layers.smooth_normals
        )
        decode_s.append(time.perf_counter() - start)
    return encoded, decoded, median_ms(encode_s), median_ms(decode_s)


def fidelity(warper: Warper, reference: WarpedImage, decoded: LayerSet) -> tuple[float, float]:
    """PSNR of the decoded warp against the original warp, and its loss against the truth."""
    color, defined = warper.warp(decoded)
    original_color, original_defined = reference
    both = defined & original_defined
    loss = psnr(original_color, warper.truth.final, original_defined) - psnr(
        color, warper.truth.final, defined
    )
    return psnr(color, original_color, both), loss


def bench_case(
    ctx: moderngl.Context, scene_name: str, mode: str, width: int, height: int, runs: int
) -> tuple[list[list[str]], list[list[str]], tuple[LayerSet, Warper, WarpedImage]]:
    scene = builtin_scene(scene_name)
    tracer = Raytracer(scene, ctx)
    layers = tracer.render(scene.camera, width, height, mode)
    moved = moved_camera(scene.camera)
    truth = tracer.render(moved, width, height, mode)
    tracer.release()
    warper = Warper(ctx, moved, truth)
    reference = warper.warp(layers)
    totals, per_layer = [], []
    for codec in CODECS:
        encoded, decoded, encode_ms, decode_ms = coded(layers, codec, runs)
        versus_original, loss = fidelity(warper, reference, decoded)
        total = encoded.total_bytes
        met = total <= TARGET_BYTES[codec] and loss <= TARGET_LOSS_DB
        totals.append(
            [
                scene_name,
                mode,
                codec,
                f"{total / 1e6:.3f}",
                f"{total * 8 * 30 / 1e6:.0f}",
                f"{encode_ms:.0f}",
                f"{decode_ms:.0f}",
                f"{versus_original:.2f}",
                f"{psnr(reference[0], truth.final, reference[1]):.2f}",
                f"{loss:.3f}",
                "met" if met else "MISSED",
            ]
        )
        sizes = encoded.nbytes()
        per_layer.append(
            [scene_name, mode, codec, *[f"{sizes.get(name, 0) / 1e3:.1f}" for name in BLOB_NAMES]]
        )
        print(" | ".join(totals[-1]), flush=True)
    return totals, per_layer, (layers, warper, reference)


@contextmanager
def zstd_level(level: int) -> Iterator[None]:
    saved = packing._COMPRESSOR
    packing._COMPRESSOR = zstandard.ZstdCompressor(level=level, write_checksum=True)
    try:
        yield
    finally:
        packing._COMPRESSOR = saved


def sweep(layers: LayerSet, warper: Warper, reference: WarpedImage, runs: int) -> list[list[str]]:
    lossy = CODEC_PARAMETERS["lossy"]
    variants: list[tuple[str, str, CodecParameters, int]] = []
    variants += [(f"zstd level {lv}", "lossless", CODEC_PARAMETERS["lossless"], lv)
                 for lv in (1, 3, 6, 9)]  # fmt: skip
    variants += [(f"lossy, normals {b} bits", "lossy", replace(lossy, normal_bits=b), 3)
                 for b in (8, 10, 12, 16)]  # fmt: skip
    variants += [(f"lossy, depth step {s:g}", "lossy", replace(lossy, depth_step=s), 3)
                 for s in (2e-4, 5e-4, 1e-3)]  # fmt: skip
    variants += [(f"lossy, distance step {s:g}", "lossy", replace(lossy, distance_step=s), 3)
                 for s in (1e-3, 4e-3, 1e-2)]  # fmt: skip
    variants += [("lossy, 8-bit colours + zstd", "lossy", replace(lossy, image_colors=False), 3)]
    rows = []
    for label, codec, params, level in variants:
        with zstd_level(level):
            encoded, decoded, encode_ms, decode_ms = coded(layers, codec, runs, params)
        versus_original, loss = fidelity(warper, reference, decoded)
        rows.append(
            [
                label,
                f"{encoded.total_bytes / 1e6:.3f}",
                f"{encode_ms:.0f}",
                f"{decode_ms:.0f}",
                f"{versus_original:.2f}",
                f"{loss:.3f}",
            ]
        )
        print(" | ".join(rows[-1]), flush=True)
    for quality in (70, 80, 95):
        encoded = encode_layers(layers, "lossy", quality)
        decoded = decode_layers(encoded, layers.view, layers.proj, layers.eye, "aware")
        versus_original, loss = fidelity(warper, reference, decoded)
        size = f"{encoded.total_bytes / 1e6:.3f}"
        rows.append([f"lossy, JPEG quality {quality}", size, "", "", f"{versus_original:.2f}",
                     f"{loss:.3f}"])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    totals, per_layer = [], []
    for scene_name, mode in CASES:
        case_totals, case_layers, sweep_input = bench_case(
            ctx, scene_name, mode, args.width, args.height, args.runs
        )
        totals += case_totals
        per_layer += case_layers
    columns = ["scene", "smoothing", "codec", "MB/frame", "Mbit/s at 30 fps", "encode ms"]
    columns += ["decode ms", "PSNR vs uncoded warp", "PSNR uncoded vs truth", "loss dB", "target"]
    header = (
        f"Codecs at {args.width}x{args.height}: the reference at the scene camera, encoded and "
        f"decoded (median of {args.runs}; quality {QUALITY}); the original and the decoded "
        "layers warped (full, 20 steps) to the camera of bench/warp.py (5 % sideways, 3° turn). "
        "PSNR vs uncoded warp: decoded warp against original warp over pixels both define; "
        "loss: PSNR(original warp, raytrace) - PSNR(decoded warp, raytrace). Targets: lossless "
        f"≤ {TARGET_BYTES['lossless'] / 1e6} MB, lossy ≤ {TARGET_BYTES['lossy'] / 1e6} MB, "
        f"loss ≤ {TARGET_LOSS_DB} dB.\n\n"
    )
    body = header + markdown_table(columns, totals)
    body += "\n\nkB per blob (one frame):\n\n"
    body += markdown_table(["scene", "smoothing", "codec", *BLOB_NAMES], per_layer)
    if not args.no_sweep:
        layers, warper, reference = sweep_input  # the last case: rough with aware smoothing
        rows = sweep(layers, warper, reference, max(1, args.runs // 2))
        body += "\n\nSettings sweep on rough/aware (what the defaults were chosen from):\n\n"
        columns = ["variant", "MB/frame", "encode ms", "decode ms", "PSNR vs uncoded", "loss dB"]
        body += markdown_table(columns, rows)
    print(body)
    if not args.no_record:
        append_section("Layer codecs", "python bench/codec.py", machine_description(ctx), body)


if __name__ == "__main__":
    main()
