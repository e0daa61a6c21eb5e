"""Whether two checkouts behave the same: the harness's numbers of each, side by side.

    python bench/same_numbers.py OLD_CHECKOUT [NEW_CHECKOUT] [--seconds 1]

For restructurings, which must change no behaviour: each checkout's own ``rwarp`` (its
``.venv/bin/rwarp``; ``make setup`` there first) runs the same harness cases (the thesis
orbit and shake, the rough scene with every smoothing, a lossy stream) with a fixed render
time, so that the simulation, not the machine's speed, decides when each reference arrives.
Every score is printed to 4 significant digits for both; the script exits 1 if any differs.
Timings (``warp_ms``) are left out: they are the machine's, not the code's. Before the
harness cases, the packed frames the raytracer writes for both built-in scenes (each codec,
with and without aware smoothing) are compared bit for bit, by a hash of their planes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

COMMON = ["--render-ms", "20", "--no-flip", "--no-report", "--width", "160", "--height", "90"]
CASES = {
    "orbit": ["--scene", "thesis", "--path", "orbit", "--methods", "stale,diffuse,full"],
    "shake": ["--scene", "thesis", "--path", "shake", "--methods", "stale,full,full@5"],
    "rough": ["--scene", "rough", "--path", "orbit", "--methods", "full,full+thesis,full+aware"],
    "lossy": ["--scene", "thesis", "--path", "orbit", "--codec", "lossy", "--methods", "full"],
}
FRAMES_SNIPPET = """
import hashlib
import numpy as np
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
for name in ("thesis", "rough"):
    scene = builtin_scene(name)
    tracer = Raytracer(scene)
    for codec in ("lossless", "lossy"):
        for smooth in ("off", "aware"):
            frame = tracer.render_packed(scene.camera, 160, 90, smooth, codec)
            digest = hashlib.sha256()
            for plane in sorted(frame.planes):
                digest.update(plane.encode() + frame.planes[plane].tobytes())
            print(f"frame.{name}.{codec}.{smooth}", digest.hexdigest()[:16])
"""
SCORES = ("psnr", "psnr_reflective", "ssim", "coverage", "failed_share", "mean_steps")
SCORES += ("flicker", "frame_age_ms", "apparent_age_ms")


def scores(checkout: Path, case: str, seconds: float, out: Path) -> dict[str, str]:
    """``method.score -> value`` (4 significant digits) of one harness run in ``checkout``."""
    rwarp = checkout / ".venv" / "bin" / "rwarp"
    command = [str(rwarp), "harness", *CASES[case], *COMMON, "--seconds", str(seconds)]
    subprocess.run([*command, "--out", str(out)], cwd=checkout, check=True, capture_output=True)
    summary = json.loads((out / "summary.json").read_text())
    found = {}
    for method, values in summary["methods"].items():
        for score in SCORES:
            value = values.get(score)
            found[f"{method}.{score}"] = "-" if value is None else f"{value:.4g}"
    return found


def frame_hashes(checkout: Path) -> dict[str, str]:
    """``frame.<scene>.<codec>.<smoothing> -> hash`` of the packed frames ``checkout`` writes."""
    python = checkout / ".venv" / "bin" / "python"
    result = subprocess.run(
        [str(python), "-c", FRAMES_SNIPPET], cwd=checkout, check=True, capture_output=True
    )
    lines = result.stdout.decode().split("\n")
    return dict(line.split(" ", 1) for line in lines if line.startswith("frame."))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("old", type=Path, help="a checkout with its .venv")
    parser.add_argument("new", type=Path, nargs="?", default=Path(__file__).parents[1])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--cases", default=",".join(CASES))
    args = parser.parse_args()
    differ = 0
    print("frames: hashing both checkouts' packed frames ...", file=sys.stderr, flush=True)
    old_frames, new_frames = frame_hashes(args.old.resolve()), frame_hashes(args.new.resolve())
    print("\nframes\n| frame | old | new |\n|---|---|---|")
    for key in sorted(old_frames.keys() | new_frames.keys()):
        mark = "" if old_frames.get(key) == new_frames.get(key) else " **differs**"
        differ += bool(mark)
        print(
            f"| {key} | {old_frames.get(key, 'missing')} | {new_frames.get(key, 'missing')}{mark} |"
        )
    with tempfile.TemporaryDirectory() as scratch:
        for case in args.cases.split(","):
            print(f"{case}: running both checkouts ...", file=sys.stderr, flush=True)
            old = scores(args.old.resolve(), case, args.seconds, Path(scratch) / f"old-{case}")
            new = scores(args.new.resolve(), case, args.seconds, Path(scratch) / f"new-{case}")
            print(f"\n{case}\n| score | old | new |\n|---|---|---|")
            for key in sorted(old.keys() | new.keys()):
                mark = "" if old.get(key) == new.get(key) else " **differs**"
                differ += bool(mark)
                print(f"| {key} | {old.get(key, 'missing')} | {new.get(key, 'missing')}{mark} |")
    print(f"\n{'identical' if not differ else f'{differ} scores differ'} (4 significant digits)")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
