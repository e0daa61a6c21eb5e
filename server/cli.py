"""Server-side subcommands of ``rwarp``: ``render`` (one layer set to files) and ``serve``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.cli import UserError, make_out_dir, parse_vec3, positive_int
from common.layers import SMOOTHING_MODES

DEFAULT_WIDTH, DEFAULT_HEIGHT = 1280, 720


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    render = subparsers.add_parser(
        "render",
        help="raytrace one layered G-buffer to DIR/layers.npz and PNG views",
        description="Raytrace the layers of one reference view and write them to --out.",
    )
    render.add_argument(
        "--scene", default="thesis", help="built-in name (thesis, rough) or a .json file"
    )
    render.add_argument("--width", type=positive_int, default=DEFAULT_WIDTH)
    render.add_argument("--height", type=positive_int, default=DEFAULT_HEIGHT)
    render.add_argument(
        "--eye", type=parse_vec3, help="camera position x,y,z (default: the scene's)"
    )
    render.add_argument(
        "--target", type=parse_vec3, help="point looked at x,y,z (default: the scene's)"
    )
    render.add_argument("--fov", type=float, help="vertical field of view in degrees")
    render.add_argument("--smooth-normals", choices=SMOOTHING_MODES, default="off")
    render.add_argument(
        "--guard-band",
        type=float,
        default=0.0,
        metavar="MARGIN",
        help="render this fraction wider on every side (and that many more pixels) so a "
        "client can warp turns without black edges, e.g. 0.2",
    )
    render.add_argument("--out", type=Path, required=True, help="output directory")
    render.set_defaults(handler=run_render)
    register_serve(subparsers)


def run_render(args: argparse.Namespace) -> int:
    from common.camera import Camera, guard_band
    from common.gl import GLError
    from common.layers import save_npz
    from common.visualize import layer_pictures
    from server.builtin_scenes import load_scene
    from server.raytracer import Raytracer

    scene = load_scene(args.scene)
    base = scene.camera
    try:
        camera = Camera(
            eye=args.eye if args.eye is not None else base.eye,
            target=args.target if args.target is not None else base.target,
            up=base.up,
            fov_y_deg=args.fov if args.fov is not None else base.fov_y_deg,
            near=base.near,
            far=base.far,
        )
        camera, width, height = guard_band(camera, args.width, args.height, args.guard_band)
    except ValueError as error:
        raise UserError(f"camera: {error}") from None
    make_out_dir(args.out)
    try:
        tracer = Raytracer(scene)
    except GLError as error:
        raise UserError(str(error)) from None
    layers = tracer.render(camera, width, height, args.smooth_normals)
    save_npz(args.out / "layers.npz", layers)
    _write_pictures(args.out, layer_pictures(layers))
    report = {
        "scene": scene.name,
        "width": width,
        "height": height,
        "guard_band": args.guard_band,
        "smooth_normals": args.smooth_normals,
        "triangles": tracer.packed.counts["triangles"],
        "bvh_build_s": round(tracer.packed.bvh_build_s, 4),
        "timings_ms": {
            "primary": round(tracer.timings.primary_ms, 2),
            "smoothing": round(tracer.timings.smoothing_ms, 2),
            "reflection": round(tracer.timings.reflection_ms, 2),
            "readback": round(tracer.timings.readback_ms, 2),
            "total": round(tracer.timings.total_ms, 2),
        },
    }
    (args.out / "render.json").write_text(json.dumps(report, indent=2) + "\n")
    print(
        f"rendered {scene.name} at {width}x{height} in {tracer.timings.total_ms:.0f} ms "
        f"(first frame, includes shader JIT) -> {args.out}",
        file=sys.stderr,
    )
    return 0


def _write_pictures(folder: Path, pictures: Mapping[str, NDArray[np.uint8]]) -> None:
    from PIL import Image

    for name, picture in pictures.items():
        Image.fromarray(picture).save(folder / f"{name}.png")


def register_serve(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``rwarp serve``: one option per ``ServerSettings`` field (env ``RWARP_<FIELD>``)."""
    from server.settings import ServerSettings

    serve = subparsers.add_parser(
        "serve",
        help="stream rendered layers to clients over a websocket (docs/serve.md)",
        description="Run the rendering server. Every option can also be set by the "
        "environment variable RWARP_<OPTION> (e.g. RWARP_TOKEN); options win.",
    )
    for name, field in ServerSettings.model_fields.items():
        default = field.get_default()
        shown = "none" if default is None else default
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        serve.add_argument(
            "--" + name.replace("_", "-"),
            dest=name,
            default=argparse.SUPPRESS,
            metavar=str(extra.get("metavar", name.upper())),
            help=f"{field.description} (env RWARP_{name.upper()}, default {shown})",
        )
    serve.set_defaults(handler=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from common.gl import GLError
    from server.daemon import Daemon
    from server.settings import ServerSettings

    given = {k: v for k, v in vars(args).items() if k in ServerSettings.model_fields}
    try:
        settings = ServerSettings(**given)
    except ValidationError as error:
        first = error.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else "settings"
        option = f"--{name.replace('_', '-')} / RWARP_{name.upper()}"
        raise UserError(f"{option}: {first['msg']}") from None
    daemon = Daemon(settings)
    try:
        daemon.hub.start()
    except GLError as error:
        raise UserError(str(error)) from None
    daemon.run()
    return 0
