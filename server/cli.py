"""Server-side subcommands of ``rwarp``: ``render`` (one layer set to files) and ``serve``."""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rwarp.common.cli import (
    PROCESS_STARTED,
    UserError,
    check_sides,
    make_out_dir,
    one_line_errors,
    parse_vec3,
)
from rwarp.common.extras import MissingExtraError, require
from rwarp.common.json_files import write_json
from rwarp.common.layers import SMOOTHING_MODES
from rwarp.common.session_params import DEFAULT_SCENE

if TYPE_CHECKING:
    from rwarp.server.raytracer import RenderTimings

DEFAULT_WIDTH, DEFAULT_HEIGHT = 1280, 720


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    render = subparsers.add_parser(
        "render",
        help="raytrace one layered G-buffer to DIR/layers.npz and PNG views",
        description="Raytrace the layers of one reference view and write them to --out.",
    )
    render.add_argument(
        "--scene", default=DEFAULT_SCENE, help="built-in name (thesis, rough) or a .json file"
    )
    render.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    render.add_argument("--height", type=int, default=DEFAULT_HEIGHT)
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
    render.add_argument(
        "--exr",
        action="store_true",
        help="also write DIR/layers.exr, every layer in one OpenEXR file (tev, Blender, Nuke); "
        "needs rwarp[exr]",
    )
    render.add_argument("--out", type=Path, required=True, help="output directory")
    one_line_errors(render)
    render.set_defaults(handler=run_render)
    register_serve(subparsers)


def run_render(args: argparse.Namespace) -> int:
    started = PROCESS_STARTED
    if args.exr:  # before the work, not after it
        try:
            require("exr", "--exr")
        except MissingExtraError as error:
            raise UserError(str(error)) from None
    from rwarp.common.camera import Camera, guard_band
    from rwarp.common.gl import GLError
    from rwarp.common.layers import packed_arrays, save_npz
    from rwarp.common.progress import stage
    from rwarp.common.visualize import layer_pictures
    from rwarp.server.builtin_scenes import load_scene
    from rwarp.server.layers_exr import save_exr
    from rwarp.server.raytracer import MAX_IMAGE_SIDE, Raytracer

    check_sides({"--width": args.width, "--height": args.height}, 1, MAX_IMAGE_SIDE)
    wall = {"start-up": time.perf_counter() - started}  # interpreter, imports, arguments
    mark = time.perf_counter()
    scene = load_scene(args.scene)
    base = scene.camera
    try:
        camera = base
        if args.eye is not None or args.target is not None:  # placed anew, +Y up
            camera = Camera.look_at(
                eye=args.eye if args.eye is not None else base.eye,
                target=args.target if args.target is not None else base.target,
                fov_y_deg=base.fov_y_deg,
                near=base.near,
                far=base.far,
            )
        if args.fov is not None:
            camera = camera.with_fov(args.fov)
        camera, width, height = guard_band(camera, args.width, args.height, args.guard_band)
    except ValueError as error:
        raise UserError(f"camera: {error}") from None
    make_out_dir(args.out)
    try:
        tracer = Raytracer(scene)
    except GLError as error:
        raise UserError(str(error)) from None
    wall["scene"], mark = time.perf_counter() - mark, time.perf_counter()
    stage("render", f"scene {scene.name} ready in {wall['scene']:.1f} s; tracing {width}x{height}")
    layers = tracer.render(camera, width, height, args.smooth_normals)
    if tracer.glass is not None:  # the refraction layer exists only as a packed frame's words
        frame = tracer.render_packed(camera, width, height, args.smooth_normals, "lossless")
        layers.packed = packed_arrays(frame)
    wall["render"], mark = time.perf_counter() - mark, time.perf_counter()
    stage("render", f"traced in {wall['render']:.1f} s; writing layers.npz and pictures")
    save_npz(args.out / "layers.npz", layers)
    wall["layers.npz"], mark = time.perf_counter() - mark, time.perf_counter()
    if args.exr:
        save_exr(args.out / "layers.exr", layers)
        wall["layers.exr"], mark = time.perf_counter() - mark, time.perf_counter()
    _write_pictures(args.out, layer_pictures(layers))
    wall["pictures"] = time.perf_counter() - mark
    wall["total"] = time.perf_counter() - started
    report = {
        "scene": scene.name,
        "width": width,
        "height": height,
        "guard_band": args.guard_band,
        "smooth_normals": args.smooth_normals,
        "triangles": tracer.packed.counts["triangles"],
        "bvh_build_s": round(tracer.packed.bvh_build_s, 4),
        "timings_ms": gpu_timings(tracer.timings, args.smooth_normals),
        "wall_s": {stage: round(seconds, 3) for stage, seconds in wall.items()},
    }
    wall = report["wall_s"]  # the line says what the file says
    write_json(args.out / "render.json", report, indent=2)
    stages = ", ".join(f"{stage} {wall[stage]:.1f} s" for stage in WALL_STAGES if stage in wall)
    print(
        f"rendered {scene.name} at {width}x{height}: raytrace {tracer.timings.total_ms:.0f} ms "
        f"(first frame, shader JIT included); {wall['total']:.1f} s in all ({stages}) "
        f"-> {args.out}",
        file=sys.stderr,
    )
    return 0


WALL_STAGES = ("start-up", "scene", "render", "layers.npz", "layers.exr", "pictures")


def gpu_timings(timings: RenderTimings, smooth_normals: str) -> dict[str, float]:
    """The raytrace's stage times; without smoothing one fused pass traces both bounces, so
    there is no separate reflection time (and no smoothing) to report."""
    stages: dict[str, float] = {}
    if smooth_normals == "off":
        stages["primary_and_reflection"] = timings.primary_ms
    else:
        stages |= {
            "primary": timings.primary_ms,
            "smoothing": timings.smoothing_ms,
            "reflection": timings.reflection_ms,
        }
    stages |= {"readback": timings.readback_ms, "total": timings.total_ms}
    return {stage: round(ms, 2) for stage, ms in stages.items()}


def _write_pictures(folder: Path, pictures: Mapping[str, NDArray[np.uint8]]) -> None:
    from PIL import Image

    # zlib level 1: the 11 views at 1280x720 in 0.21 s instead of 0.45 s (PIL's default 6),
    # 1.0 MB instead of 0.63 MB.
    for name, picture in pictures.items():
        Image.fromarray(picture).save(folder / f"{name}.png", compress_level=1)


def register_serve(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``rwarp serve``: one option per ``ServerSettings`` field (env ``RWARP_<FIELD>``)."""
    from rwarp.server.settings import ServerSettings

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

    from rwarp.common.gl import GLError
    from rwarp.server.daemon import Daemon
    from rwarp.server.settings import ServerSettings
    from rwarp.server.threaded_server import listen_sockets

    given = {k: v for k, v in vars(args).items() if k in ServerSettings.model_fields}
    try:
        settings = ServerSettings(**given)
    except ValidationError as error:
        first = error.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else "settings"
        option = f"--{name.replace('_', '-')} / RWARP_{name.upper()}"
        # A validator's own ValueError, without pydantic's "Value error, " in front of it.
        cause = first.get("ctx", {}).get("error") if first["type"] == "value_error" else None
        raise UserError(f"{option}: {cause or first['msg']}") from None
    # Bound here, before anything starts: a port in use is one line, not uvicorn's six.
    try:
        listeners = listen_sockets(settings.host, settings.port)
    except OSError as error:
        reason = error.strerror or str(error)
        where = f"--host {settings.host} --port {settings.port}"
        raise UserError(f"{where}: cannot listen there ({reason})") from None
    daemon = Daemon(settings)
    try:
        daemon.hub.start()
    except GLError as error:
        for listener in listeners:
            listener.close()
        raise UserError(str(error)) from None
    # uvicorn announces only the sockets it binds itself: say where these serve.
    for listener in listeners:
        host, port = listener.getsockname()[:2]
        shown = f"[{host}]" if listener.family == socket.AF_INET6 else host
        logging.getLogger("uvicorn.error").info(
            "rwarp serve on http://%s:%d (websocket /ws; press CTRL+C to quit)", shown, port
        )
    daemon.run(sockets=listeners)
    return 0
