"""``rwarp warp``: one reference (``layers.npz``) warped to a display camera, with diagnostics.

It loads a ``layers.npz``, packs it into a frame's words with the server's GLSL packer (so
it warps exactly what a streamed frame would), warps it to the camera given on the command
line and writes the warped frame with diagnostic pictures and ``stats.json``
(``docs/warp.md``). It uses both the client and the server, so it sits on the top floor.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rwarp.client.warp import (
    FILLED,
    MAX_DISPLAY_SIDE,
    SPLATTED,
    UNDEFINED,
    WarpResult,
    WarpSettings,
)
from rwarp.client.warp_settings import BOUNDED_OPTION, add_warp_arguments, warp_from_args
from rwarp.common.cli import UserError, check_sides, make_out_dir, one_line_errors, parse_vec3
from rwarp.common.json_files import write_json
from rwarp.common.layers import LayerSet

# The warp's options here: all but the two-reference blend, which needs a stream.
WARP_COMMAND_OPTIONS = (
    "method", "steps", "threshold_rad", "step_rule", "early_exit", "exit_px", "hole_fill",
    "fill_radius", "max_footprint_px", "restore_detail", "edge_fallback", BOUNDED_OPTION,
)  # fmt: skip
# coverage.png: one colour per pixel status (docs/warp.md).
COVERAGE_COLORS: dict[int, tuple[int, int, int]] = {
    SPLATTED: (96, 96, 96),  # grey: a warped point landed here
    FILLED: (255, 176, 0),  # amber: hole filled from a neighbour
    UNDEFINED: (230, 30, 30),  # red: nothing to show (the stale image is used)
}
# failed.png: failed searches over the warped image dimmed to this factor.
FAILED_COLOR = (255, 0, 255)
FAILED_DIM = 0.35
# steps.png: pixels without a search are black; searched ones follow this ramp from 0 steps
# to the step budget (--steps).
STEPS_RAMP = (
    (0.0, (30, 60, 200)),  # blue
    (1.0 / 3.0, (0, 190, 190)),  # cyan
    (2.0 / 3.0, (240, 220, 0)),  # yellow
    (1.0, (230, 30, 30)),  # red
)
NO_SEARCH_COLOR = (0, 0, 0)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    warp = subparsers.add_parser(
        "warp",
        help="warp a rendered reference (layers.npz) to another camera, with diagnostics",
        description="Warp the reference layers to the display camera --eye/--target and "
        "write warped.png, coverage.png, failed.png, steps.png and stats.json to --out.",
    )
    one_line_errors(warp)
    warp.add_argument(
        "--layers", type=Path, required=True, help="a layers.npz (or the folder holding one)"
    )
    warp.add_argument("--eye", type=parse_vec3, required=True, help="display camera x,y,z")
    warp.add_argument("--target", type=parse_vec3, required=True, help="point looked at x,y,z")
    warp.add_argument("--up", type=parse_vec3, default=(0.0, 1.0, 0.0), help="default 0,1,0")
    warp.add_argument(
        "--fov",
        type=float,
        help="display vertical field of view in degrees (default: the "
        "reference's; give the display's when the reference has a guard band)",
    )
    warp.add_argument("--width", type=int, help="display width (default: reference)")
    warp.add_argument("--height", type=int, help="display height (default: reference)")
    add_warp_arguments(warp, WARP_COMMAND_OPTIONS)
    warp.add_argument("--out", type=Path, required=True, help="output directory")
    warp.set_defaults(handler=run_warp)


def run_warp(args: argparse.Namespace) -> int:
    from rwarp.client.warp import WarpPipeline
    from rwarp.common.camera import Camera, frustum
    from rwarp.common.gl import GLError

    check_sides({"--width": args.width, "--height": args.height}, 1, MAX_DISPLAY_SIDE)
    try:
        settings = warp_from_args(args, WARP_COMMAND_OPTIONS)
    except ValueError as error:
        raise UserError(f"settings: {error}") from None
    path = args.layers / "layers.npz" if args.layers.is_dir() else args.layers
    layers = _load_layers(path)
    ref_fov, near, far = frustum(layers.proj)
    width, height = _display_size(args.width, args.height, layers.width, layers.height)
    try:
        camera = Camera.look_at(
            eye=np.array(args.eye),
            target=np.array(args.target),
            up=np.array(args.up),
            fov_y_deg=args.fov if args.fov is not None else ref_fov,
            near=near,
            far=far,
        )
    except ValueError as error:
        raise UserError(f"camera: {error}") from None
    if args.fov is None:
        _hint_guard_band(path.parent)
    try:
        pipeline = WarpPipeline()
    except GLError as error:
        raise UserError(str(error)) from None
    try:
        # The reference as a client would receive it from the server (lossless codec): the
        # packed frame that rides along with a scene with glass (its refraction layer is in
        # its words only), else the float layers packed by the server's GPU code (this tool
        # sits above both sides).
        from rwarp.server.layer_packer import pack_layers

        frame = layers.packed_frame()
        if frame is None:
            try:
                frame = pack_layers(pipeline.ctx, layers)
            except ValueError as error:
                raise UserError(f"{path}: {error}") from None
        # The first upload and warp allocate buffers and compile the shaders; time the second.
        pipeline.upload(frame)
        pipeline.warp(camera, width, height, settings)
        pipeline.upload(frame)
        result = pipeline.warp(camera, width, height, settings)
        upload_ms = pipeline.upload_ms
    finally:
        pipeline.release()
        pipeline.ctx.release()
    make_out_dir(args.out)
    _write_pictures(args.out, diagnostic_pictures(result, settings))
    stats: dict[str, Any] = {
        "layers": str(path),
        "reference": {
            "width": layers.width,
            "height": layers.height,
            "fov_deg": ref_fov,
            "eye": [float(v) for v in layers.eye],
            "smooth_normals": layers.smooth_normals,
        },
        "display": {
            "width": width,
            "height": height,
            "fov_deg": float(camera.fov_y_deg),
            "eye": [float(v) for v in camera.eye],
            "target": [float(v) for v in camera.target],
            "up": [float(v) for v in camera.up],
        },
        **warp_report(result, settings, upload_ms),
    }
    write_json(args.out / "stats.json", stats, indent=2)
    print(
        f"warped {layers.width}x{layers.height} -> {width}x{height} ({settings.method}): "
        f"coverage {stats['coverage']:.1%}, failed {stats['failed_share']:.1%} of reflective, "
        f"{stats['total_ms']:.2f} ms after warm-up -> {args.out}",
        file=sys.stderr,
    )
    return 0


def _load_layers(path: Path) -> LayerSet:
    from rwarp.common.layers import load_npz

    try:
        return load_npz(path)
    except (zipfile.BadZipFile, zlib.error, EOFError, KeyError) as error:
        # load_npz only converts OSError/ValueError; damaged archives raise these instead.
        raise UserError(f"{path}: not a readable layers.npz ({error})") from None


def _display_size(
    width: int | None, height: int | None, ref_width: int, ref_height: int
) -> tuple[int, int]:
    """The display size: as given, the reference's, or one side from the reference aspect."""
    if width is None and height is None:
        return ref_width, ref_height
    if width is None:
        assert height is not None
        return max(1, round(height * ref_width / ref_height)), height
    if height is None:
        return width, max(1, round(width * ref_height / ref_width))
    return width, height


def _hint_guard_band(folder: Path) -> None:
    """Warn when render.json beside the layers says they carry a guard band."""
    try:
        margin = float(json.loads((folder / "render.json").read_text())["guard_band"])
    except (OSError, ValueError, KeyError, TypeError):
        return
    if margin > 0.0:
        print(
            f"note: the reference has a {margin:g} guard band; give the display --fov, "
            "--width and --height to crop it away",
            file=sys.stderr,
        )


def warp_report(result: WarpResult, settings: WarpSettings, upload_ms: float) -> dict[str, Any]:
    """stats.json's measurements: the pipeline's stats plus settings and summed timings."""
    stats: dict[str, Any] = {"settings": asdict(settings), "timed_after_warmup": True}
    stats.update(result.stats())
    pass_ms = {key: value for key, value in stats.items() if key.endswith("_ms")}
    splat = [value for key, value in pass_ms.items() if key.startswith("splat_")]
    if splat:
        stats["splat_ms"] = sum(splat)
    stats["upload_ms"] = upload_ms
    stats["total_ms"] = sum(pass_ms.values())
    return stats


def diagnostic_pictures(result: WarpResult, settings: WarpSettings) -> dict[str, NDArray[np.uint8]]:
    """warped, coverage, failed and steps pictures (8-bit RGB), keyed by file stem."""
    from rwarp.common.visualize import color_to_8bit

    warped = color_to_8bit(result.color)
    coverage = np.zeros_like(warped)
    for status, color in COVERAGE_COLORS.items():
        coverage[(result.status & 3) == status] = color
    failed = np.asarray(np.round(warped * FAILED_DIM), np.uint8)
    failed[result.failed] = FAILED_COLOR
    budget = max(settings.steps, 1)
    steps = _ramp(np.clip(result.steps / budget, 0.0, 1.0))
    steps[~result.reflective] = NO_SEARCH_COLOR
    return {"warped": warped, "coverage": coverage, "failed": failed, "steps": steps}


def _ramp(t: NDArray[np.floating]) -> NDArray[np.uint8]:
    stops = np.array([stop for stop, _ in STEPS_RAMP])
    colors = np.array([color for _, color in STEPS_RAMP], np.float64)
    channels = [np.interp(t, stops, colors[:, c]) for c in range(3)]
    return np.asarray(np.round(np.stack(channels, axis=-1)), np.uint8)


def _write_pictures(folder: Path, pictures: Mapping[str, NDArray[np.uint8]]) -> None:
    from PIL import Image

    for name, picture in pictures.items():
        Image.fromarray(picture).save(folder / f"{name}.png")
