"""Pose prediction on and off (``rwarp harness --predict``), on the paths it must help
(orbit, strafe), must not hurt (shake: an oscillation faster than the frame age) and may
overshoot (stopgo: stops it cannot see coming). Appends a table to BENCHMARKS.md and a chart
to bench/charts/prediction.png (prediction_SCENE.png for another scene).

Usage: python bench/prediction.py [--scene thesis|rough|FILE.json] [--paths orbit,stopgo@0.517]
                                  [--eye X,Y,Z --target X,Y,Z]
                                  [--width 320 --height 180 --seconds 1.5 --keep DIR]

thesis, display 30 Hz, 50 ms each way, server time fixed at 60 ms per reference, FLIP off:
the setting of issue 13's targets. Per path and method: means over display frames (frame 0,
the start-up frame, left out), and the worst per-frame PSNR loss of prediction against the
same frame without it (the stop-and-go target: at most 1 dB) and how many frames lose more.
``stopgo@S`` paths move S s of every second instead of 0.5 s (stops between rendered cameras).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from rwarp.client.camera_path import Keyframe, RecordedPath, save_path
from rwarp.common.cli import parse_vec3
from rwarp.common.gl import create_context
from rwarp.harness.paths import StopGoPath
from rwarp.harness.settings import HarnessSettings
from rwarp.server.builtin_scenes import load_scene

PATHS = ("orbit", "strafe", "shake", "stopgo")
METHODS = "stale,diffuse,full"
CHARTS = Path(__file__).resolve().parent / "charts"


def path_option(out: Path, path: str, args: argparse.Namespace) -> str:
    """The ``--path`` for ``path``. ``stopgo@S`` is the stopgo path moving S s of every
    second, so that its stops fall between the cameras the server renders (stopgo's own stop
    at 0.5 s is a rendered camera), written as a path file at 600 keyframes per second."""
    if not path.startswith("stopgo@"):
        return path
    eye, target = (parse_vec3(v) if v else None for v in (args.eye, args.target))
    scene_camera = load_scene(args.scene).camera
    settings = HarnessSettings(methods=(), eye=eye, target=target)
    start = settings.at_scene_camera(scene_camera).start_camera()
    moving = float(path.removeprefix("stopgo@"))
    stopgo = StopGoPath(start, moving_s=moving, still_s=1.0 - moving)
    times = [k / 600 for k in range(math.ceil(600 * args.seconds) + 1)]
    file = out / f"{path}.json"
    save_path(file, RecordedPath(tuple(Keyframe(t, stopgo.at(t)) for t in times)))
    return str(file)


def run(out: Path, path: str, predict: bool, args: argparse.Namespace) -> Path:
    folder = out / f"{path}{'-predict' if predict else ''}"
    command = [sys.executable, "-m", "rwarp", "harness", "--path", path_option(out, path, args)]
    command += ["--methods", METHODS]
    command += ["--scene", args.scene] + (["--eye", args.eye] if args.eye else [])
    command += ["--target", args.target] if args.target else []
    command += ["--width", str(args.width), "--height", str(args.height), "--no-flip"]
    command += ["--seconds", str(args.seconds), "--display-hz", "30", "--render-ms", "60"]
    command += [
        "--latency-ms",
        "50",
        "--out",
        str(folder),
        "--predict" if predict else "--no-predict",
    ]
    print(" ".join(command[1:]), file=sys.stderr)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return folder


def frame_psnr(folder: Path, method: str) -> dict[int, float]:
    with (folder / "frames.csv").open(newline="") as file:
        rows = [row for row in csv.DictReader(file) if row["method"] == method]
    return {int(row["frame"]): float(row["psnr"]) for row in rows if int(row["frame"]) > 0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--keep", type=Path, help="keep the runs in DIR")
    parser.add_argument("--scene", default="thesis", help="a built-in scene or a .json file")
    parser.add_argument("--paths", default=",".join(PATHS), help="comma-separated")
    parser.add_argument("--eye", help="start camera x,y,z (default: the scene's)")
    parser.add_argument("--target", help="start target x,y,z")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as temporary:
        out = args.keep or Path(temporary)
        rows, chart = [], {}
        for path in args.paths.split(","):
            off, on = run(out, path, False, args), run(out, path, True, args)
            summaries = [json.loads((f / "summary.json").read_text())["methods"] for f in (off, on)]
            for method in METHODS.split(","):
                before, after = (summary[method] for summary in summaries)
                changes = [
                    b - a
                    for a, b in zip(
                        frame_psnr(off, method).values(),
                        frame_psnr(on, method).values(),
                        strict=True,
                    )
                ]
                worse = sum(change < -1.0 for change in changes)
                rows.append(
                    [
                        path,
                        method,
                        *(
                            f"{before[key]:.2f} / {after[key]:.2f}"
                            for key in ("psnr", "psnr_reflective")
                        ),
                        f"{before['coverage']:.4f} / {after['coverage']:.4f}",
                        f"{min(changes):+.1f}",
                        f"{worse} of {len(changes)}",
                    ]
                )
                if method == "full":
                    chart[path] = (before["psnr_reflective"], after["psnr_reflective"])
    ctx = create_context()
    machine = machine_description(ctx)
    ctx.release()
    stem = Path(args.scene).stem
    chart_name = "prediction" + ("" if args.scene == "thesis" else f"_{stem}")
    if args.paths != ",".join(PATHS):  # a chart of its own, beside the default one
        chart_name += "_" + "_".join(p.replace("@", "").replace(".", "") for p in chart)
    chart_name += ".png"
    draw(chart, stem, chart_name)
    body = (
        f"`rwarp harness` on {args.scene} {args.width}x{args.height}, {args.seconds:g} s, display "
        "30 Hz, 50 ms each way, `--render-ms 60`, FLIP off; each cell is without / with "
        "`--predict` (the server renders for the pose predicted at display time, the lead "
        "being the median age of the frames shown so far). Last column: the largest per-frame "
        "PSNR loss of prediction against the same display frame without it, and how many "
        "frames lose more than 1 dB.\n\n"
        + markdown_table(
            ["path", "method", "PSNR", "PSNR refl.", "coverage", "worst frame dB", "> 1 dB worse"],
            rows,
        )
        + f"\n\n![{chart_name}](bench/charts/{chart_name})\n"
    )
    command = "python bench/prediction.py" + (
        ""
        if (args.width, args.height) == (320, 180)
        else f" --width {args.width} --height {args.height}"
    )
    command += "" if args.scene == "thesis" else f" --scene {args.scene}"
    command += "" if args.paths == ",".join(PATHS) else f" --paths {args.paths}"
    command += f" --eye {args.eye}" if args.eye else ""
    command += f" --target {args.target}" if args.target else ""
    title = "Pose prediction" + ("" if args.scene == "thesis" else f" ({stem})")
    append_section(title, command, machine, body)


def draw(chart: dict[str, tuple[float, float]], scene: str, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.2))
    names = list(chart)
    for offset, (label, index) in enumerate((("without", 0), ("with --predict", 1))):
        x = [i + 0.2 * (2 * offset - 1) for i in range(len(names))]
        values = [chart[name][index] for name in names]
        axes.bar(x, values, width=0.4, label=label)
    low = min(min(pair) for pair in chart.values())
    axes.set_ylim(math.floor(low) - 2, None)
    axes.set_xticks(range(len(names)), names)
    axes.set_ylabel("full: reflective PSNR (dB)")
    axes.set_title(f"Pose prediction, {scene}, 100 ms round trip")
    axes.legend()
    save_chart(figure, CHARTS / name)


if __name__ == "__main__":
    main()
