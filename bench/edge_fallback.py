"""The edge fallback (``WarpSettings.edge_fallback``, on by default) against the search without
it, in the harness, on the settings of ``bench/false_matches.py``: the orbit at two sizes, the
strafe, ``rough``, the grazing mirror and the environment strafe. Both ways alternate in one
run. Appends a table to BENCHMARKS.md and a chart to bench/charts/edge_fallback.png.

Usage: python bench/edge_fallback.py [--seconds 1.5] [--keep DIR]

Every run: method ``full`` (20 steps, searches run to convergence: the defaults), display
30 Hz, 50 ms each way, ``--render-ms 60``, FLIP off, pose prediction on (the default).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.false_matches import SETTINGS, run_setting
from rwarp.common.gl import create_context

CHART = Path(__file__).resolve().parent / "charts" / "edge_fallback.png"
WAYS = (("without", "--no-edge-fallback"), ("with", "--edge-fallback"))


def run(out: Path, index: int, flag: str, seconds: float) -> dict:
    options = ["--methods", "full", flag]
    return run_setting(out / f"run{index}{flag}", index, seconds, options)["full"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--keep", type=Path, help="keep the runs in DIR")
    args = parser.parse_args()
    rows, chart = [], {}
    with tempfile.TemporaryDirectory() as temporary:
        out = args.keep or Path(temporary)
        for index, (label, _) in enumerate(SETTINGS):
            found = {way: run(out, index, flag, args.seconds) for way, flag in WAYS}
            before, after = found["without"], found["with"]
            gain = after["psnr_reflective"] - before["psnr_reflective"]
            chart[label] = gain
            rows.append(
                [
                    label,
                    f"{before['psnr_reflective']:.2f}",
                    f"{after['psnr_reflective']:.2f}",
                    f"{gain:+.2f}",
                    f"{before['psnr']:.2f} / {after['psnr']:.2f}",
                    f"{before['failed_share']:.4f} / {after['failed_share']:.4f}",
                ]
            )
    ctx = create_context()
    machine = machine_description(ctx)
    ctx.release()
    draw(chart)
    gains = list(chart.values())
    headers = ["setting", "refl. without", "refl. with", "gain", "PSNR", "failed share"]
    body = (
        f"`rwarp harness --methods full`, {args.seconds:g} s, display 30 Hz, 50 ms each way, "
        "`--render-ms 60`, FLIP off, 20 steps run to convergence, pose prediction on, with "
        "`--no-edge-fallback` and `--edge-fallback` (the default): reflective PSNR (dB), "
        "PSNR and failed share without / with.\n\n"
        + markdown_table(headers, rows)
        + f"\n\nMean gain {sum(gains) / len(gains):+.2f} dB, worst {min(gains):+.2f} dB."
        + "\n\n![edge_fallback.png](bench/charts/edge_fallback.png)\n"
    )
    command = "python bench/edge_fallback.py" + (
        "" if args.seconds == 1.5 else f" --seconds {args.seconds:g}"
    )
    append_section("The edge fallback as the default", command, machine, body)


def draw(chart: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 3.4))
    labels = list(chart)
    values = [chart[label] for label in labels]
    axes.bar(
        range(len(labels)), values, color=["tab:green" if v >= 0 else "tab:red" for v in values]
    )
    axes.axhline(0.0, color="black", linewidth=0.8)
    axes.axhline(-0.2, color="grey", linewidth=0.8, linestyle="--", label="-0.2 dB (the bound)")
    axes.set_xticks(range(len(labels)), [label.replace(" ", "\n", 1) for label in labels])
    axes.tick_params(axis="x", labelsize=7)
    axes.set_ylabel("reflective PSNR gain (dB)")
    axes.set_title("The edge fallback: with minus without")
    axes.legend(fontsize=7)
    save_chart(figure, CHART)


if __name__ == "__main__":
    main()
