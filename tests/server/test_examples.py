"""The example scene the repository ships: what ``docs/scenes.md`` shows is the file, and it
loads and renders as written (its mesh and environment are in ``examples/``)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from rwarp.common.scene import Mesh
from rwarp.server.scene_loader import load_scene_file

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "spot.json"


def test_the_docs_show_the_example_file() -> None:
    text = (REPO / "docs" / "scenes.md").read_text()
    shown = re.search(r"```json\n(.*?)```", text, re.S)
    assert shown is not None
    assert json.loads(shown.group(1)) == json.loads(EXAMPLE.read_text())


def test_the_example_loads_its_mesh_and_environment() -> None:
    scene = load_scene_file(EXAMPLE)
    (mesh,) = [item for item in scene.objects if isinstance(item, Mesh)]
    assert mesh.faces.shape[0] == 5856  # Spot, triangulated (examples/ASSETS.md)
    image = scene.environment.image
    assert image.shape == (512, 1024, 3)
    assert np.isfinite(image).all() and image.max() > 100  # the studio's lamps, linear HDR


def test_the_documented_render_command_runs(tmp_path: Path) -> None:
    out = tmp_path / "spot"
    command = ["render", "--scene", str(EXAMPLE), "--width", "64", "--height", "36"]
    result = subprocess.run(
        [sys.executable, "-m", "rwarp", *command, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert (out / "layers.npz").is_file() and (out / "final.png").is_file()


def test_the_glass_example_is_glass_on_a_closed_mesh_and_renders(tmp_path: Path) -> None:
    scene = load_scene_file(REPO / "examples" / "glass.json")
    glass = [item for item in scene.objects if item.material.transmission > 0]
    assert len(glass) == 3 and {item.material.ior for item in glass} == {1.5, 1.33}
    assert any(isinstance(item, Mesh) for item in glass)  # Spot is closed once merged
    out = tmp_path / "glass"
    command = ["render", "--scene", str(REPO / "examples" / "glass.json"), "--width", "64"]
    result = subprocess.run(
        [sys.executable, "-m", "rwarp", *command, "--height", "36", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert (REPO / "docs" / "images" / "glass_warp.png").is_file()  # README's figure
