"""Warped reflections: planar and curved mirrors, search steps and rules, normal smoothing
with detail restoration (helpers in ``warp_bench.py``)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rwarp.client.warp import WarpResult, WarpSettings
from rwarp.common.camera import Camera
from rwarp.common.layers import LayerSet
from tests.client.warp_bench import STEP_COUNTS, Bench, moved, psnr, turned

# --- 3. planar mirror under translation --------------------------------------------------------


@pytest.mark.parametrize(
    ("right_fraction", "degrees", "over_diffuse", "over_stale"),
    [
        # Moving right and turning right. Measured PSNR: stale 16.55, diffuse 24.55,
        # full 28.73 dB (+4.2 / +12.2 dB; 29.02 before commit 700b1c1).
        (0.05, -3.0, 3.0, 9.0),
        # The mirror move. Measured: stale 16.51, diffuse 24.74, full 29.35 dB (+4.6 / +12.8).
        (-0.05, 3.0, 3.0, 9.0),
        # Moving right while turning toward the scene, almost an orbit: the stale image
        # stays close. Measured: stale 26.30, diffuse 24.73, full 30.83 dB (+6.1 / +4.5).
        (0.05, 3.0, 4.5, 3.0),
    ],
)
def test_planar_mirror_full_warp_beats_diffuse_and_stale(
    bench: Bench, right_fraction: float, degrees: float, over_diffuse: float, over_stale: float
) -> None:
    layers = bench.reference("mirror_floor")
    camera = turned(moved(bench.camera("mirror_floor"), right_fraction), degrees)
    truth = bench.render("mirror_floor", camera)
    results = {m: bench.warp(layers, camera, method=m) for m in ("stale", "diffuse", "full")}
    full = results["full"]
    mask = ~full.undefined & full.reflective & (truth.reflectivity > 0)
    assert mask.sum() > 0.4 * mask.size  # measured 46-48 % of the image
    scores = {m: psnr(r.color, truth.final, mask) for m, r in results.items()}
    assert scores["full"] > 27.0
    assert scores["full"] - scores["diffuse"] > over_diffuse
    assert scores["full"] - scores["stale"] > over_stale
    assert full.stats()["failed_share"] < 0.03  # measured 0.4-1.5 %


# --- 5. curved mirror: search steps and early exit ---------------------------------------------


def curved_mirror_move(bench: Bench) -> tuple[LayerSet, Camera, LayerSet]:
    """The mirror ball's reference, the camera moved 10 % right and turned 5 degrees right,
    and the ground truth there."""
    camera = turned(moved(bench.camera("mirror_ball"), 0.1), -5.0)
    return bench.reference("mirror_ball"), camera, bench.render("mirror_ball", camera)


@pytest.mark.parametrize(
    ("step_rule", "max_ratio"),
    [
        # Measured failed shares over steps 0, 1, 2, 5, 20, 50:
        ("gauss_newton", 0.25),  # 0.526, 0.154, 0.067, 0.066, 0.061, 0.061
        ("normalized", 0.95),  # 0.526, 0.484, 0.481, 0.478, 0.475, 0.472
        ("thesis", 1.0),  # 0.526, 0.490, 0.452, 0.373, 0.233, 0.133
    ],
)
def test_more_steps_never_resolve_fewer_reflections(
    bench: Bench, step_rule: str, max_ratio: float
) -> None:
    layers, camera, _truth = curved_mirror_move(bench)
    failed = [
        bench.warp(layers, camera, steps=steps, step_rule=step_rule).stats()["failed_share"]
        for steps in STEP_COUNTS
    ]
    assert failed[0] > 0.3
    assert all(later <= earlier for earlier, later in itertools.pairwise(failed))
    assert failed[-1] <= max_ratio * failed[0]


def test_early_exit_saves_steps_without_resolving_fewer(bench: Bench) -> None:
    layers, camera, truth = curved_mirror_move(bench)
    results = {early: bench.warp(layers, camera, early_exit=early) for early in (True, False)}
    stats = {early: r.stats() for early, r in results.items()}
    mask = ~results[True].undefined & results[True].reflective & (truth.reflectivity > 0)
    scores = {early: psnr(r.color, truth.final, mask) for early, r in results.items()}
    # Measured (20 steps): mean steps 1.04 vs 3.92, failed share 0.061 for both,
    # PSNR 22.94 vs 23.08 dB (running on past the threshold still refines a little).
    assert stats[True]["reflective_share"] > 0.05  # measured 0.068 (984 pixels)
    assert stats[True]["mean_steps"] < 0.5 * stats[False]["mean_steps"]
    assert stats[True]["failed_share"] <= stats[False]["failed_share"]
    assert scores[True] > scores[False] - 0.5


def test_a_pixel_sized_exit_angle_searches_on_to_it(bench: Bench) -> None:
    """``exit_px`` stops the search at a display pixel's angle instead of the acceptance
    threshold: more steps, matches as close as a pixel where the search converged, and the
    same failures (failure is still judged by ``threshold_rad``)."""
    layers, camera, _truth = curved_mirror_move(bench)
    loose = bench.warp(layers, camera, early_exit=True)  # exit_px sets the early exit's angle
    tight = bench.warp(layers, camera, early_exit=True, exit_px=1.0)
    exit_rad = WarpSettings(exit_px=1.0).exit_angle(camera, tight.angle.shape[0])
    assert exit_rad == pytest.approx(np.radians(camera.fov_y_deg) / tight.angle.shape[0])
    assert exit_rad < WarpSettings().threshold_rad  # 0.0116 against 0.03 rad at 160x90
    searched = tight.reflective & ~tight.undefined & ~tight.failed
    # Measured: mean steps 1.21 -> 1.73; final angle of the resolved pixels, 75th percentile
    # 0.0177 -> 0.0051 rad (90th: 0.0244 -> 0.0093).
    assert tight.stats()["mean_steps"] > 1.3 * loose.stats()["mean_steps"]
    assert np.percentile(tight.angle[searched], 90) < exit_rad
    assert np.percentile(loose.angle[searched], 75) > exit_rad
    assert tight.stats()["failed_share"] <= loose.stats()["failed_share"]
    assert WarpSettings(exit_px=1e6).exit_angle(camera, 90) == WarpSettings().threshold_rad
    with pytest.raises(ValueError, match="exit_px"):
        WarpSettings(exit_px=0.0)


def test_gauss_newton_resolves_more_than_the_thesis_step(bench: Bench) -> None:
    layers, camera, _truth = curved_mirror_move(bench)
    failed = {
        rule: bench.warp(layers, camera, step_rule=rule).stats()["failed_share"]
        for rule in ("gauss_newton", "normalized", "thesis")
    }
    # Measured (20 steps): gauss_newton 0.061, normalized 0.475, thesis 0.233 (0.522 before
    # commit 700b1c1 scaled the thesis rate to uv units: then it barely moved, as in
    # MEASUREMENTS.md). Only Gauss-Newton is held to an order: the other two rules' relative
    # merit depends on the step scale.
    assert failed["gauss_newton"] <= min(failed["normalized"], failed["thesis"])
    assert failed["gauss_newton"] < 0.5 * failed["thesis"]


# --- 8. normal smoothing and detail restoration on the rough object ---------------------------


def test_smoothing_cuts_failed_searches_and_restoration_wins_back_detail(bench: Bench) -> None:
    display = bench.camera("rough")
    camera = turned(moved(display, 0.05), 3.0)
    truth = bench.render("rough", camera)
    bumpy = truth.object_id == 4  # the noise-displaced mirror ball
    plain = bench.render("rough", display)
    smoothed = bench.render("rough", display, smooth_normals="aware")
    unsmoothed_result = bench.warp(plain, camera)
    without = bench.warp(smoothed, camera, restore_detail=False)
    with_detail = bench.warp(smoothed, camera, restore_detail=True)

    def reflective_psnr(result: WarpResult) -> float:
        mask = ~result.undefined & result.reflective & (truth.reflectivity > 0)
        return psnr(result.color, truth.final, mask)

    # Measured at 160x90: failed on the ball 0.41 without smoothing, 0.057 with `aware`;
    # reflective PSNR 23.14 (no smoothing), 22.85 (smoothed), 23.28 (smoothed + restored) dB.
    # (320x180: failed 0.29 -> 0.04; PSNR 25.45, 23.83, 25.02 dB.)
    assert with_detail.failed[bumpy].mean() <= 0.5 * unsmoothed_result.failed[bumpy].mean()
    assert reflective_psnr(with_detail) > reflective_psnr(without) + 0.2
    assert reflective_psnr(with_detail) > reflective_psnr(unsmoothed_result) - 1.5
