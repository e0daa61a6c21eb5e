"""The README's figure, made from a harness run: ``python -m rwarp.harness.demo_figure RUN_DIR``.

``make demo`` ends with it on its 100 ms run, so the figure and its numbers always come from
the command the README shows. One kept display frame side by side, the ground truth first,
then each method, each panel labelled with the method's mean PSNR over the run (from
``summary.json``), scaled up for reading. Writes ``figure.png`` and ``figure.json`` (the
numbers, the frame, the run's settings) into the run dir; ``--copy-to DIR`` also writes them
as ``DIR/demo_100ms.png`` and ``.json``, which is how the README's copy is refreshed.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from PIL import Image, ImageDraw, ImageFont

from rwarp.common.json_files import write_json

SCALE = 2  # the demo's frames are small
LABEL_PX = 18
LABEL_ROWS = 26
GAP = 6
NAMES = {
    "truth": "ground truth",
    "stale": "stale, no prediction",
    "stale+predict": "stale, predicted",
    "diffuse+predict": "diffuse",
    "full+predict": "full (reflective warp)",
}


def figure_numbers(run_dir: Path, frame: int | None = None) -> dict[str, Any]:
    """What the figure shows: the frame (default: the last kept one), the methods in the run's
    order and their mean PSNR, the run's network and size."""
    summary = json.loads((run_dir / "summary.json").read_text())
    kept = sorted(summary["settings"]["keep_frames"])
    if not kept:
        raise ValueError(f"{run_dir}: the run kept no frames (--keep-frames)")
    shown = kept[-1] if frame is None else frame
    if shown not in kept:
        raise ValueError(f"{run_dir}: frame {shown} was not kept (kept: {kept})")
    methods = list(summary["methods"])
    return {
        "frame": shown,
        "methods": methods,
        "psnr_db": {name: round(summary["methods"][name]["psnr"], 2) for name in methods},
        "latency_ms": summary["network"]["latency_ms"],
        "size": [summary["settings"]["width"], summary["settings"]["height"]],
        "scene": summary["scene"],
        "path": summary["path"],
    }


def compose(run_dir: Path, numbers: dict[str, Any]) -> Image.Image:
    """The panels side by side, each with its label above it."""
    font = ImageFont.load_default(size=LABEL_PX)
    panels: list[tuple[str, Image.Image]] = []
    for name in ["truth", *numbers["methods"]]:
        path = run_dir / "images" / f"frame_{numbers['frame']:05d}_{name}.png"
        with Image.open(path) as opened:
            big = opened.convert("RGB").resize(
                (opened.width * SCALE, opened.height * SCALE), Image.Resampling.NEAREST
            )
        label = NAMES.get(name, name)
        if name != "truth":
            label += f"  {numbers['psnr_db'][name]:.2f} dB"
        panels.append((label, big))
    width = sum(image.width for _, image in panels) + GAP * (len(panels) - 1)
    height = LABEL_ROWS + max(image.height for _, image in panels)
    out = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(out)
    x = 0
    for label, image in panels:
        draw.text((x + 4, 3), label, fill="black", font=font)
        out.paste(image, (x, LABEL_ROWS))
        x += image.width + GAP
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m rwarp.harness.demo_figure", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("run_dir", type=Path, help="a harness run dir with kept frames")
    parser.add_argument("--frame", type=int, help="a kept display frame (default: the last)")
    parser.add_argument("--copy-to", type=Path, help="also write DIR/demo_100ms.png and .json")
    args = parser.parse_args(argv)
    try:
        numbers = figure_numbers(args.run_dir, args.frame)
        image = compose(args.run_dir, numbers)
    except (OSError, ValueError, KeyError) as error:
        parser.exit(2, f"demo_figure: error: {error}\n")
    image.save(args.run_dir / "figure.png")
    write_json(args.run_dir / "figure.json", numbers)
    if args.copy_to is not None:
        shutil.copy(args.run_dir / "figure.png", args.copy_to / "demo_100ms.png")
        shutil.copy(args.run_dir / "figure.json", args.copy_to / "demo_100ms.json")
    shown = ", ".join(f"{name} {db:.2f} dB" for name, db in numbers["psnr_db"].items())
    print(f"demo_figure: {args.run_dir / 'figure.png'} (frame {numbers['frame']}: {shown})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
