"""The search's early exit against running every search to convergence (issue 22, item 1),
on the harness, each scene's two runs one after the other on the same machine.

Usage: python bench/early_exit.py [--scenes thesis,rough,...] [--no-record]

Each scene: `rwarp harness --path orbit --seconds 1.0 --width 640 --height 360
--display-hz 30 --latency-ms 50 --render-ms 60 --methods full --no-predict`, with and without
`--no-early-exit`. Without early exit a search still ends when Gauss-Newton's trust region
has shrunk below 0.01 pixels (it has converged) or its step budget is spent. Reported: the
reflective PSNR, the whole-image PSNR, the median warp time and the mean steps. Target:
the default within 0.3 dB of `--no-early-exit` on reflective pixels at <= 1.15x its time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table
from rwarp.common.gl import create_context

ROOT = Path(__file__).resolve().parents[1]
COMMON = [
    "--path", "orbit", "--seconds", "1.0", "--width", "640", "--height", "360",
    "--display-hz", "30", "--latency-ms", "50", "--render-ms", "60", "--methods", "full",
    "--no-predict", "--no-report", "--no-flip",
]  # fmt: skip
SCENES = {
    "thesis": "thesis",
    "rough": "rough",
    "bunny on mirrors": str(ROOT / "bench" / "scenes" / "bunny.json"),
    "armadillo on mirrors": str(ROOT / "bench" / "scenes" / "armadillo.json"),
}


def run(scene: str, extra: list[str]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "rwarp", "harness", "--scene", scene, *COMMON, *extra]
        subprocess.run([*command, "--out", out], check=True, stdout=subprocess.DEVNULL)
        full = json.loads((Path(out) / "summary.json").read_text())["methods"]["full"]
    return {k: float(full[k]) for k in ("psnr", "psnr_reflective", "warp_ms", "mean_steps")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    rows = []
    for name in args.scenes.split(","):
        scene = SCENES[name]
        if scene.endswith(".json") and not Path(scene).exists():
            print(f"{name}: skipped ({scene} is not there)", file=sys.stderr)
            continue
        found = {
            "early exit": run(scene, ["--early-exit"]),
            "to convergence (default)": run(scene, ["--no-early-exit"]),
        }
        for label, values in found.items():
            rows.append([
                name, label, f"{values['psnr_reflective']:.2f}", f"{values['psnr']:.2f}",
                f"{values['warp_ms']:.1f}", f"{values['mean_steps']:.2f}",
            ])  # fmt: skip
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    body = (
        f"`rwarp harness --scene S {' '.join(COMMON)} --early-exit|--no-early-exit`; full's "
        "means (warp: median ms).\n\n"
        + markdown_table(
            ["scene", "search", "reflective PSNR", "PSNR", "warp ms", "mean steps"], rows
        )
    )
    print(body)
    if not args.no_record:
        append_section(
            "The search's early exit",
            "python bench/early_exit.py",
            machine_description(create_context()),
            body,
        )


if __name__ == "__main__":
    main()
