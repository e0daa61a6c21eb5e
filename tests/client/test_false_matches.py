"""The false-match guards against raytraced truth on thesis: past a reflected object's edge
more search steps find false matches, so without the guards 20 steps score below 2; the edge
fallback (``WarpSettings.edge_fallback``, the default) wins back part of it on every move, and
both guards of ``--bounded`` (``guarded()``: the bound and the broad fallback) all of it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rwarp.client.warp import WarpSettings
from tests.client.warp_bench import Bench, moved, psnr, turned

MOVES = [(f, deg) for f in (0.02, 0.04, 0.06) for deg in (-3.0, 3.0)]


def reflective_psnr(bench: Bench, settings: WarpSettings, move: tuple[float, float]) -> float:
    start = bench.camera("thesis")
    camera = turned(moved(start, move[0]), move[1])
    truth = bench.render("thesis", camera)
    fields = ("method", "steps", "early_exit", "max_travel", "edge_fallback", "broad_edges")
    result = bench.warp(
        bench.reference("thesis"), camera, **{k: getattr(settings, k) for k in fields}
    )
    mask = ~result.undefined & result.reflective & (truth.reflectivity > 0)
    return psnr(result.color, truth.final, mask)


def test_more_steps_lose_without_the_guards_and_the_edge_fallback_wins_some_back(
    bench: Bench,
) -> None:
    ways = {
        "unguarded": WarpSettings("full", early_exit=False, edge_fallback=False),
        "fallback": WarpSettings("full", early_exit=False),  # the default's guard
        "guarded": WarpSettings("full", early_exit=False).guarded(),
    }
    scores = {
        (way, steps): np.array(
            [reflective_psnr(bench, replace(settings, steps=steps), m) for m in MOVES]
        )
        for way, settings in ways.items()
        for steps in (2, 20)
    }
    # Measured (dB, 160x90): unguarded 20 steps 0.04-0.52 below 2 in every move.
    assert (scores["unguarded", 20] < scores["unguarded", 2]).all()
    # The edge fallback at 20 steps beats the unguarded search on every move (+0.02 to
    # +0.35 dB, mean +0.11); 20 steps still score below 2 on the mean (26.33 against 26.51):
    # it catches the false matches against the sky, not those between two hits.
    assert (scores["fallback", 20] > scores["unguarded", 20]).all()
    assert scores["fallback", 20].mean() > scores["unguarded", 20].mean() + 0.05
    # Both guards of --bounded (the bound and the broad fallback): 20 steps beat unguarded 20
    # everywhere (+0.13 to +0.66 dB) and lose nothing against 2 on the whole (+0.03 dB mean;
    # the worst move -0.01).
    assert (scores["guarded", 20] > scores["unguarded", 20]).all()
    assert scores["guarded", 20].mean() >= scores["guarded", 2].mean()
    assert (scores["guarded", 20] > scores["guarded", 2] - 0.2).all()


def test_the_bound_keeps_a_few_pixels_reachable_on_small_references() -> None:
    settings = WarpSettings().guarded()
    assert WarpSettings().travel_px(640) == 1e30  # off by default: no bound
    assert settings.travel_px(768) == 0.0125 * 768
    assert settings.travel_px(192) == 8.0  # MIN_TRAVEL_PX
