"""``rwarp view``: its options (registered by ``rwarp.cli``) and its handler, which
checks them and runs the window (``rwarp.client.viewer``) or the headless client
(``rwarp.client.headless``). What it prints and how it exits: ``docs/view.md``.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np

from rwarp.client.warp_settings import add_warp_arguments, warp_from_args
from rwarp.common.camera import START_EYE, START_FOV_DEG, START_TARGET
from rwarp.common.cli import UserError, parse_vec3, positive_int
from rwarp.common.pose_prediction import PREDICT_BY_DEFAULT
from rwarp.common.session_options import add_session_arguments, session_from_args
from rwarp.common.session_params import SessionParams

VIEW_WARP_OPTIONS = ("method", "steps", "references")


def register(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``view`` to ``subparsers``; returns its parser."""
    from rwarp.client.display import DEFAULT_CONNECT_TIMEOUT_S, DEFAULT_SERVER

    view = subparsers.add_parser(
        "view",
        help="the streaming client: a window that warps the server's newest frame",
        description="Connect to rwarp serve and show the scene in a window, warping the "
        "newest received frame to the live camera; --headless runs offscreen along a camera "
        "path and writes frames and log.json to --out.",
    )
    view.add_argument("--server", default=DEFAULT_SERVER, help=f"default {DEFAULT_SERVER}")
    view.add_argument(
        "--token", default=os.environ.get("RWARP_TOKEN"), help="default: $RWARP_TOKEN"
    )
    add_session_arguments(view, SessionParams.tool_defaults())
    add_warp_arguments(view, VIEW_WARP_OPTIONS)
    view.add_argument(
        "--predict",
        action=argparse.BooleanOptionalAction,
        default=PREDICT_BY_DEFAULT,
        help="ask the server to render for the predicted pose at display time (default on)",
    )
    view.add_argument("--eye", type=parse_vec3, default=START_EYE, help="start x,y,z")
    view.add_argument("--target", type=parse_vec3, default=START_TARGET)
    view.add_argument(
        "--fov", type=float, default=START_FOV_DEG, help="vertical field of view, deg"
    )
    view.add_argument(
        "--frames", type=positive_int, help="stop after N frames (from the first received)"
    )
    view.add_argument("--screenshot", type=Path, help="window: save the last frame as PNG")
    view.add_argument("--record", type=Path, help="window: save the camera path flown")
    view.add_argument("--no-vsync", dest="vsync", action="store_false")
    view.add_argument("--headless", action="store_true", help="offscreen (EGL), no window")
    view.add_argument("--path", default="orbit", help="headless: orbit, strafe, turn or FILE")
    view.add_argument("--out", type=Path, help="headless: folder for frames and log.json")
    view.add_argument("--fps", type=float, default=30.0, help="headless display rate")
    view.add_argument("--unpaced", action="store_true", help="headless: run as fast as possible")
    view.add_argument(
        "--connect-timeout",
        type=float,
        default=DEFAULT_CONNECT_TIMEOUT_S,
        metavar="S",
        help="give up when no session came up within S seconds "
        f"(default {DEFAULT_CONNECT_TIMEOUT_S:g}); later losses are retried for ever",
    )
    view.add_argument("--first-frame-timeout", type=float, default=60.0, metavar="S")
    view.set_defaults(handler=run_view)
    return view


def run_view(args: argparse.Namespace) -> int:
    from rwarp.client.camera_path import make_path
    from rwarp.client.display import ClientOptions
    from rwarp.client.session_rules import check_server_url
    from rwarp.common.camera import Camera

    if args.headless and (args.frames is None or args.out is None):
        raise UserError("--headless needs --frames and --out")
    if args.headless and (args.screenshot or args.record):
        raise UserError("--screenshot and --record are for the window, not --headless")
    if args.screenshot and args.frames is None:
        raise UserError("--screenshot needs --frames (the frame to save)")
    if not args.fps > 0:
        raise UserError(f"--fps must be positive, got {args.fps}")
    if not 0 < args.connect_timeout < math.inf:
        raise UserError(f"--connect-timeout must be positive seconds, got {args.connect_timeout}")
    try:
        start = Camera.look_at(np.array(args.eye), np.array(args.target), fov_y_deg=args.fov)
        options = ClientOptions(
            start=start,
            server=args.server,
            token=args.token,
            session=session_from_args(args, SessionParams.tool_defaults()),
            warp=warp_from_args(args, VIEW_WARP_OPTIONS),
            predict=args.predict,
            connect_timeout_s=args.connect_timeout,
        )
        options.hello()  # checks the token as the server would
        check_server_url(args.server)
    except ValueError as error:
        raise UserError(str(error)) from None
    if args.headless:
        from rwarp.client.headless import run_headless

        path = make_path(args.path, start)
        run_headless(
            options,
            path,
            args.frames,
            args.out,
            args.fps,
            not args.unpaced,
            args.first_frame_timeout,
        )
        return 0
    from rwarp.client.viewer import ViewerRun, run_viewer

    run = ViewerRun(args.frames, args.screenshot, args.record, args.first_frame_timeout, args.vsync)
    return run_viewer(options, run)
