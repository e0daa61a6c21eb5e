"""The harness targets of issue 5, measured with the real server and client (`rwarp harness`).

Usage: python bench/harness.py [--width 1280 --height 720 --seconds 1.0 --render-ms 60 --keep DIR
                                --no-record]

1. thesis, orbit, 50 ms each way (100 ms round trip), 60 Hz: reflective-pixel PSNR of stale,
   diffuse and full (full must beat both by clear margins).
2. rough, the same network, at the benchmark size and at 320x180: failed searches,
   reflective PSNR and flicker of full without smoothing, with thesis and aware smoothing,
   and with aware smoothing + detail restoration (target: failed searches down >= 50 %, PSNR
   loss <= 0.5 dB); the rough run's flicker chart goes to bench/charts/. Beside
   it, one warp measured directly (5 % move + 3 degree turn) for the failed share on the
   bumpy ball alone, with the smoothing's stride from the view and with stride 1.
3. A latency sweep (`--latency-ms 10,50,150`, thesis, 320x180): the shown reference ages with
   the round trip, while the image the user sees does not (apparent age, docs/harness.md).
4. A search-steps sweep (`--steps 1..280`, thesis, 640x360) with `--early-exit` and with
   `--no-early-exit`: accuracy against client ms, coverage and failed searches against steps.
The server time per reference is fixed (``--render-ms``, default 60 ms, what the 1280x720
thesis raytrace takes here) so that the reference age is the round trip plus a render, as on a
GPU server; measured times at 1280x720 include this machine's ~0.4 s numpy codec and make the
reference ~0.5 s old (``--render-ms 0``). Each run writes its own report (``--keep DIR``
keeps them); the sweep and steps charts are copied to bench/charts/ for BENCHMARKS.md. FLIP
is skipped for time.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.gl import create_context
from rwarp.harness.metrics import psnr

DISPLAY_HZ = 60
CHARTS = Path(__file__).resolve().parent / "charts"
STEPS = "1,2,5,10,20,40,80,160,280"
BUMPY_BALL = 4  # object id of the noise-displaced ball in the built-in rough scene

Table = dict[str, dict[str, float]]
RUN_HEADERS = [
    "run", "method", "PSNR refl.", "PSNR", "SSIM", "SSIM refl.", "failed", "flicker",
    "frame age ms", "apparent age ms", "warp ms",
]  # fmt: skip
BALL_HEADERS = [
    "size", "reference", "failed (ball)", "failed (all refl.)", "PSNR refl.", "PSNR ball",
    "smoothing ms",
]  # fmt: skip
SWEEP_HEADERS = [
    "round trip ms", "reference age ms", "apparent age stale", "apparent age diffuse",
    "apparent age full", "stale PSNR refl.", "full PSNR refl.",
]  # fmt: skip


def harness(out: Path, *args: str) -> None:
    command = [sys.executable, "-m", "rwarp", "harness", "--no-flip", "--out", str(out)]
    command += ["--display-hz", str(DISPLAY_HZ), *args]
    print("+", " ".join(command[2:]), file=sys.stderr, flush=True)
    subprocess.run(command, check=True)


def summary_of(run_dir: Path) -> dict[str, object]:
    summary: dict[str, object] = json.loads((run_dir / "summary.json").read_text())
    return summary


def methods(summary: dict[str, object]) -> Table:
    table = summary["methods"]
    assert isinstance(table, dict)
    return table


def method_row(label: str, name: str, m: dict[str, float]) -> list[str]:
    return [
        label,
        name,
        f"{m['psnr_reflective']:.2f}",
        f"{m['psnr']:.2f}",
        f"{m['ssim']:.3f}",
        f"{m['ssim_reflective']:.3f}",
        f"{m['failed_share']:.4f}",
        f"{m['flicker']:.4f}",
        f"{m['frame_age_ms']:.0f}",
        f"{m['apparent_age_ms']:.0f}",
        f"{m['warp_ms']:.1f}",
    ]


def smoothing_change(table: Table) -> tuple[float, float]:
    """(relative change of failed searches, reflective PSNR loss) of aware + restoration."""
    full, restored = table["full"], table["full+aware+restore"]
    failed = restored["failed_share"] / max(full["failed_share"], 1e-9) - 1.0
    return failed, full["psnr_reflective"] - restored["psnr_reflective"]


def bumpy_ball_rows(width: int, height: int) -> list[list[str]]:
    """One reference of rough at its camera, warped to a 5 % move + 3 degree turn."""
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer
    from rwarp.server.smoothing import AwareSettings, NormalSmoother

    ctx = create_context()
    tracer = Raytracer(builtin_scene("rough"), ctx)
    pipeline = WarpPipeline(ctx)
    display = tracer.scene.camera
    camera = moved_camera(display)  # the warp benchmark's move: 5 % sideways, 3 degrees
    truth = tracer.render(camera, width, height)
    ball = truth.object_id == BUMPY_BALL
    auto = AwareSettings().stride_for(height, display.fov_y_deg)
    variants = [("off", None, False), ("aware", 1, False), ("aware", 1, True)]
    variants += [("aware", auto, False), ("aware", auto, True)] if auto != 1 else []
    rows = []
    for mode, stride, restore in variants:
        if stride is not None:
            tracer.smoother = NormalSmoother(ctx, AwareSettings(stride=stride))
        reference = tracer.render_packed(display, width, height, mode)
        pipeline.upload(reference)
        result = pipeline.warp(camera, width, height, WarpSettings(restore_detail=restore))
        reflective = ~result.undefined & result.reflective & (truth.reflectivity > 0)
        name = "off" if mode == "off" else f"aware, stride {stride}" + (" + restore" * restore)
        rows.append(
            [
                f"{width}x{height}",
                name,
                f"{result.failed[ball].mean():.3f}",
                f"{result.failed[result.reflective].mean():.4f}",
                f"{psnr(result.color, truth.final, reflective):.2f}",
                f"{psnr(result.color, truth.final, reflective & ball):.2f}",
                f"{tracer.timings.smoothing_ms:.0f}",
            ]
        )
    pipeline.release()
    tracer.release()
    ctx.release()
    return rows


def copy_charts(run_dir: Path, names: dict[str, str]) -> list[str]:
    CHARTS.mkdir(exist_ok=True)
    copied = []
    for source, target in names.items():
        path = run_dir / "charts" / f"{source}.png"
        if path.exists():
            shutil.copyfile(path, CHARTS / target)
            copied.append(f"![{target}](bench/charts/{target})")
    return copied


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument(
        "--render-ms",
        type=float,
        default=60.0,
        help="fixed server time per reference (default 60, the 1280x720 thesis raytrace "
        "here; 0: measured render + encode)",
    )
    parser.add_argument("--keep", type=Path, help="keep the run folders here")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="rwarp-bench-harness-"))
    size = ["--width", str(args.width), "--height", str(args.height)]
    small = ["--width", "320", "--height", "180"]
    orbit = ["--path", "orbit", "--seconds", str(args.seconds)]
    if args.render_ms > 0:
        orbit += ["--render-ms", str(args.render_ms)]
    server_time = (
        f"server time per reference fixed at {args.render_ms:g} ms"
        if args.render_ms > 0
        else "server time per reference measured (render + encode)"
    )

    def run(name: str, scene: str, *rest: str) -> Table:
        harness(root / name, "--scene", scene, *orbit, *rest)
        return methods(summary_of(root / name))

    thesis = run("thesis", "thesis", *size, "--latency-ms", "50", "--methods", "stale,diffuse,full")
    smoothing = "full,full+thesis,full+aware,full+aware+restore"
    rough = run("rough", "rough", *size, "--latency-ms", "50", "--methods", smoothing)
    rough_small = run("rough_320", "rough", *small, "--latency-ms", "50", "--methods", smoothing)
    ball = bumpy_ball_rows(args.width, args.height)
    sweep_dir = root / "latency"
    harness(sweep_dir, "--scene", "thesis", *orbit, *small, "--latency-ms", "10,50,150",
            "--methods", "stale,diffuse,full")  # fmt: skip
    sweep = {
        latency: methods(summary_of(sweep_dir / f"latency_{latency}ms"))
        for latency in (10, 50, 150)
    }
    mid = ["--width", "640", "--height", "360", "--latency-ms", "50", "--methods", "full"]
    steps = run("steps", "thesis", *mid, "--steps", STEPS, "--early-exit")
    fixed = run("steps_fixed", "thesis", *mid, "--steps", STEPS, "--no-early-exit")

    rows = [method_row(f"thesis {args.width}x{args.height}", n, m) for n, m in thesis.items()]
    rows += [method_row(f"rough {args.width}x{args.height}", n, m) for n, m in rough.items()]
    rows += [method_row("rough 320x180", n, m) for n, m in rough_small.items()]
    margins = (
        thesis["full"]["psnr_reflective"] - thesis["diffuse"]["psnr_reflective"],
        thesis["full"]["psnr_reflective"] - thesis["stale"]["psnr_reflective"],
    )
    big_failed, big_loss = smoothing_change(rough)
    small_failed, small_loss = smoothing_change(rough_small)
    sweep_rows = [
        [
            str(2 * latency),
            f"{m['stale']['frame_age_ms']:.0f}",
            f"{m['stale']['apparent_age_ms']:.0f}",
            f"{m['diffuse']['apparent_age_ms']:.0f}",
            f"{m['full']['apparent_age_ms']:.0f}",
            f"{m['stale']['psnr_reflective']:.2f}",
            f"{m['full']['psnr_reflective']:.2f}",
        ]
        for latency, m in sweep.items()
    ]
    step_rows = [
        [
            name,
            f"{table[name]['mean_steps']:.2f}",
            f"{table[name]['failed_share']:.4f}",
            f"{table[name]['coverage']:.4f}",
            f"{table[name]['psnr_reflective']:.2f}",
            f"{table[name]['warp_ms']:.1f}",
        ]
        for table in (steps, fixed)
        for name in [f"full@{n}" for n in STEPS.split(",")]
    ]
    for row in step_rows[len(step_rows) // 2 :]:
        row[0] += " (no early exit)"
    charts = copy_charts(
        sweep_dir, {"accuracy_vs_latency": "accuracy_vs_latency.png",
                    "frame_age_vs_latency": "frame_age_vs_latency.png"}
    )  # fmt: skip
    charts += copy_charts(root / "rough", {"flicker": "flicker_rough.png"})
    charts += copy_charts(
        root / "steps_fixed", {"speed_accuracy": "speed_accuracy_steps.png",
                               "coverage_vs_steps": "coverage_vs_steps.png"}
    )  # fmt: skip
    body = (
        f"`rwarp harness` (real server + client over loopback, deterministic event simulation, "
        f"display {DISPLAY_HZ} Hz, {args.seconds:g} s orbit, {server_time}, FLIP off, pose "
        "prediction on: the harness's default), 50 ms each way unless said; frame "
        "age = age of the shown reference, apparent age = how old the shown image looks (the "
        "past display frame whose ground truth it matches best), both medians; flicker = mean "
        "frame-to-frame change of the per-pixel error; means over the frames after the "
        "start-up frame 0.\n\n"
        + markdown_table(RUN_HEADERS, rows)
        + f"\n\nTargets: full over diffuse / stale on reflective PSNR: +{margins[0]:.2f} / "
        f"+{margins[1]:.2f} dB. rough, aware + restoration vs no smoothing (failed share of "
        f"all reflective pixels; target ≤ -50 % at ≤ 0.5 dB): {args.width}x{args.height} "
        f"{big_failed:+.0%} at {big_loss:.2f} dB lost; 320x180 {small_failed:+.0%} at "
        f"{small_loss:.2f} dB lost.\n\n"
        "One warp of rough (5 % move + 3° turn), measured directly: failed share on the bumpy "
        "ball and on all reflective pixels, reflective PSNR, smoothing ms on the server.\n\n"
        + markdown_table(BALL_HEADERS, ball)
        + "\n\nLatency sweep (thesis, 320x180, `--latency-ms 10,50,150`): the reference ages "
        "with the round trip; the image the user sees (apparent age) stays current when "
        "warped.\n\n"
        + markdown_table(SWEEP_HEADERS, sweep_rows)
        + f"\n\nSearch steps (thesis, 640x360, `--methods full --steps {STEPS}`, with and "
        "without `--no-early-exit`):\n\n"
        + markdown_table(
            ["method", "mean steps", "failed", "coverage", "PSNR refl.", "warp ms"], step_rows
        )
        + "\n\n"
        + "\n".join(charts)
    )
    print(body)
    if not args.no_record:
        append_section(
            "Harness targets",
            "python bench/harness.py",
            machine_description(create_context()),
            body,
        )


if __name__ == "__main__":
    main()
