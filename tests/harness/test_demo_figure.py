"""The README's figure: drawn by the demo from its own run, and the README says what it shows.

The figure and ``docs/images/demo_100ms.json`` are written together by ``make demo
DEMO_FIGURE_TO=docs/images``; these tests hold the README's caption to that file's numbers,
the file to the Makefile's demo command, and the drawing to a real (small) harness run.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import moderngl
import numpy as np
from PIL import Image

from rwarp.cli import main
from rwarp.harness.demo_figure import LABEL_ROWS, SCALE
from rwarp.harness.demo_figure import main as figure_main

REPO = Path(__file__).resolve().parents[2]
NUMBERS = json.loads((REPO / "docs" / "images" / "demo_100ms.json").read_text())


def demo_command() -> str:
    makefile = (REPO / "Makefile").read_text()
    recipe = makefile.split("\ndemo: setup\n", 1)[1].split("\n\n", 1)[0]
    return recipe.replace("\\\n", " ")


def test_the_readme_caption_gives_the_figure_s_numbers() -> None:
    readme = (REPO / "README.md").read_text()
    caption = readme.split("docs/images/demo_100ms.png)", 1)[1].split("## Quick start")[0]
    quoted = [float(value) for value in re.findall(r"(\d+\.\d\d) dB", caption)]
    assert quoted == list(NUMBERS["psnr_db"].values())
    assert f"{NUMBERS['latency_ms']:g} ms one way" in caption
    assert "{}\u00d7{}".format(*NUMBERS["size"]) in caption  # the caption writes a times sign


def test_the_figure_s_run_is_the_demo_s() -> None:
    command = demo_command()
    methods = re.search(r"--methods (\S+)", command)
    assert methods is not None and methods.group(1).split(",") == NUMBERS["methods"]
    assert "--no-predict" in command  # so that stale without prediction is the baseline
    assert "--width {} --height {}".format(*NUMBERS["size"]) in " ".join(command.split())
    assert f"{NUMBERS['latency_ms']:g}" in re.search(r"--latency-ms (\S+)", command).group(1)
    assert f"--scene {NUMBERS['scene']}" in command and f"--path {NUMBERS['path']}" in command
    assert "demo_figure out/demo/latency_100ms" in command
    with Image.open(REPO / "docs" / "images" / "demo_100ms.png") as image:
        width, height = NUMBERS["size"]
        assert image.height == LABEL_ROWS + SCALE * height
        assert image.width >= (1 + len(NUMBERS["methods"])) * SCALE * width


def test_the_figure_shows_the_kept_frames_scaled_beside_each_other(
    gl_context: moderngl.Context, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    args = ["harness", "--seconds", "0.2", "--width", "64", "--height", "36", "--no-flip"]
    args += ["--methods", "stale,full", "--keep-frames", "3,9", "--no-report", "--out", str(run)]
    try:
        assert main(args) == 0
    finally:  # the command made (and released) its own context current: restore the tests'
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    assert figure_main([str(run)]) == 0
    numbers = json.loads((run / "figure.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    assert numbers["frame"] == 9 and numbers["methods"] == ["stale", "full"]
    assert numbers["psnr_db"]["full"] == round(summary["methods"]["full"]["psnr"], 2)
    with Image.open(run / "figure.png") as opened:
        figure = np.asarray(opened.convert("RGB"))
    with Image.open(run / "images" / "frame_00009_full.png") as opened:
        full = np.asarray(opened.convert("RGB"))
    panel = full.shape[1] * SCALE
    third = figure[LABEL_ROWS:, 2 * (panel + 6) : 2 * (panel + 6) + panel]  # truth, stale, full
    np.testing.assert_array_equal(third[::SCALE, ::SCALE], full)
