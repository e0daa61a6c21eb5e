"""Where the refraction search is approximate (docs/layers.md "Refraction"), case by case:
the refractive pixels after a move split by what the truth's paths do there, each class
scored against raytraced truth.

Usage: python bench/glass_cases.py [--no-record]

The glass of bench/glass_warp.py's accuracy rooms (tests/glass_scenes.py: a sphere, a slab
and a thick block of water before coloured stripes) at 480x270, warped from a lossless
reference at the room's camera to the 5 % + 3 deg and 10 % + 6 deg moves. Each refractive
pixel of the truth falls in the first class it meets:

* ``held``: no light leaves within the segments, or only after two total reflections (the
  warp keeps the reference's light on the surface);
* ``unfolded``: the path reflected totally once inside (searched in the face's mirror image,
  which the new path may meet elsewhere);
* ``edge``: within a pixel of a box edge (the truth's normal turns by over 10 degrees to a
  neighbour): the inside ray may leave through another face than any stored path near it;
* ``rim``: seen at over 66 degrees from the surface normal (|cos| < 0.4): the image through
  the glass is compressed into a few pixels;
* ``direct``: the rest; through the sphere these are the paths through two curved
  interfaces, whose exit surface the warp fits as a sphere to four stored exits.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.glass_warp import moved_views
from rwarp.client.warp import WarpSettings
from rwarp.common.camera import primary_ray_directions
from rwarp.common.gl import create_context
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import HELD_BIT, UNFOLDED_BIT
from rwarp.harness.metrics import psnr

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("sphere", "slab", "mesh")
CLASSES = ("held", "unfolded", "edge", "rim", "direct")
METHODS = ("stale", "diffuse", "full")
COLUMNS = [
    "glass", "move", "class", "share of its pixels", *METHODS, "full - diffuse",
]  # fmt: skip
EDGE_TURN = np.cos(np.radians(10.0))
RIM_COS = 0.4


def classes(truth: LayerSet, flags: np.ndarray, glass: np.ndarray) -> dict[str, np.ndarray]:
    """The refractive pixels ``glass`` of a truth raytrace split as the module says."""
    normal = truth.normal.astype(np.float64)
    dirs = primary_ray_directions(truth.view, truth.proj, truth.width, truth.height)
    turned = np.zeros_like(glass)
    for axis in (0, 1):  # a neighbour's normal turned by more than EDGE_TURN, either side
        cos = np.sum(normal * np.roll(normal, 1, axis=axis), axis=-1)
        step = (cos < EDGE_TURN) & glass & np.roll(glass, 1, axis=axis)
        turned |= step | np.roll(step, -1, axis=axis)
    rules = {
        "held": (flags & np.uint32(HELD_BIT)) != 0,
        "unfolded": (flags & np.uint32(UNFOLDED_BIT)) != 0,
        "edge": turned,
        "rim": np.abs(np.sum(normal * dirs, axis=-1)) < RIM_COS,
        "direct": np.ones_like(glass),
    }
    left, split = glass.copy(), {}
    for name in CLASSES:
        split[name] = left & rules[name]
        left &= ~rules[name]
    return split


def case_rows(ctx: object, width: int, height: int) -> list[list[str]]:
    rows = []
    for view in moved_views(ctx, width, height, KINDS):
        packed = view.tracer.render_packed(view.target, width, height, "off", "lossless")
        results = {
            m: view.pipeline.warp(view.target, width, height, WarpSettings(m)) for m in METHODS
        }
        defined = ~np.logical_or.reduce([result.undefined for result in results.values()])
        glass = (view.truth.object_id == view.glass_id) & defined
        for name, mask in classes(view.truth, packed.planes["id_flags"], glass).items():
            if mask.sum() < 20:  # too few pixels to score (a sphere has no edges)
                continue
            scores = {m: psnr(r.color, view.truth.final, mask) for m, r in results.items()}
            rows.append([
                view.kind, view.move, name, f"{100 * mask.sum() / glass.sum():.1f} %",
                *(f"{scores[m]:.2f}" for m in METHODS),
                f"{scores['full'] - scores['diffuse']:+.2f}",
            ])  # fmt: skip
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    return rows


def chart(rows: list[list[str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    moves = list(dict.fromkeys(row[1] for row in rows))  # as MOVES: the smaller move first
    fig, axes = plt.subplots(len(moves), 1, figsize=(11, 3.4 * len(moves)), sharey=True)
    for ax, move in zip(np.atleast_1d(axes), moves, strict=True):
        shown = [row for row in rows if row[1] == move]
        x = np.arange(len(shown))
        for offset, method in enumerate(METHODS):
            values = [float(row[4 + offset]) for row in shown]
            ax.bar(x + 0.27 * (offset - 1), values, 0.27, label=method)
        ax.set_xticks(x, [f"{row[0]}\n{row[2]}" for row in shown], fontsize="small")
        ax.set_title(f"after {move}")
        ax.set_ylabel("PSNR (dB)")
        ax.grid(axis="y", alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize="small")
    fig.suptitle("Refraction: where the search is approximate, by class of path")
    save_chart(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    ctx = create_context()
    rows = case_rows(ctx, 480, 270)
    chart(rows, ROOT / "bench" / "charts" / "glass_cases.png")
    body = (
        "Refractive pixels of the truth after a move at 480x270 (tests/glass_scenes.py's "
        "rooms, lossless reference at the room's camera), split by what the truth's path does "
        "(first class that applies: held, unfolded, within a pixel of a box edge, seen at "
        f"|cos| < {RIM_COS} to the normal, direct); PSNR per class against a fresh raytrace, "
        "on the pixels all three methods define. Classes under 20 pixels are left out.\n\n"
        + markdown_table(COLUMNS, rows)
        + "\n\n![glass_cases.png](bench/charts/glass_cases.png)"
    )
    print(body)
    if not args.no_record:
        append_section(
            "Refraction: where the search is approximate",
            "python bench/glass_cases.py",
            machine_description(ctx),
            body,
        )


if __name__ == "__main__":
    main()
