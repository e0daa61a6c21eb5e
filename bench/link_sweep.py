"""The adaptive codec against every fixed one over link rates (`rwarp harness`, ground truth).

Usage: python bench/link_sweep.py [--rates 1,2,5,10,25,50,100,200 --seconds 1.5 --keep DIR
                                   --no-record]

The orbit of issue 19 (thesis, 320x180, 30 Hz, 25 ms each way, 20 ms per reference) through
the harness's simulated link capped at each rate, once per codec (``auto``, the default, and
the fixed ``lossless`` and ``lossy``): full's PSNR against ground truth, the frame age, the
references and what ``auto`` chose. The harness runs the server's own flow control and choice
on the simulated feedback (docs/harness.md). Targets: auto at or above the best fixed codec
at every rate (within 0.3 dB); at 5 Mbit/s within 2.5 dB of the unlimited link. A chart of
PSNR against rate goes to bench/charts/link_sweep.png.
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

CHART = Path(__file__).resolve().parent / "charts" / "link_sweep.png"
CODECS = ("auto", "lossless", "lossy")
RUN = [
    "--scene", "thesis", "--path", "orbit", "--width", "320", "--height", "180",
    "--display-hz", "30", "--latency-ms", "25", "--render-ms", "20", "--methods", "stale,full",
    "--no-report", "--no-flip",
]  # fmt: skip
MARGIN_DB = 0.3
THIN_RATE, THIN_LOSS_DB = 5.0, 2.5


def run(out: Path, seconds: float, codec: str, rate: float | None) -> dict[str, object]:
    command = [sys.executable, "-m", "rwarp", "harness", *RUN, "--seconds", str(seconds)]
    command += ["--codec", codec, "--out", str(out)]
    if rate is not None:
        command += ["--bandwidth-mbps", f"{rate:g}"]
    print("+", " ".join(command[2:]), file=sys.stderr, flush=True)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def numbers(summary: dict[str, object]) -> dict[str, object]:
    methods, server = summary["methods"], summary["server"]
    assert isinstance(methods, dict) and isinstance(server, dict)
    return {
        "psnr": methods["full"]["psnr"],
        "age": methods["full"]["frame_age_ms"],
        "references": server["references"],
        "kB": server["bytes_per_frame"] / 1e3,
        "steps": server["steps"],
    }


def chart(rates: list[float], table: dict[str, list[float]], unlimited: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 5))
    for codec, marker in zip(CODECS, ("o", "s", "^"), strict=True):
        axes.plot(rates, table[codec], marker=marker, label=codec)
    axes.axhline(unlimited, color="grey", linestyle=":", label="unlimited link (auto)")
    axes.set_xscale("log")
    axes.set_xlabel("link rate, Mbit/s (log)")
    axes.set_ylabel("full PSNR, dB (ground truth)")
    axes.set_title("thesis orbit 320x180, 25 ms each way: adaptive codec vs fixed")
    axes.legend()
    axes.grid(True, which="both", alpha=0.3)
    save_chart(figure, CHART)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="1,2,5,10,25,50,100,200")
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--keep", type=Path, help="keep the run dirs here")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    rates = [float(rate) for rate in args.rates.split(",")]
    with tempfile.TemporaryDirectory() as scratch:
        root = args.keep or Path(scratch)
        unlimited = numbers(run(root / "unlimited", args.seconds, "auto", None))
        found = {
            (codec, rate): numbers(run(root / f"{codec}-{rate:g}", args.seconds, codec, rate))
            for rate in rates
            for codec in CODECS
        }
    rows, psnrs = [], {codec: [] for codec in CODECS}
    for rate in rates:
        auto = found[("auto", rate)]
        best_fixed = max(float(found[(c, rate)]["psnr"]) for c in CODECS[1:])  # type: ignore[arg-type]
        margin = float(auto["psnr"]) - best_fixed  # type: ignore[arg-type]
        met = margin >= -MARGIN_DB
        if rate == THIN_RATE:
            met = met and float(unlimited["psnr"]) - float(auto["psnr"]) <= THIN_LOSS_DB  # type: ignore[arg-type]
        for codec in CODECS:
            psnrs[codec].append(float(found[(codec, rate)]["psnr"]))  # type: ignore[arg-type]
        cells = [f"{rate:g}"]
        for codec in CODECS:
            n = found[(codec, rate)]
            cells += [f"{n['psnr']:.2f}", f"{n['age']:.0f}", f"{n['references']}"]
        steps = auto["steps"]
        assert isinstance(steps, dict)
        chosen = ", ".join(f"{step} x{count}" for step, count in steps.items())
        rows.append([*cells, f"{margin:+.2f}", chosen, "met" if met else "MISSED"])
        print(" | ".join(rows[-1]), flush=True)
    chart(rates, psnrs, float(unlimited["psnr"]))  # type: ignore[arg-type]
    headers = ["Mbit/s"]
    for codec in CODECS:
        headers += [f"{codec} PSNR", f"{codec} age ms", f"{codec} refs"]
    headers += ["auto - best fixed", "auto chose", "target"]
    body = (
        f"`rwarp harness` {' '.join(RUN)} --seconds {args.seconds:g}, the link capped at each "
        f"rate (`--bandwidth-mbps`); unlimited link, auto: full {unlimited['psnr']:.2f} dB, "
        f"age {unlimited['age']:.0f} ms. Targets: auto within {MARGIN_DB} dB of the best fixed "
        f"codec at every rate; at {THIN_RATE:g} Mbit/s within {THIN_LOSS_DB} dB of the "
        "unlimited link.\n\n"
        + markdown_table(headers, rows)
        + "\n\n![link_sweep.png](bench/charts/link_sweep.png)\n"
    )
    if not args.no_record:
        command = "python bench/link_sweep.py"
        append_section(
            "Adaptive codec over link rates", command, machine_description(create_context()), body
        )


if __name__ == "__main__":
    main()
