"""The false-match guards (``WarpSettings.guarded()``: a bounded search and the edge fallback)
against raytraced truth on thesis: past a reflected object's edge more search steps find false
matches, so without the guards 20 steps score below 2; with them 20 steps do not lose."""

from __future__ import annotations

import numpy as np

from rwarp.client.warp import WarpSettings
from tests.client.warp_bench import Bench, moved, psnr, turned

MOVES = [(f, deg) for f in (0.02, 0.04, 0.06) for deg in (-3.0, 3.0)]


def reflective_psnr(bench: Bench, settings: WarpSettings, move: tuple[float, float]) -> float:
    start = bench.camera("thesis")
    camera = turned(moved(start, move[0]), move[1])
    truth = bench.render("thesis", camera)
    fields = ("method", "steps", "early_exit", "max_travel", "edge_fallback")
    result = bench.warp(
        bench.reference("thesis"), camera, **{k: getattr(settings, k) for k in fields}
    )
    mask = ~result.undefined & result.reflective & (truth.reflectivity > 0)
    return psnr(result.color, truth.final, mask)


def test_more_steps_lose_without_the_guards_and_not_with_them(bench: Bench) -> None:
    scores = {}
    for guarded in (False, True):
        for steps in (2, 20):
            settings = WarpSettings("full", steps=steps, early_exit=False)
            settings = settings.guarded() if guarded else settings
            scores[guarded, steps] = np.array([reflective_psnr(bench, settings, m) for m in MOVES])
    # Measured (dB, 160x90): unguarded 20 steps 0.04-0.52 below 2 in every move.
    assert (scores[False, 20] < scores[False, 2]).all()
    # Guarded, 20 steps beat unguarded 20 steps everywhere (+0.13 to +0.66 dB)...
    assert (scores[True, 20] > scores[False, 20]).all()
    # ...and lose nothing against 2 on the whole (+0.04 dB mean; the worst move -0.09).
    assert scores[True, 20].mean() >= scores[True, 2].mean()
    assert (scores[True, 20] > scores[True, 2] - 0.2).all()


def test_the_bound_keeps_a_few_pixels_reachable_on_small_references() -> None:
    settings = WarpSettings().guarded()
    assert WarpSettings().travel_px(640) == 1e30  # off by default: no bound
    assert settings.travel_px(768) == 0.0125 * 768
    assert settings.travel_px(192) == 8.0  # MIN_TRAVEL_PX
