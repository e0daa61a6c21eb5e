"""The false-match guards (harness methods ``+bounded``: the search bounded to 1.25 % of the
reference's width from its start, and a match in a reflected edge cell giving way to the best
one outside edges) against the unguarded search, on the settings where more search steps lose
reflective PSNR and on those where reflections move fast. Appends a table to BENCHMARKS.md and
a chart to bench/charts/false_matches.png.

Usage: python bench/false_matches.py [--seconds 1.5] [--keep DIR]

Every run: display 30 Hz, 50 ms each way, ``--render-ms 60``, FLIP off, ``--no-early-exit``,
``--no-edge-fallback`` (the edge fallback is on by default since; ``bench/edge_fallback.py``)
(every search spends its budget, as in issue 13's step comparison), pose prediction on (the
harness's default), methods ``full@2``,
``full@20`` and their ``+bounded`` forms in one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from rwarp.common.gl import create_context

METHODS = ("full@2", "full@20", "full+bounded@2", "full+bounded@20")
# (label, harness options)
SETTINGS = (
    ("thesis 640x360 orbit", ["--width", "640", "--height", "360"]),
    ("thesis 320x180 orbit", []),
    ("thesis 320x180 strafe", ["--path", "strafe"]),
    ("rough 320x180 orbit", ["--scene", "rough"]),
    ("grazing mirror 320x180", ["--eye", "0,0.35,4.5", "--target", "0,0.3,-4"]),
    (
        "environment 320x180 strafe",
        ["--path", "strafe", "--eye", "0,2,1.5", "--target", "0,1.2,-5"],
    ),
)
CHART = Path(__file__).resolve().parent / "charts" / "false_matches.png"


def run_setting(folder: Path, index: int, seconds: float, options: list[str]) -> dict:
    """The harness's per-method summary of SETTINGS[index] with ``options`` (methods, search
    flags), at this module's network and display (bench/edge_fallback.py runs it too)."""
    command = [sys.executable, "-m", "rwarp", "harness", *options, "--no-flip"]
    command += ["--seconds", str(seconds), "--display-hz", "30", "--render-ms", "60"]
    command += ["--latency-ms", "50", *SETTINGS[index][1], "--out", str(folder)]
    print(" ".join(command[1:]), file=sys.stderr)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads((folder / "summary.json").read_text())["methods"]


def run(out: Path, index: int, seconds: float) -> dict:
    # --no-edge-fallback: full@N unguarded; +bounded turns both guards on
    options = ["--methods", ",".join(METHODS), "--no-early-exit", "--no-edge-fallback"]
    return run_setting(out / f"run{index}", index, seconds, options)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--keep", type=Path, help="keep the runs in DIR")
    args = parser.parse_args()
    rows, chart = [], {}
    with tempfile.TemporaryDirectory() as temporary:
        out = args.keep or Path(temporary)
        for index, (label, _) in enumerate(SETTINGS):
            summary = run(out, index, args.seconds)
            values = [summary[method]["psnr_reflective"] for method in METHODS]
            failed = [summary[method]["failed_share"] for method in METHODS]
            chart[label] = values
            rows.append([label, *(f"{v:.2f}" for v in values), *(f"{f:.3f}" for f in failed[1::2])])
    ctx = create_context()
    machine = machine_description(ctx)
    ctx.release()
    draw(chart)
    headers = ["setting", *(f"{m} refl." for m in METHODS), "failed @20", "bounded failed @20"]
    body = (
        f"`rwarp harness`, {args.seconds:g} s, display 30 Hz, 50 ms each way, `--render-ms 60`, "
        "FLIP off, `--no-early-exit`, `--no-edge-fallback` (full@N unguarded), pose prediction on "
        "(the default): reflective PSNR (dB) "
        "of the 2- and 20-step searches without and with the false-match guards (`+bounded`), "
        "and the failed share at 20 steps.\n\n"
        + markdown_table(headers, rows)
        + "\n\n![false_matches.png](bench/charts/false_matches.png)\n"
    )
    command = "python bench/false_matches.py" + (
        "" if args.seconds == 1.5 else f" --seconds {args.seconds:g}"
    )
    append_section("False matches past reflected edges", command, machine, body)


def draw(chart: dict[str, list[float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(9, 3.8))
    labels = list(chart)
    width = 0.2
    for offset, method in enumerate(METHODS):
        x = [i + (offset - 1.5) * width for i in range(len(labels))]
        axes.bar(x, [chart[label][offset] for label in labels], width, label=method)
    low = min(min(values) for values in chart.values())
    axes.set_ylim(low - 1.0, None)
    axes.set_xticks(range(len(labels)), [label.replace(" ", "\n", 1) for label in labels])
    axes.tick_params(axis="x", labelsize=7)
    axes.set_ylabel("reflective PSNR (dB)")
    axes.set_title("Search steps with and without the false-match guards")
    axes.legend(fontsize=7, ncol=4)
    save_chart(figure, CHART)


if __name__ == "__main__":
    main()
