"""Coverage on fast turns: the plain guard band (0.2), a plain band 1.5 x its pixels (0.47), and
the adaptive guard band (``--guard-budget 2``, the default: margins per axis sized from the
prediction's recent misses, at the display's density, within 2 x the plain band's pixels),
each shown by ``full`` and by ``full+2ref`` (the previous reference fills what the newest
misses). Appends a table to BENCHMARKS.md and a chart to bench/charts/coverage.png.

Usage: python bench/coverage.py [--paths shake,turn,stopgo,orbit] [--seconds 1.5] [--keep DIR]

thesis 320x180, display 30 Hz, 50 ms each way, server time fixed at 60 ms per reference, FLIP
off: the setting of issue 13's targets. Means over display frames (frame 0 left out).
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

PATHS = ("shake", "turn", "stopgo", "orbit")
METHODS = ("full", "full+2ref")
# (label, harness options)
BANDS = (
    ("plain 0.2", ["--guard-band", "0.2", "--guard-budget", "0"]),
    ("plain 0.47", ["--guard-band", "0.47", "--guard-budget", "0"]),
    ("adaptive 2x", ["--guard-band", "0.2", "--guard-budget", "2"]),
)
CHARTS = Path(__file__).resolve().parent / "charts"


def run(out: Path, path: str, band: int, args: argparse.Namespace) -> dict:
    folder = out / f"{path}-{band}"
    command = [sys.executable, "-m", "rwarp", "harness", "--path", path]
    command += ["--methods", ",".join(METHODS), *BANDS[band][1], "--no-flip"]
    command += ["--seconds", str(args.seconds), "--display-hz", "30", "--render-ms", "60"]
    command += ["--latency-ms", "50", "--out", str(folder)]
    print(" ".join(command[1:]), file=sys.stderr)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads((folder / "summary.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--paths", default=",".join(PATHS), help="comma-separated")
    parser.add_argument("--keep", type=Path, help="keep the runs in DIR")
    args = parser.parse_args()
    rows: list[list[str]] = []
    chart: dict[str, list[tuple[str, float, float]]] = {}
    with tempfile.TemporaryDirectory() as temporary:
        out = args.keep or Path(temporary)
        for path in args.paths.split(","):
            for band, (label, _) in enumerate(BANDS):
                summary = run(out, path, band, args)
                pixels = summary["server"]["pixels_per_reference"]
                for method in METHODS:
                    values = summary["methods"][method]
                    rows.append(
                        [
                            path,
                            label,
                            method,
                            f"{pixels:,.0f}",
                            f"{values['coverage']:.4f}",
                            f"{values['psnr']:.2f}",
                            f"{values['psnr_reflective']:.2f}",
                            f"{values['warp_ms']:.1f}",
                        ]
                    )
                    chart.setdefault(path, []).append(
                        (f"{label}\n{method}", values["coverage"], values["psnr"])
                    )
    ctx = create_context()
    machine = machine_description(ctx)
    ctx.release()
    draw(chart)
    headers = ["path", "guard band", "method", "pixels/ref.", "coverage", "PSNR", "PSNR refl."]
    body = (
        f"`rwarp harness` on thesis 320x180, {args.seconds:g} s, display 30 Hz, 50 ms each way, "
        "`--render-ms 60`, FLIP off, pose prediction on (the default). Pixels per reference: "
        "the mean the server rendered (the plain 0.2 band renders 384x216 = 82,944). warp ms: "
        "the median wall time of the display frame's warp (both references for +2ref).\n\n"
        + markdown_table([*headers, "warp ms"], rows)
        + "\n\n![coverage.png](bench/charts/coverage.png)\n"
    )
    command = "python bench/coverage.py"
    command += "" if args.paths == ",".join(PATHS) else f" --paths {args.paths}"
    command += "" if args.seconds == 1.5 else f" --seconds {args.seconds:g}"
    append_section(
        "Coverage on fast turns: the adaptive band at full density", command, machine, body
    )


def draw(chart: dict[str, list[tuple[str, float, float]]]) -> None:
    """Coverage (top) and PSNR (bottom) of every configuration, one column per path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, len(chart), figsize=(3.4 * len(chart), 6.0), squeeze=False)
    labels = [
        label.replace("\n", " ").replace("full", "").replace("plain ", "").strip()
        for label, _, _ in next(iter(chart.values()))
    ]
    colors = [plt.get_cmap("tab10")(i) for i in range(len(labels))]
    for column, (path, points) in enumerate(chart.items()):
        for row, (index, name) in enumerate(((1, "coverage"), (2, "PSNR (dB)"))):
            ax = axes[row][column]
            values = [point[index] for point in points]
            ax.bar(range(len(values)), values, color=colors)
            low, high = min(values), max(values)
            pad = max(high - low, 0.002 if index == 1 else 0.2)
            ax.set_ylim(low - pad, high + 0.3 * pad)
            ax.set_xticks(range(len(values)), labels if row == 1 else [""] * len(values))
            ax.tick_params(axis="x", labelrotation=70, labelsize=7)
            ax.set_ylabel(name)
            if row == 0:
                ax.set_title(path)
    save_chart(figure, CHARTS / "coverage.png")


if __name__ == "__main__":
    main()
