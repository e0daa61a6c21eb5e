"""The rough scene's smoothing trade-off, charted: aware smoothing (with detail restoration)
over a grid of window radius (in degrees of view) and roughness trigger, each point one
reference of ``rough`` warped to bench/warp.py's moved camera (5 % sideways, 3 degrees).
Per point: failed searches among all reflective pixels against no smoothing, and the
reflective PSNR lost against no smoothing. Issue 13's aim: -50 % failed at <= 0.5 dB.

Usage: python bench/rough_tradeoff.py [--width 1280 --height 720]

Appends a table to BENCHMARKS.md and bench/charts/rough_tradeoff.png.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.warp import moved_camera
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.common.gl import create_context
from rwarp.harness.metrics import psnr

CHARTS = Path(__file__).resolve().parent / "charts"
RADII_DEG = (0.67, 1.33, 2.0, 2.67, 4.0)  # window half-width: radius 8 steps of radius/8 deg
TRIGGERS = (0.01, 0.02, 0.04)  # roughness_start; roughness_full is three times it
AIM_FAILED, AIM_LOSS_DB = -0.5, 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    args = parser.parse_args()
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer
    from rwarp.server.smoothing import AwareSettings, NormalSmoother

    ctx = create_context()
    machine = machine_description(ctx)
    tracer = Raytracer(builtin_scene("rough"), ctx)
    pipeline = WarpPipeline(ctx)
    display = tracer.scene.camera
    camera = moved_camera(display)
    width, height = args.width, args.height
    truth = tracer.render(camera, width, height)

    def measure(mode: str) -> tuple[float, float]:
        reference = tracer.render_packed(display, width, height, mode)
        pipeline.upload(reference)
        result = pipeline.warp(camera, width, height, WarpSettings(restore_detail=True))
        reflective = ~result.undefined & result.reflective & (truth.reflectivity > 0)
        return float(result.failed[result.reflective].mean()), psnr(
            result.color, truth.final, reflective
        )

    failed_off, psnr_off = measure("off")
    points = []
    default = AwareSettings()
    for trigger in TRIGGERS:
        for radius_deg in RADII_DEG:
            settings = replace(
                default,
                step_deg=radius_deg / default.radius,
                roughness_start=trigger,
                roughness_full=3.0 * trigger,
            )
            tracer.smoother = NormalSmoother(ctx, settings)
            failed, value = measure("aware")
            points.append((trigger, radius_deg, failed / failed_off - 1.0, psnr_off - value))
            print(f"trigger {trigger}, radius {radius_deg} deg: {points[-1][2:]}", file=sys.stderr)
    pipeline.release()
    tracer.release()
    ctx.release()
    draw(points, width, height)
    rows = [[f"{t:g}", f"{r:g}", f"{100 * f:+.0f} %", f"{loss:.2f}"] for t, r, f, loss in points]
    within = [p for p in points if p[3] <= AIM_LOSS_DB]
    reaching = [p for p in points if p[2] <= AIM_FAILED]
    best_within = min(within, key=lambda p: p[2]) if within else None
    cheapest = min(reaching, key=lambda p: p[3]) if reaching else None
    reading = [
        f"No smoothing: failed share {failed_off:.4f} of reflective pixels, reflective PSNR "
        f"{psnr_off:.2f} dB."
    ]
    if best_within:
        reading.append(
            f"Most failed searches cut at <= {AIM_LOSS_DB} dB: {100 * best_within[2]:+.0f} % "
            f"(trigger {best_within[0]:g}, radius {best_within[1]:g} deg, "
            f"{best_within[3]:.2f} dB)."
        )
    if cheapest:
        reading.append(
            f"Cheapest point reaching {100 * AIM_FAILED:+.0f} %: {cheapest[3]:.2f} dB lost "
            f"(trigger {cheapest[0]:g}, radius {cheapest[1]:g} deg)."
        )
    aim_met = any(p[2] <= AIM_FAILED and p[3] <= AIM_LOSS_DB for p in points)
    reading.append(f"Aim (-50 % at <= 0.5 dB) {'met' if aim_met else 'not met'} on this grid.")
    body = (
        f"rough at {width}x{height}, one reference warped to a 5 % move + 3 degree turn, aware "
        "smoothing with detail restoration; trigger = roughness_start (roughness_full = 3 x "
        "it), radius = the window's half-width in degrees of view (8 steps). Failed: relative "
        "to no smoothing; loss: reflective PSNR below no smoothing.\n\n"
        + markdown_table(["trigger", "radius deg", "failed", "dB lost"], rows)
        + "\n\n"
        + " ".join(reading)
        + "\n\n![rough_tradeoff.png](bench/charts/rough_tradeoff.png)\n"
    )
    command = "python bench/rough_tradeoff.py" + (
        "" if (width, height) == (1280, 720) else f" --width {width} --height {height}"
    )
    append_section("Rough smoothing trade-off", command, machine, body)


def draw(points: list[tuple[float, float, float, float]], width: int, height: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6.4, 4.0))
    for trigger in TRIGGERS:
        chosen = [p for p in points if p[0] == trigger]
        axes.plot(
            [p[3] for p in chosen],
            [100 * p[2] for p in chosen],
            marker="o",
            label=f"trigger {trigger:g}",
        )
        for _, radius, failed, loss in chosen:
            axes.annotate(f"{radius:g}°", (loss, 100 * failed), fontsize=7, xytext=(3, 3),
                          textcoords="offset points")  # fmt: skip
    axes.axhspan(-100, 100 * AIM_FAILED, xmin=0, xmax=1, alpha=0.0)
    axes.fill_between([-10, AIM_LOSS_DB], -100, 100 * AIM_FAILED, color="green", alpha=0.12,
                      label="aim")  # fmt: skip
    losses = [p[3] for p in points]
    axes.set_xlim(min(0.0, min(losses)) - 0.2, max(losses) + 0.3)
    axes.set_ylim(min(-60, min(100 * p[2] for p in points) - 5), 10)
    axes.set_xlabel("reflective PSNR lost against no smoothing (dB)")
    axes.set_ylabel("failed searches against no smoothing (%)")
    axes.set_title(f"rough {width}x{height}: aware smoothing + restoration")
    axes.legend(fontsize=8)
    save_chart(figure, CHARTS / "rough_tradeoff.png")


if __name__ == "__main__":
    main()
