"""The stability suite: every case's expectation at its quick size, run once through the CLI
against one shared server (``docs/stability.md``). Measured numbers in the comments are from
llvmpipe on 2 cores; the assertions leave headroom."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
import pytest
from numpy.typing import NDArray

from rwarp.cli import main
from rwarp.harness.server import LocalServer
from rwarp.harness.stability import CASE_NAMES, CASES, case_named, run_case
from rwarp.harness.stability_checks import spike_check


@pytest.fixture(scope="module")
def server_url() -> Iterator[str]:
    with LocalServer() as server:
        yield server.url


@pytest.fixture(scope="module")
def suite(
    gl_context: moderngl.Context, server_url: str, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("stability")
    args = ["harness", "--suite", "stability", "--quick", "--no-flip", "--server", server_url]
    try:
        assert main([*args, "--out", str(out)]) == 0
    finally:  # the command made (and released) its own contexts current: restore the tests'
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    return out, json.loads((out / "stability.json").read_text())


def numbers(suite: tuple[Path, dict[str, Any]], name: str) -> dict[str, float]:
    entry = next(case for case in suite[1]["cases"] if case["name"] == name)
    assert entry["passed"], entry
    values: dict[str, float] = entry["numbers"]
    return values


def test_registry_names_are_unique_and_quick_runs_are_short() -> None:
    assert len(set(CASE_NAMES)) == len(CASES) == 22
    for case in CASES:
        settings = case.settings(True, None, False, "orbit")
        assert settings.session.width * settings.session.height <= 160 * 90
        assert settings.frames <= 27 and case.expectation and case.hard
    with pytest.raises(KeyError, match="unknown stability case"):
        case_named("bogus")


def test_suite_writes_one_run_dir_per_case_the_json_and_the_index(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    out, document = suite
    assert document["quick"] and [c["name"] for c in document["cases"]] == list(CASE_NAMES)
    index = (out / "stability.html").read_text()
    for entry in document["cases"]:
        run_dir = out / entry["run_dir"]
        assert {"frames.csv", "summary.json", "report.html"} <= {p.name for p in run_dir.iterdir()}
        assert f"{entry['run_dir']}/report.html" in index
        assert set(entry) >= {"expectation", "passed", "numbers", "settings", "network"}


def test_at_rest_full_reproduces_the_truth(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "at_rest")
    assert found["full_min_psnr"] > 50.0  # measured 57.95 (the lossless codec's last bits)
    assert found["full_min_coverage"] == 1.0 and found["full_failed_share"] == 0.0


def test_large_rotation_leaves_pixels_beyond_the_guard_band(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "large_rotation")
    assert found["full_first_coverage"] == 1.0
    assert found["full_min_coverage"] < 0.97  # measured 0.908
    assert found["full_mean_psnr"] > found["stale_mean_psnr"] + 5.0  # 32.2 against 21.8


def test_the_adaptive_band_covers_the_shake_at_no_lower_psnr(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "adaptive_band")
    fixed = numbers(suite, "large_rotation")  # the same shake with the fixed 0.2 band
    assert found["full_min_coverage"] == 1.0  # the fixed band: 0.908
    assert found["full_mean_psnr"] >= fixed["full_mean_psnr"] - 0.05  # 32.63 against 32.42


def test_small_rotation_stays_within_the_guard_band(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "small_rotation")
    assert found["full_min_coverage"] == 1.0
    assert found["full_mean_psnr"] > found["stale_mean_psnr"]


def test_disocclusion_behind_the_sphere_costs_coverage_and_accuracy(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "disocclusion")
    assert found["full_min_coverage"] < 0.995  # measured 0.984
    assert found["full_min_psnr"] < found["full_first_psnr"] - 15.0  # 28.4 against 57.9
    assert found["full_mean_psnr"] > found["stale_mean_psnr"] + 5.0  # 31.0 against 21.6


@pytest.mark.parametrize("name", ["grazing_mirror", "environment"])
def test_full_still_beats_diffuse_on_hard_reflections(
    suite: tuple[Path, dict[str, Any]], name: str
) -> None:
    found = numbers(suite, name)
    # Measured: grazing 29.3 against 21.6 dB, environment 28.6 against 21.7 dB.
    assert found["full_psnr_reflective"] > found["diffuse_psnr_reflective"] + 4.0
    assert found["full_failed_share"] > 0.005  # measured 0.019 and 0.045: searches do fail


def test_environment_case_sees_the_sky_in_its_mirrors(ctx: moderngl.Context) -> None:
    from rwarp.common.camera import Camera
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer

    tracer = Raytracer(builtin_scene("thesis"), ctx)
    try:
        shares = []
        for name in ("environment", "at_rest"):
            case = case_named(name)
            layers = tracer.render(
                Camera.look_at(np.array(case.eye), np.array(case.target)), 160, 90
            )
            shares.append(float((layers.reflection_escaped & (layers.reflectivity > 0)).mean()))
    finally:
        tracer.release()
    # Measured: 36.8 % of the image is sky seen in a mirror, 13.6 % from the default camera.
    assert shares[0] > 0.3 and shares[0] > 2 * shares[1]


def test_rough_aware_smoothing_cuts_failed_searches(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "rough")
    assert found["aware_failed_share"] <= 0.6 * found["full_failed_share"]  # 0.016 / 0.034


def test_thesis_smoothing_degrades_the_spheres_and_aware_does_not(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "smoothing_borders")
    # Measured: thesis 21.5, aware 29.0, unsmoothed full 29.0 dB.
    assert found["aware_psnr_reflective"] > found["thesis_psnr_reflective"] + 4.0
    assert abs(found["aware_psnr_reflective"] - found["full_psnr_reflective"]) < 0.5


def test_thesis_smoothing_degrades_the_sphere_pixels(
    ctx: moderngl.Context, suite: tuple[Path, dict[str, Any]]
) -> None:
    from PIL import Image

    from rwarp.harness.paths import harness_path
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer

    settings = case_named("smoothing_borders").settings(True, None, False, "orbit")
    last = settings.frames - 1
    camera = harness_path("orbit", settings.start_camera()).at(last / settings.display_hz)
    tracer = Raytracer(builtin_scene("thesis"), ctx)
    try:
        object_id = tracer.render(camera, settings.session.width, settings.session.height).object_id
    finally:
        tracer.release()
    spheres = np.isin(object_id, (4, 5))  # after the room's floor and three walls
    images = suite[0] / "smoothing_borders" / "images"

    def image(name: str) -> NDArray[np.float64]:
        return np.asarray(Image.open(images / f"frame_{last:05d}_{name}.png"), np.float64) / 255

    truth = image("truth")
    scores = {
        m: -10.0 * np.log10(np.mean((image(m)[spheres] - truth[spheres]) ** 2))
        for m in ("full+thesis", "full+aware")
    }
    # Measured on the 8-bit images of the last frame: thesis 13.2, aware 21.8 dB.
    assert scores["full+aware"] > scores["full+thesis"] + 5.0


def test_network_spike_frame_age_jumps_and_recovers(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "network_spike")
    assert found["max_age_during_ms"] >= 300.0  # measured 366.7
    assert found["max_age_after_ms"] <= found["age_before_ms"] + 1.0  # 66.7 and 66.7
    assert found["recovered_s_after_spike"] <= 0.5  # measured 0.3


def test_predicted_orbit_covers_the_display(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "predicted_orbit")
    assert found["full_mean_coverage"] >= 0.995 and found["full_min_coverage"] >= 0.99
    # Rendered for the time of display, the reference needs little warp: stale, the
    # reference shown as it is, gets far closer than the 23.7 dB it gets on the orbit
    # without prediction (320x180, 100 ms round trip, BENCHMARKS.md "Pose prediction").
    assert found["stale_mean_psnr"] > 26.0


def test_stop_and_go_overshoots_only_until_the_stop_is_seen(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "stop_and_go")
    assert found["full_min_psnr_still"] > 50.0
    # Right after the stop the references rendered ahead show the overshoot (measured: the
    # worst of those frames 25.9 dB at 160x90).
    assert found["full_min_psnr_after_stop"] < 35.0


def test_prediction_wins_on_the_strafe_and_costs_little_on_the_shake(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    strafe = numbers(suite, "predicted_strafe")
    # Measured at 160x90: 30.77 -> 34.16 dB from 0.5 s on.
    assert strafe["predict_mean_psnr"] > strafe["full_mean_psnr"] + 1.0
    shake = numbers(suite, "predicted_shake")
    # Measured: 34.50 against 34.39 dB, the worst frame 0.68 dB below.
    assert shake["predict_mean_psnr"] >= shake["full_mean_psnr"] - 0.2
    assert 0.0 < shake["worst_frame_loss_db"] <= 1.0  # the swings' ends are extrapolated


def test_two_references_lose_nothing_on_the_strafe(suite: tuple[Path, dict[str, Any]]) -> None:
    found = numbers(suite, "two_references")
    # Consecutive references stand close together: measured coverage 0.9943 both, PSNR
    # 31.19 against 31.21 dB at 160x90 (the disocclusions behind the sphere stay).
    assert found["two_mean_coverage"] >= found["full_mean_coverage"]
    assert found["two_mean_psnr"] >= found["full_mean_psnr"]
    assert found["two_mean_coverage"] < 0.999


def test_a_fast_turn_gains_coverage_from_the_previous_reference(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "fast_turn")
    # Measured at 160x90: 0.9622 -> 0.9648; far from covering the swing past the 0.2 band
    # (BENCHMARKS.md "Coverage on fast turns": the 0.47 band with two references does).
    assert found["two_mean_coverage"] > found["full_mean_coverage"]
    assert found["two_mean_coverage"] < 0.99


def test_more_search_steps_lose_little_past_reflected_edges(
    suite: tuple[Path, dict[str, Any]],
) -> None:
    found = numbers(suite, "reflection_disocclusion")
    # Measured at 160x90: 29.11 dB at 2 steps, 29.06 at 20 (issue 13's target: 20 >= 2);
    # with the guards 29.20 and 29.22.
    assert found["steps20_psnr_reflective"] >= found["steps2_psnr_reflective"] - 1.0
    assert found["steps20_psnr_reflective"] < found["steps2_psnr_reflective"]
    assert found["bounded20_psnr_reflective"] >= found["bounded2_psnr_reflective"]
    assert found["bounded20_psnr_reflective"] > found["steps20_psnr_reflective"]


@pytest.mark.parametrize(
    "name",
    [
        "glass_grazing",
        "glass_total_reflection",
        "glass_and_mirror",
        "glass_sheet",
        "glass_fast_orbit",
    ],
)
def test_glass_full_beats_the_refraction_kept_on_the_surface(
    suite: tuple[Path, dict[str, Any]], name: str
) -> None:
    found = numbers(suite, name)  # the case passed: full above diffuse and stale
    # Measured (quick, 160x90, docs/stability.md): full above diffuse by 1.1 to 5.4 dB, above
    # stale by 1.2 to 7.9 dB; the refractive pixels are scored apart (psnr_refractive).
    assert found["full_psnr_refractive"] > found["diffuse_psnr_refractive"] + 0.5
    assert found["full_psnr_refractive"] > found["stale_psnr_refractive"] + 0.5
    assert 0.0 < found["full_ssim_refractive"] <= 1.0
    if name == "glass_and_mirror":  # the mirrors too (measured: 30.7 against 27.2 dB)
        assert found["full_psnr_reflective"] > found["diffuse_psnr_reflective"] + 1.0


def test_quick_without_suite_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["harness", "--quick", "--out", str(tmp_path)]) == 2
    assert "--suite" in capsys.readouterr().err.strip()


def test_cases_runs_only_the_named_cases(
    gl_context: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    args = ["harness", "--suite", "stability", "--quick", "--no-flip", "--no-report"]
    try:
        code = main([*args, "--cases", "at_rest", "--server", server_url, "--out", str(tmp_path)])
    finally:
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    assert code == 0
    document = json.loads((tmp_path / "stability.json").read_text())
    assert [case["name"] for case in document["cases"]] == ["at_rest"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["at_rest"]
    assert document["cases"][0]["numbers"]["full_min_psnr"] > 50.0


@pytest.mark.parametrize(("cases", "named"), [("at_rest,bogus", "'bogus'"), (",", "no case named")])
def test_bad_cases_are_a_one_line_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, cases: str, named: str
) -> None:
    out = tmp_path / "out"
    assert main(["harness", "--suite", "stability", "--cases", cases, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert named in error and "at_rest" in error and "\n" not in error
    assert not out.exists()  # nothing ran, nothing was written
    assert main(["harness", "--cases", "at_rest", "--out", str(out)]) == 2
    assert "--suite" in capsys.readouterr().err


def test_spike_check_fails_when_frame_age_stays_high() -> None:
    rows = [
        {"time_s": k / 30, "frame_age_ms": 50.0 if k < 5 else 400.0, "psnr": 30.0}
        for k in range(27)
    ]
    found, passed = spike_check(0.15, 0.15, 300.0)({"full": rows})
    assert found["max_age_during_ms"] == 400.0 and not passed


def test_at_rest_at_96x54_with_guard_band(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    case = dataclasses.replace(case_named("at_rest"), quick_seconds=0.05, quick_size=(96, 54))
    entry = run_case(case, tmp_path, quick=True, server=server_url, ctx=ctx, report=False)
    # 22.5 dB while guard_band() rounded the reference size freely (a 19-pixel band put the
    # reference grid half a pixel off the display's); with whole pixels per side it is exact.
    assert entry["numbers"]["full_min_psnr"] > 50.0
