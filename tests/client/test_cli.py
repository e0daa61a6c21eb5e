"""`rwarp warp` end to end: consistent outputs, exact at rest, guard band, one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image

from rwarp.cli import main
from rwarp.client.warp import FILLED, UNDEFINED
from rwarp.warp_command import COVERAGE_COLORS, FAILED_COLOR, FAILED_DIM, NO_SEARCH_COLOR

REF_EYE, REF_TARGET = "0,5,9", "0,1,-1"
MOVED_EYE = "0.8,4.6,8.5"
OUTPUTS = ("warped", "coverage", "failed", "steps")


def run_in_process(gl_context: moderngl.Context, *args: str) -> None:
    try:
        assert main(list(args)) == 0
    finally:
        # The command creates (and releases) its own EGL context, which leaves that one
        # current; make the session's current again for the tests that follow.
        gl_context.__enter__()


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rwarp", *args], capture_output=True, text=True, timeout=120
    )


def render(gl_context: moderngl.Context, out: Path, *extra: str) -> Path:
    run_in_process(
        gl_context,
        *("render", "--scene", "thesis", "--width", "64", "--height", "36"),
        *("--eye", REF_EYE, "--target", REF_TARGET, "--out", str(out), *extra),
    )
    return out


def warp(gl_context: moderngl.Context, layers: Path, out: Path, *extra: str) -> dict[str, Any]:
    run_in_process(gl_context, "warp", "--layers", str(layers), "--out", str(out), *extra)
    stats: dict[str, Any] = json.loads((out / "stats.json").read_text())
    return stats


def picture(path: Path) -> NDArray[np.uint8]:
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def share(image: NDArray[np.uint8], color: tuple[int, int, int]) -> float:
    return float(np.all(image == color, axis=-1).mean())


@pytest.fixture(scope="module")
def reference(gl_context: moderngl.Context, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render(gl_context, tmp_path_factory.mktemp("reference"))


def test_warp_to_moved_camera_writes_consistent_outputs(
    gl_context: moderngl.Context, reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "moved"
    stats = warp(
        gl_context, reference / "layers.npz", out, "--eye", MOVED_EYE, "--target", "0,1,-1"
    )
    pictures = {name: picture(out / f"{name}.png") for name in OUTPUTS}
    for image in pictures.values():
        assert image.shape == (36, 64, 3)
    coverage = pictures["coverage"]
    assert sum(share(coverage, color) for color in COVERAGE_COLORS.values()) == 1.0
    assert stats["coverage"] == pytest.approx(1.0 - share(coverage, COVERAGE_COLORS[UNDEFINED]))
    assert stats["filled"] == pytest.approx(share(coverage, COVERAGE_COLORS[FILLED]))
    assert stats["filled"] > 0.0  # a moved camera uncovers something
    searched = ~np.all(pictures["steps"] == NO_SEARCH_COLOR, axis=-1)
    assert stats["reflective_share"] == pytest.approx(searched.mean())
    failed = np.all(pictures["failed"] == FAILED_COLOR, axis=-1)
    assert not failed[~searched].any()
    assert stats["failed_share"] == pytest.approx(failed.sum() / searched.sum())
    dimmed = np.round(pictures["warped"] * FAILED_DIM).astype(np.uint8)
    np.testing.assert_array_equal(pictures["failed"][~failed], dimmed[~failed])
    assert 0.0 <= stats["mean_steps"] <= 20.0
    assert stats["timed_after_warmup"] is True
    for key in ("splat_ms", "blend_ms", "readback_ms", "upload_ms", "total_ms"):
        assert stats[key] >= 0.0
    assert stats["display"]["width"] == 64 and stats["display"]["height"] == 36
    assert stats["display"]["fov_deg"] == pytest.approx(60.0)
    assert stats["display"]["eye"] == pytest.approx([0.8, 4.6, 8.5])
    assert stats["settings"]["method"] == "full" and stats["settings"]["steps"] == 20


def test_options_reach_the_pipeline(
    gl_context: moderngl.Context, reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "options"
    stats = warp(
        gl_context,
        reference,  # a folder holding layers.npz works too
        out,
        *("--eye", MOVED_EYE, "--target", "0,1,-1", "--width", "40"),
        *("--steps", "7", "--threshold", "0.05", "--step-rule", "normalized"),
        *("--no-early-exit", "--hole-fill", "nearest", "--fill-radius", "2"),
        *("--footprint", "2", "--no-restore-detail", "--bounded"),
    )
    assert picture(out / "warped.png").shape == (round(40 * 36 / 64), 40, 3)
    assert stats["settings"] == {
        **stats["settings"],
        "steps": 7,
        "threshold_rad": 0.05,
        "step_rule": "normalized",
        "early_exit": False,
        "hole_fill": "nearest",
        "fill_radius": 2,
        "max_footprint_px": 2.0,
        "restore_detail": False,
        "max_travel": 0.0125,
        "edge_fallback": True,
    }
    # Without early exit the normalized rule spends the whole budget on every searched pixel,
    # except where a step lands on texels that do not reflect (no direction to follow).
    assert stats["reflective_share"] > 0.0
    assert 6.0 < stats["mean_steps"] <= 7.0


@pytest.mark.parametrize("method", ["stale", "diffuse", "full"])
def test_warp_at_the_reference_camera_reproduces_final(
    gl_context: moderngl.Context, reference: Path, tmp_path: Path, method: str
) -> None:
    out = tmp_path / method
    stats = warp(
        gl_context, reference / "layers.npz", out, "--eye", REF_EYE, "--target", REF_TARGET,
        "--method", method,
    )  # fmt: skip
    final = picture(reference / "final.png").astype(int)
    # The warp shows the reference as streamed: 8-bit colour codes, so within one step of the
    # float composite (measured: 13 % of the channels one step off, none more).
    assert np.abs(picture(out / "warped.png").astype(int) - final).max() <= 1
    assert stats["coverage"] == 1.0 and stats["failed_share"] == 0.0
    if method == "stale":
        assert "splat_ms" not in stats and "blend_ms" in stats


def test_guard_band_is_cropped_to_the_display_camera(
    gl_context: moderngl.Context, reference: Path, tmp_path: Path
) -> None:
    banded = render(gl_context, tmp_path / "banded", "--guard-band", "0.25")
    turned = ("--eye", REF_EYE, "--target", "1,1,-1")
    stats = warp(
        gl_context, banded / "layers.npz", tmp_path / "warp_banded", *turned,
        "--fov", "60", "--width", "64", "--height", "36",
    )  # fmt: skip
    # 64x36 with a 0.25 band: 8 and 4.5 -> 5 whole pixels a side (grids stay aligned)
    assert stats["reference"]["width"] == 80 and stats["reference"]["height"] == 46
    assert picture(tmp_path / "warp_banded" / "warped.png").shape == (36, 64, 3)
    plain = warp(gl_context, reference / "layers.npz", tmp_path / "warp_plain", *turned)
    assert plain["coverage"] < 1.0  # the turn looks past the reference's edge ...
    assert stats["coverage"] == 1.0  # ... which the guard band covers


@pytest.fixture(scope="module")
def damaged_files(reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("damaged")
    data = (reference / "layers.npz").read_bytes()
    (folder / "truncated.npz").write_bytes(data[: len(data) // 3])
    (folder / "text.npz").write_text("not an archive\n")
    (folder / "layers.json").write_text('{"diffuse_color": [0.5, 0.5, 0.5]}\n')
    shutil.copy(reference / "layers.npz", folder / "layers.npz")
    return folder


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--layers", "{dir}/nowhere.npz"], "nowhere.npz: not a readable layers.npz"),
        (["--layers", "{dir}/truncated.npz"], "truncated.npz: not a readable layers.npz"),
        (["--layers", "{dir}/text.npz"], "text.npz: not a layers.npz (that is a zip archive"),
        (["--layers", "{dir}/layers.json"], "layers.json: not a layers.npz (that is a zip"),
        (["--eye", "1,2"], "argument --eye: expected 3 finite numbers"),
        (["--target", "0,5,9"], "camera: eye and target must differ"),
        (["--threshold", "0"], "settings: --threshold must be in (0, pi)"),
        (["--steps", "2000"], "settings: --steps must be in 0..1000"),
        (["--width", "-5"], "rwarp warp: error: --width must be in 1..8192, got -5"),
        (["--method", "sideways"], "argument --method: invalid choice: 'sideways'"),
        (["--fov", "200"], "camera: fov_y_deg must be in (0, 179)"),
    ],
)
def test_bad_input_gives_one_line_errors(
    damaged_files: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "out"
    base = ["--layers", str(damaged_files / "layers.npz"), "--eye", REF_EYE, "--target", "0,1,-1"]
    result = run_cli(
        "warp", *base, *(arg.format(dir=damaged_files) for arg in args), "--out", str(out)
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert message in result.stderr
    assert "allow_pickle" not in result.stderr  # numpy's hint is unsafe advice
    assert not out.exists()  # checked before anything is written


def test_the_warp_options_are_the_tunable_settings_fields() -> None:
    # Every WarpSettings field that has help text is an option of `rwarp warp` (apart from
    # the two-reference blend, an option of the stream's `rwarp view`), with its default.
    from rwarp.cli import build_parser
    from rwarp.client.warp_settings import WARP_OPTION_NAMES, WarpSettings

    needed = ["warp", "--layers", "l.npz", "--eye", "0,0,1", "--target", "0,0,0", "--out", "o"]
    args = vars(build_parser().parse_args(needed))
    assert set(WARP_OPTION_NAMES) - set(args) == {"references"}
    for name in set(WARP_OPTION_NAMES) & set(args):
        assert args[name] == getattr(WarpSettings(), name), name
    assert args["bounded"] is False


def test_a_glass_scene_warps_its_refraction_layer(
    gl_context: moderngl.Context, tmp_path: Path
) -> None:
    """`rwarp render` of a scene with glass keeps the lossless packed frame beside the float
    layers (the refraction layer exists only as its words): `rwarp warp` warps the light
    through the glass, which beats keeping it on the surface against a fresh raytrace."""
    from rwarp.common.camera import Camera
    from rwarp.common.layers import load_npz
    from rwarp.harness.metrics import psnr
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer

    eye, target, moved = "3.2,1.6,5.0", "0.8,1.2,0", "3.5,1.6,4.8"  # 5 % + a turn
    out = tmp_path / "glass"
    run_in_process(
        gl_context,
        *("render", "--scene", "glass", "--width", "160", "--height", "90"),
        *("--eye", eye, "--target", target, "--guard-band", "0", "--out", str(out)),
    )
    layers = load_npz(out / "layers.npz")
    frame = layers.packed_frame()
    assert frame is not None and frame.glass is not None and "exit_distance" in frame.planes
    scene = builtin_scene("glass")
    display = Camera.look_at(
        np.array([3.5, 1.6, 4.8]), np.array([0.8, 1.2, 0.0]), fov_y_deg=scene.camera.fov_y_deg
    )
    truth = Raytracer(scene, gl_context).render(display, 160, 90, "off")
    glass_ids = [i for i, o in enumerate(scene.objects) if o.material.transmission > 0]
    on_glass = np.isin(truth.object_id, glass_ids)
    assert on_glass.mean() > 0.05
    scores = {}
    for method in ("diffuse", "full"):
        warp(gl_context, out / "layers.npz", tmp_path / method, "--eye", moved, "--target",
             target, "--method", method)  # fmt: skip
        shown = picture(tmp_path / method / "warped.png").astype(np.float64) / 255.0
        want = np.round(np.clip(truth.final, 0.0, 1.0) * 255.0) / 255.0  # as the PNGs are
        scores[method] = psnr(shown, want, on_glass)
    assert scores["full"] > scores["diffuse"] + 1.0, scores
