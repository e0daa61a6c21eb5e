"""The codecs on a moving camera (for bench/codec.py): bits per pixel and warp loss of a stream.

A still reference says little about a temporal codec. Here the camera orbits the scene at
20°/s and the server's encoder (``FrameEncoder``: lossy colours coded against the frame
before) codes one reference per display frame at 30 fps; a persistent ``FrameDecoder``
decodes them in order. Each decoded reference is warped (full, 20 steps) to the camera
100 ms later -- a typical frame age -- and scored against a fresh raytrace there. bits/px
counts every frame but the first (the intra frame a stream starts with once); loss = the mean
warp PSNR of the lossless stream minus that of the lossy one.
"""

from __future__ import annotations

import dataclasses
import statistics

import moderngl
import numpy as np

from rwarp.client.camera_path import OrbitPath
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.frame_codec import FrameDecoder, FrameEncoder
from rwarp.common.scene import Scene
from rwarp.harness.metrics import psnr
from rwarp.server.raytracer import Raytracer

FPS = 30.0
AGE_S = 0.1
WARP = WarpSettings("full", steps=20)
TARGET_BPP = 1.25  # QUASAR (SIGGRAPH 2025) at 1080p60, without reflections
TARGET_LOSS_DB = 0.5
QUALITY = 90


@dataclasses.dataclass
class StreamResult:
    bits_per_pixel: float
    mean_psnr: float
    encode_ms: float
    decode_ms: float


def run_stream(
    ctx: moderngl.Context,
    scene: Scene,
    smooth: str,
    codec: str,
    width: int,
    height: int,
    frames: int,
) -> StreamResult:
    """Code ``frames`` references of the orbit as one session would, warp and score each."""
    import time

    tracer = Raytracer(scene, ctx)
    pipeline = WarpPipeline(ctx)
    path = OrbitPath(scene.camera)
    encoder, decoder = FrameEncoder(), FrameDecoder()
    bits, scores, encode_s, decode_s = [], [], [], []
    for k in range(frames):
        packed = tracer.render_packed(path.at(k / FPS), width, height, smooth, codec)
        start = time.perf_counter()
        payload, base = encoder.encode(packed, codec, QUALITY, k)
        encode_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        decoded = decoder.decode(payload, None, k, base)
        decode_s.append(time.perf_counter() - start)
        if k > 0:
            bits.append(8.0 * payload.total_bytes / (width * height))
        decoded = dataclasses.replace(
            decoded, view=packed.view, proj=packed.proj, smooth_normals=smooth
        )
        later = path.at(k / FPS + AGE_S)
        truth = tracer.render(later, width, height, smooth)
        pipeline.upload(decoded)
        result = pipeline.warp(later, width, height, WARP)
        scores.append(psnr(result.color, truth.final, ~result.undefined))
    tracer.release()
    return StreamResult(
        float(np.mean(bits)),
        float(np.mean(scores)),
        1e3 * statistics.median(encode_s),
        1e3 * statistics.median(decode_s),
    )


def motion_rows(
    ctx: moderngl.Context,
    cases: list[tuple[str, Scene, str]],
    width: int,
    height: int,
    frames: int,
) -> list[list[str]]:
    """One row per case: both codecs' bits per pixel and PSNR, the loss, the targets."""
    rows = []
    for name, scene, smooth in cases:
        lossless = run_stream(ctx, scene, smooth, "lossless", width, height, frames)
        lossy = run_stream(ctx, scene, smooth, "lossy", width, height, frames)
        loss = lossless.mean_psnr - lossy.mean_psnr
        met = lossy.bits_per_pixel <= TARGET_BPP and loss <= TARGET_LOSS_DB
        rows.append([
            name, smooth, f"{lossless.bits_per_pixel:.2f}", f"{lossy.bits_per_pixel:.2f}",
            f"{lossless.mean_psnr:.2f}", f"{lossy.mean_psnr:.2f}", f"{loss:.3f}",
            f"{lossy.encode_ms:.1f}", f"{lossy.decode_ms:.1f}", "met" if met else "MISSED",
        ])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    return rows


MOTION_COLUMNS = [
    "scene", "smoothing", "lossless bits/px", "lossy bits/px", "lossless PSNR", "lossy PSNR",
    "loss dB", "lossy encode ms", "lossy decode ms", "target",
]  # fmt: skip


def motion_text(width: int, height: int, frames: int) -> str:
    return (
        f"On a moving camera at {width}x{height}: {frames} references of an orbit (20°/s, one "
        f"per frame at {FPS:g} fps) coded as one session's stream (lossy colours coded against "
        f"the frame before, quality {QUALITY}), each warped to the camera {1e3 * AGE_S:g} ms "
        "later and scored against a fresh raytrace. bits/px: all frames but the first; loss: "
        f"mean PSNR lossless - lossy. Targets: lossy ≤ {TARGET_BPP} bits/px, loss ≤ "
        f"{TARGET_LOSS_DB} dB.\n\n"
    )
