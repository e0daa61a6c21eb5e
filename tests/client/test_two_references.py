"""Two references (``WarpSettings.references == 2``): the previous reference fills what the
newest misses. The merge is checked against a numpy version of its rule applied to the two
one-reference warps, and the merged image against a raytrace at the display camera: behind an
object (a disocclusion), past the edge after a turn (the periphery) and on a mirror ball
(searches that fail from one reference but not from the other)."""

from __future__ import annotations

import numpy as np
import pytest

from rwarp.client.warp import WarpResult, WarpSettings
from rwarp.client.warp_settings import COVERAGE_MASK, FAILED_BIT, PREVIOUS_BIT, SPLATTED
from rwarp.common.layers import LayerSet
from tests.client.warp_bench import HEIGHT, WIDTH, Bench, moved, psnr, turned


def merged_reference(newest: WarpResult, previous: WarpResult) -> dict[str, np.ndarray]:
    """The merge rule of warp_merge.glsl in numpy: the previous result where it covers the
    pixel better, or where both splatted a reflective pixel whose newest search failed and
    the previous one converged or ended at a smaller angle."""
    coverage_new = newest.status & COVERAGE_MASK
    coverage_old = previous.status & COVERAGE_MASK
    failed_new = (newest.status & FAILED_BIT) != 0
    failed_old = (previous.status & FAILED_BIT) != 0
    both_splatted = (coverage_new == SPLATTED) & (coverage_old == SPLATTED)
    better_search = (
        newest.reflective
        & previous.reflective
        & failed_new
        & (~failed_old | (previous.angle < newest.angle))
    )
    take = (coverage_old < coverage_new) | (both_splatted & better_search)
    return {
        "take": take,
        "status": np.where(take, previous.status | PREVIOUS_BIT, newest.status),
        "color": np.where(take[..., None], previous.color, newest.color),
        "steps": np.where(take, previous.steps, newest.steps),
        "angle": np.where(take, previous.angle, newest.angle),
    }


def warp_pair(
    bench: Bench, previous: LayerSet, newest: LayerSet, camera, **settings
) -> tuple[WarpResult, WarpResult, WarpResult]:
    """The one-reference warps of ``previous`` and ``newest`` and their two-reference warp."""
    pipeline = bench.pipeline
    pipeline.upload(bench.packed(previous))
    alone_previous = pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings(**settings))
    pipeline.upload(bench.packed(newest))
    assert pipeline.previous is bench.packed(previous)
    alone_newest = pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings(**settings))
    both = pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings(**settings, references=2))
    return alone_previous, alone_newest, both


def assert_merged(both: WarpResult, newest: WarpResult, previous: WarpResult) -> np.ndarray:
    expected = merged_reference(newest, previous)
    np.testing.assert_array_equal(both.status, expected["status"])
    np.testing.assert_array_equal(both.color, expected["color"])
    np.testing.assert_array_equal(both.steps, expected["steps"])
    np.testing.assert_array_equal(both.angle, expected["angle"])
    assert np.array_equal(both.from_previous, expected["take"])
    return expected["take"]


def test_a_disocclusion_is_filled_from_the_previous_reference(bench: Bench) -> None:
    # The previous reference stood left of the display, the newest right: the back wall the
    # front wall uncovers on its left was seen only by the previous one.
    start = bench.camera("wall")
    previous = bench.render("wall", moved(start, -0.3))
    newest = bench.render("wall", moved(start, 0.1))
    camera = moved(start, -0.2)
    truth = bench.render("wall", camera).final
    alone_previous, alone_newest, both = warp_pair(bench, previous, newest, camera, method="full")
    taken = assert_merged(both, alone_newest, alone_previous)
    holes = (alone_newest.status & COVERAGE_MASK) != SPLATTED
    assert holes.mean() > 0.05  # measured 7.6 %: a real disocclusion
    assert taken[holes].all()  # the previous reference splatted every one of them
    everywhere = np.ones(holes.shape, bool)
    # Measured: 21.3 dB from the newest alone, 35.8 dB merged; in the holes 11.6 and 28.4.
    assert psnr(both.color, truth, everywhere) > psnr(alone_newest.color, truth, everywhere) + 10
    assert psnr(both.color, truth, holes) > psnr(alone_newest.color, truth, holes) + 10
    assert both.stats()["previous_share"] == pytest.approx(taken.mean())


def test_the_periphery_after_a_turn_comes_from_the_previous_reference(bench: Bench) -> None:
    start = bench.camera("thesis")
    previous = bench.render("thesis", turned(start, 8.0))
    newest = bench.render("thesis", start)
    camera = turned(start, 6.0)
    truth = bench.render("thesis", camera).final
    alone_previous, alone_newest, both = warp_pair(bench, previous, newest, camera, method="full")
    assert_merged(both, alone_newest, alone_previous)
    missed = alone_newest.undefined
    assert missed.mean() > 0.05  # a band on the left edge
    assert both.stats()["coverage"] > 0.999
    assert psnr(both.color, truth, missed) > 25.0


def test_a_failed_search_takes_the_previous_references_converged_one(bench: Bench) -> None:
    start = bench.camera("mirror_ball")
    previous = bench.render("mirror_ball", moved(start, 0.05))
    newest = bench.render("mirror_ball", moved(start, -0.05))
    camera = moved(start, 0.06)
    alone_previous, alone_newest, both = warp_pair(bench, previous, newest, camera, method="full")
    taken = assert_merged(both, alone_newest, alone_previous)
    searched = alone_newest.reflective & alone_previous.reflective
    rescued = taken & searched & alone_newest.failed
    assert rescued.sum() > 0
    assert both.failed.sum() < alone_newest.failed.sum()


def test_one_reference_ignores_the_previous_and_two_need_a_second(bench: Bench) -> None:
    start = bench.camera("thesis")
    newest = bench.render("thesis", moved(start, 0.05))
    camera = moved(start, -0.05)
    bench.pipeline.release()  # no previous reference yet
    bench.pipeline.upload(bench.packed(newest))
    assert bench.pipeline.previous is None
    alone = bench.pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings("full"))
    first = bench.pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings("full", references=2))
    np.testing.assert_array_equal(first.color, alone.color)
    np.testing.assert_array_equal(first.status, alone.status)
    bench.pipeline.upload(bench.packed(bench.render("thesis", turned(start, 10.0))))
    one = bench.pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings("full"))
    assert not one.from_previous.any()


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"references": 3}, "references must be 1 or 2, got 3"),
        ({"method": "stale", "references": 2}, "references 2 needs a warping method"),
    ],
)
def test_bad_reference_counts_are_refused_by_name(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        WarpSettings(**settings)
