"""The harness targets of issue 5, measured with the real server and client (`rwarp harness`).

Usage: python bench/harness.py [--width 1280 --height 720 --seconds 1.0 --no-record]

1. thesis, orbit, 50 ms each way (100 ms round trip): reflective-pixel PSNR of stale,
   diffuse and full (full must beat both by clear margins).
2. rough, the same network: failed searches and reflective PSNR of full without smoothing,
   with aware smoothing, and with aware smoothing + detail restoration (target: failed
   searches down >= 50 %, PSNR loss <= 0.5 dB).
3. thesis at 320x180 over one-way latencies 10/50/150 ms: the age of the shown reference
   grows with the round trip, while the warped image is always made for the current camera
   (one display frame old); its cost shows as PSNR instead.
Each run writes its own report (``--keep DIR`` keeps them). FLIP is skipped for time.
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
from common.gl import create_context

DISPLAY_HZ = 30


def harness(out: Path, *args: str) -> dict[str, object]:
    command = [sys.executable, "-m", "common.cli", "harness", "--no-flip", "--out", str(out)]
    command += ["--display-hz", str(DISPLAY_HZ), *args]
    print("+", " ".join(command[2:]), file=sys.stderr, flush=True)
    subprocess.run(command, check=True)
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def methods(summary: dict[str, object]) -> dict[str, dict[str, float]]:
    table = summary["methods"]
    assert isinstance(table, dict)
    return table


def method_row(scene: str, name: str, m: dict[str, float]) -> list[str]:
    return [
        scene,
        name,
        f"{m['psnr_reflective']:.2f}",
        f"{m['psnr']:.2f}",
        f"{m['ssim']:.3f}",
        f"{m['failed_share']:.4f}",
        f"{m['frame_age_ms']:.0f}",
        f"{m['warp_ms']:.1f}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--keep", type=Path, help="keep the run folders here")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="rwarp-bench-harness-"))
    size = ["--width", str(args.width), "--height", str(args.height)]
    network = ["--latency-ms", "50"]
    seconds = ["--seconds", str(args.seconds)]

    thesis = methods(
        harness(
            root / "thesis",
            "--scene",
            "thesis",
            "--path",
            "orbit",
            *size,
            *network,
            *seconds,
            "--methods",
            "stale,diffuse,full",
        )
    )
    rough = methods(
        harness(
            root / "rough",
            "--scene",
            "rough",
            "--path",
            "orbit",
            *size,
            *network,
            *seconds,
            "--methods",
            "full,full+aware,full+aware+restore",
        )
    )
    sweep = {
        latency: methods(
            harness(
                root / f"latency_{latency}",
                "--scene",
                "thesis",
                "--path",
                "orbit",
                "--width",
                "320",
                "--height",
                "180",
                "--latency-ms",
                str(latency),
                *seconds,
                "--methods",
                "stale,full",
            )
        )
        for latency in (10, 50, 150)
    }

    rows = [
        method_row(scene, name, m)
        for scene, table in (("thesis", thesis), ("rough", rough))
        for name, m in table.items()
    ]
    full, restored = rough["full"], rough["full+aware+restore"]
    failed_change = restored["failed_share"] / max(full["failed_share"], 1e-9) - 1.0
    psnr_loss = full["psnr_reflective"] - restored["psnr_reflective"]
    margins = (
        thesis["full"]["psnr_reflective"] - thesis["diffuse"]["psnr_reflective"],
        thesis["full"]["psnr_reflective"] - thesis["stale"]["psnr_reflective"],
    )
    sweep_rows = [
        [
            str(2 * latency),
            f"{m['stale']['frame_age_ms']:.0f}",
            f"{1000 / DISPLAY_HZ:.0f}",
            f"{m['stale']['psnr_reflective']:.2f}",
            f"{m['full']['psnr_reflective']:.2f}",
        ]
        for latency, m in sweep.items()
    ]
    body = (
        f"`rwarp harness` (real server + client over loopback, deterministic event simulation, "
        f"display {DISPLAY_HZ} Hz, {args.seconds:g} s orbit, FLIP off), {args.width}x"
        f"{args.height}, 50 ms each way; frame age = age of the shown reference.\n\n"
        + markdown_table(
            ["scene", "method", "PSNR refl.", "PSNR", "SSIM", "failed", "frame age ms", "warp ms"],
            rows,
        )
        + f"\n\nTargets: full over diffuse / stale on reflective PSNR: +{margins[0]:.2f} / "
        f"+{margins[1]:.2f} dB; rough, aware + restoration vs no smoothing: failed searches "
        f"{failed_change:+.0%} (target ≤ -50 %), reflective PSNR loss {psnr_loss:.2f} dB "
        "(target ≤ 0.5 dB).\n\nFrame age vs round trip (thesis, 320x180): the shown reference "
        "ages with the round trip; the warped image is made for the current camera, one "
        "display frame old.\n\n"
        + markdown_table(
            [
                "round trip ms",
                "reference age ms",
                "warped image age ms",
                "stale PSNR refl.",
                "full PSNR refl.",
            ],
            sweep_rows,
        )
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
