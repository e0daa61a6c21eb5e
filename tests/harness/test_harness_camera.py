"""rwarp harness: the start camera of its paths is the scene file's own camera, each part of it
overridden by --eye, --target and --fov; a bad one is a one-line error."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import moderngl
import numpy as np
import pytest
from PIL import Image

from rwarp.cli import main
from rwarp.common.camera import START_EYE, Camera
from rwarp.common.visualize import color_to_8bit
from rwarp.harness.defaults import HARNESS_SESSION
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.run import run_harness
from rwarp.harness.scoring import parse_methods
from rwarp.harness.settings import HarnessSettings
from rwarp.server.builtin_scenes import load_scene
from rwarp.server.raytracer import Raytracer

EYE, TARGET, FOV = (1.6, 1.3, 2.8), (0.2, 0.5, -0.4), 42.0
SCENE = {
    "camera": {"eye": list(EYE), "target": list(TARGET), "fov_y_deg": FOV},
    "objects": [
        {"type": "quad", "corner": [-4, 0, 4], "edge_u": [8, 0, 0], "edge_v": [0, 0, -8],
         "material": {"albedo": [0.6, 0.6, 0.6]}},
        {"type": "sphere", "center": [0, 0.6, -0.5], "radius": 0.6,
         "material": {"albedo": [0.8, 0.2, 0.2], "reflectivity": 0.5}},
        {"type": "sphere", "center": [1.0, 0.3, 0.4], "radius": 0.3,
         "material": {"albedo": [0.2, 0.4, 0.9]}},
    ],
}  # fmt: skip
WIDTH, HEIGHT = 96, 54


@pytest.fixture
def scene_file(tmp_path: Path) -> Path:
    return write_scene(tmp_path, SCENE["camera"])  # type: ignore[arg-type]


def write_scene(folder: Path, camera: dict[str, object]) -> Path:
    path = folder / "own_camera.json"
    path.write_text(json.dumps({**SCENE, "camera": camera}))
    return path


def run(ctx: moderngl.Context, scene: Path, out: Path, **changes: object) -> dict:
    settings = HarnessSettings(
        methods=tuple(parse_methods("stale")),
        scene=str(scene),
        session=replace(HARNESS_SESSION, width=WIDTH, height=HEIGHT),
        seconds=0.1,
        render_ms=20.0,
        keep_frames=(0,),
        flip=False,
        **changes,  # type: ignore[arg-type]
    )
    return run_harness(settings, NetworkProfile(latency_ms=20.0), out, ctx)


def truth_at(ctx: moderngl.Context, scene: Path, camera: Camera) -> np.ndarray:
    tracer = Raytracer(load_scene(str(scene)), ctx)
    try:
        return color_to_8bit(tracer.render(camera, WIDTH, HEIGHT, "off").final)
    finally:
        tracer.release()


def test_the_paths_start_at_the_scene_files_camera(
    ctx: moderngl.Context, scene_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    summary = run(ctx, scene_file, out)
    assert np.allclose(summary["settings"]["eye"], EYE)
    assert np.allclose(summary["settings"]["target"], TARGET)
    assert summary["settings"]["fov_deg"] == pytest.approx(FOV)
    # Frame 0 is shown at the start camera: its truth is a raytrace from the file's camera.
    shown = np.asarray(Image.open(out / "images" / "frame_00000_truth.png"))
    own = truth_at(ctx, scene_file, Camera.look_at(EYE, TARGET, fov_y_deg=FOV))
    assert np.array_equal(shown, own)
    start = truth_at(ctx, scene_file, HarnessSettings(methods=()).start_camera())
    assert not np.array_equal(shown, start)  # the built-in start camera sees another picture


@pytest.mark.parametrize(
    "option",
    [{"eye": (2.5, 1.0, 1.5)}, {"target": (-0.5, 0.2, 0.3)}, {"fov_deg": 70.0}],
    ids=["eye", "target", "fov"],
)
def test_each_option_replaces_only_its_part_of_the_scene_camera(
    ctx: moderngl.Context, scene_file: Path, tmp_path: Path, option: dict[str, object]
) -> None:
    summary = run(ctx, scene_file, tmp_path / "run", **option)["settings"]
    scene = {"eye": EYE, "target": TARGET, "fov_deg": FOV, **option}
    for key, value in scene.items():
        assert np.allclose(summary[key], value), key


def test_a_camera_looking_straight_down_keeps_its_up(ctx: moderngl.Context, tmp_path: Path) -> None:
    # +Y up cannot look straight down: the scene's own up (-Z) is kept, and frame 0 is what
    # that camera sees (the orbit turns about the vertical with +Y up: strafe, which keeps the
    # start's axes).
    camera = {"eye": [0.2, 6.0, -0.1], "target": [0.2, 0.0, -0.1], "up": [0, 0, -1]}
    scene = write_scene(tmp_path, camera)
    summary = run(ctx, scene, tmp_path / "run", path="strafe")
    assert np.allclose(summary["settings"]["up"], (0.0, 0.0, -1.0))
    shown = np.asarray(Image.open(tmp_path / "run" / "images" / "frame_00000_truth.png"))
    own = load_scene(str(scene)).camera
    assert np.array_equal(shown, truth_at(ctx, scene, own))


def test_a_built_in_scene_keeps_the_start_camera() -> None:
    settings = HarnessSettings(methods=()).at_scene_camera(load_scene("thesis").camera)
    assert np.allclose(settings.eye, START_EYE)
    assert settings.up is None  # +Y
    assert np.array_equal(settings.start_camera().pose, load_scene("thesis").camera.pose)


@pytest.mark.parametrize(
    ("options", "named"),
    [(["--fov", "200"], "fov_y_deg must be in (0, 179)"),
     (["--eye", "0.2,0.5,-0.4"], "eye and target must differ")],
)  # fmt: skip
def test_a_bad_start_camera_is_one_line(
    capsys: pytest.CaptureFixture[str],
    scene_file: Path,
    tmp_path: Path,
    options: list[str],
    named: str,
) -> None:
    args = ["harness", "--scene", str(scene_file), "--out", str(tmp_path / "out"), *options]
    args += ["--seconds", "0.05", "--width", "32", "--height", "18", "--no-flip", "--no-report"]
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert "start camera (--eye, --target, --fov)" in lines[0] and named in lines[0]
