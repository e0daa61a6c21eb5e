"""``rwarp harness``: its options (registered by ``rwarp.cli``) and its handler."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from rwarp.common.cli import USER_ERROR_EXIT, UserError, option_error, parse_vec3
from rwarp.common.extras import MissingExtraError, require
from rwarp.common.pose_prediction import PREDICT_BY_DEFAULT
from rwarp.common.session_params import DEFAULT_SCENE

DEFAULT_METHODS = "stale,diffuse,full"

MAX_FRAMES = 100_000  # display frames per run (about 28 minutes at 60 Hz)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from rwarp.client.warp_settings import DEFAULT_SETTINGS
    from rwarp.common.session_options import add_session_arguments
    from rwarp.harness.defaults import HARNESS_SESSION, HARNESS_SESSION_OPTIONS

    harness = subparsers.add_parser(
        "harness",
        help="latency simulation: warp methods scored against ground truth on a simulated clock",
        description="Start rwarp serve on loopback, stream the references an event simulation "
        "of the network asks for, warp the newest arrived one to every display frame with each "
        "method, score it against a raytrace, and write frames.csv, summary.json and images/ "
        "to --out (docs/harness.md).",
    )

    def error(message: str) -> None:
        harness.exit(USER_ERROR_EXIT, f"{harness.prog}: error: {message}\n")

    harness.error = error  # type: ignore[method-assign,assignment]
    add = harness.add_argument
    add(
        "--scene",
        default=DEFAULT_SCENE,
        help="a built-in scene or a .json scene file (docs/scenes.md)",
    )
    add("--path", default="orbit", help="orbit, strafe, turn, shake, stopgo or a path FILE")
    add("--seconds", type=float, default=3.0, help="simulated time (default 3)")
    add("--display-hz", type=float, default=60.0, help="display rate (default 60)")
    add("--methods", default=DEFAULT_METHODS, help=f"comma-separated (default {DEFAULT_METHODS})")
    add("--steps", default="", help="add full@N for each N, e.g. 5,20,100")
    add(
        "--early-exit",
        dest="early_exit",
        action=argparse.BooleanOptionalAction,
        default=DEFAULT_SETTINGS.early_exit,
        help="stop each search once its match is within the threshold (default: run it until "
        "it converges or its steps are spent)",
    )
    add(
        "--edge-fallback",
        dest="edge_fallback",
        action=argparse.BooleanOptionalAction,
        default=DEFAULT_SETTINGS.edge_fallback,
        help="a match in a cell that mixes sky and hits gives way to an acceptable clean one "
        "(default: on)",
    )
    add("--render-ms", type=float, help="fixed server time per reference (default: measured)")
    add(
        "--latency-ms",
        default="50",
        metavar="MS[,MS...]",
        help="one-way delay (default 50); several: a latency sweep, one run each",
    )
    add("--jitter-ms", type=float, default=0.0)
    add("--bandwidth-mbps", type=float, help="cap per direction (default none)")
    add("--loss", type=float, default=0.0, help="share of frames lost, 0..1")
    add("--spike", help="START_S,DURATION_S,LATENCY_MS: a latency spike")
    add("--seed", type=int, default=0, help="seed of jitter and loss")
    add_session_arguments(harness, HARNESS_SESSION, HARNESS_SESSION_OPTIONS)
    add(
        "--keep-frames",
        help="display frames to save as images, e.g. 0,30,60 (default: the first, the middle "
        "and the last; '' for none)",
    )
    add("--no-flip", dest="flip", action="store_false", help="skip FLIP (slow at large sizes)")
    add("--eye", type=parse_vec3, help="start x,y,z (default: the scene's camera)")
    add("--target", type=parse_vec3, help="start point looked at (default: the scene's)")
    add("--fov", type=float, help="vertical field of view, deg (default: the scene's)")
    add("--realtime", action="store_true", help="through DelayProxy on the wall clock")
    add(
        "--predict",
        action=argparse.BooleanOptionalAction,
        default=PREDICT_BY_DEFAULT,
        help="the server renders for the pose predicted at display time, as rwarp view asks "
        "(default on; --no-predict with +predict methods compares both in one run)",
    )
    add("--no-report", dest="report", action="store_false", help="skip charts and report.html")
    add("--server", help="use this rwarp serve (ws://...) instead of starting one")
    add("--out", type=Path, required=True, help="folder for the outputs")
    add("--suite", choices=("stability",), help="run a named suite instead (docs/stability.md)")
    add("--quick", action="store_true", help="with --suite: the small, short versions")
    add("--cases", help="with --suite: only these cases, e.g. at_rest,rough (default: all)")
    harness.set_defaults(handler=run_harness_command)


def _ints(option: str, text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(value) for value in text.split(",") if value.strip())
    except ValueError:
        raise UserError(f"{option}: expected comma-separated whole numbers, got {text!r}") from None
    if any(value < 0 for value in values):
        raise UserError(f"{option}: frame numbers must be >= 0")
    return values


def parse_latencies(text: str) -> tuple[float, ...]:
    """``"10,50,150"`` -> (10.0, 50.0, 150.0); a ``UserError`` naming ``--latency-ms`` for an
    empty item, a non-number, a negative or non-finite value, or a repeated one."""
    values: list[float] = []
    for item in text.split(","):
        where = f"{item.strip()!r} in {text!r}"
        if not item.strip():
            raise UserError(f"--latency-ms: an empty item in {text!r}")
        try:
            value = float(item)
        except ValueError:
            raise UserError(f"--latency-ms: {where} is not a number (ms)") from None
        if not (math.isfinite(value) and value >= 0):
            raise UserError(f"--latency-ms: {where} must be a finite number >= 0")
        if value in values:
            raise UserError(f"--latency-ms: {where} repeats an earlier latency")
        values.append(value)
    return tuple(values)


def _spike(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        start, duration, latency = (float(value) for value in text.split(","))
    except ValueError:
        raise UserError(f"--spike: expected START_S,DURATION_S,LATENCY_MS, got {text!r}") from None
    return start, duration, latency


def _case_names(text: str, known: Sequence[str]) -> tuple[str, ...]:
    """The --cases list: known names, each once, in the order given."""
    names = tuple(dict.fromkeys(name.strip() for name in text.split(",") if name.strip()))
    unknown = [name for name in names if name not in known]
    if not names or unknown:
        what = f"unknown case {unknown[0]!r}" if unknown else "no case named"
        raise UserError(f"--cases {text!r}: {what} (expected some of {', '.join(known)})")
    return names


def run_harness_command(args: argparse.Namespace) -> int:
    from rwarp.harness.errors import HarnessError

    try:
        return _run_harness_command(args)
    except HarnessError as error:  # the library names a setting: say the option
        raise UserError(error.option_text()) from None


def _run_harness_command(args: argparse.Namespace) -> int:
    try:
        require("harness", "rwarp harness")
        if args.flip:
            require("flip", "FLIP scores (or use --no-flip)")
    except MissingExtraError as error:
        raise UserError(str(error)) from None
    from rwarp.common.session_options import session_from_args
    from rwarp.harness.defaults import HARNESS_SESSION, HARNESS_SESSION_OPTIONS
    from rwarp.harness.netsim import NetworkProfile
    from rwarp.harness.run import run_harness
    from rwarp.harness.scoring import parse_methods
    from rwarp.harness.settings import HarnessSettings

    if (args.quick or args.cases is not None) and args.suite is None:
        raise UserError("--quick and --cases go with --suite stability")
    latencies = parse_latencies(args.latency_ms)
    if args.suite is not None and len(latencies) > 1:
        raise UserError(
            f"--latency-ms {args.latency_ms}: a latency list goes without --suite "
            "(the suite's cases set their own networks)"
        )
    if args.suite == "stability":
        from rwarp.harness.stability import CASE_NAMES, run_suite

        names = CASE_NAMES if args.cases is None else _case_names(args.cases, CASE_NAMES)
        document = run_suite(
            args.out,
            quick=args.quick,
            names=names,
            server=args.server,
            flip=args.flip,
            report=args.report,
        )
        return 0 if all(case["passed"] for case in document["cases"]) else 1
    for option, value in (("--seconds", args.seconds), ("--display-hz", args.display_hz)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{option} must be a positive number, got {value}")
    frames = max(1, round(args.seconds * args.display_hz))  # as HarnessSettings.frames
    if frames > MAX_FRAMES:
        raise UserError(
            f"--seconds {args.seconds:g} at --display-hz {args.display_hz:g} is {frames} "
            f"display frames; at most {MAX_FRAMES} per run"
        )
    if args.keep_frames is None:  # what the report's images are for: start, middle, end
        keep_frames = tuple(sorted({0, frames // 2, frames - 1}))
    else:
        keep_frames = _ints("--keep-frames", args.keep_frames)
    beyond = [frame for frame in keep_frames if frame >= frames]
    if beyond:
        raise UserError(f"--keep-frames {beyond[0]}: the run has display frames 0..{frames - 1}")
    if args.render_ms is not None and not (math.isfinite(args.render_ms) and args.render_ms > 0):
        raise UserError(f"--render-ms must be positive, got {args.render_ms}")
    try:
        session = session_from_args(args, HARNESS_SESSION, HARNESS_SESSION_OPTIONS)
        methods = tuple(
            parse_methods(args.methods, args.steps, args.early_exit, args.edge_fallback)
        )
        network = NetworkProfile(
            latency_ms=latencies[0],
            jitter_ms=args.jitter_ms,
            bandwidth_mbps=args.bandwidth_mbps,
            loss=args.loss,
            seed=args.seed,
            spike=_spike(args.spike),
        )
    except ValueError as error:  # NetworkProfile.<field> -> the option that set it
        raise UserError(option_error(error, "NetworkProfile")) from None
    settings = HarnessSettings(
        methods=methods,
        scene=args.scene,
        path=args.path,
        seconds=args.seconds,
        session=session,
        display_hz=args.display_hz,
        render_ms=args.render_ms,
        keep_frames=keep_frames,
        flip=args.flip,
        eye=args.eye,
        target=args.target,
        fov_deg=args.fov,
        server=args.server,
        realtime=args.realtime,
        predict=args.predict,
    )
    if len(latencies) > 1:
        from rwarp.harness.sweep import run_latency_sweep

        report = run_latency_sweep(settings, network, latencies, args.out, args.report)
        if report is not None:
            print(f"harness: report {report}", file=sys.stderr)
        return 0
    run_harness(settings, network, args.out)
    if args.report:
        from rwarp.harness.report import write_report

        print(f"harness: report {write_report(args.out)}", file=sys.stderr)
    return 0
