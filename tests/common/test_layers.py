"""layers.npz: round trip and clear errors for malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rwarp.common.camera import Camera
from rwarp.common.layers import LayerFormatError, LayerSet, load_npz, save_npz


def small_layers(height: int = 4, width: int = 6) -> LayerSet:
    rng = np.random.default_rng(7)
    camera = Camera.look_at(eye=np.array([0.0, 1.0, 3.0]), target=np.zeros(3))

    def vectors() -> np.ndarray:
        return rng.normal(size=(height, width, 3)).astype(np.float32)

    return LayerSet(
        diffuse_color=vectors(),
        diffuse_position=vectors(),
        normal=vectors(),
        reflection_normal=vectors(),
        reflected_color=vectors(),
        reflected_position=vectors(),
        reflectivity=rng.random((height, width)).astype(np.float32),
        object_id=rng.integers(-1, 3, (height, width)).astype(np.int32),
        background=rng.random((height, width)) > 0.5,
        reflection_escaped=rng.random((height, width)) > 0.5,
        final=vectors(),
        view=camera.view(),
        proj=camera.proj(width / height),
        eye=camera.eye,
        smooth_normals="aware",
    )


def test_round_trip_is_exact(tmp_path: Path) -> None:
    layers = small_layers()
    save_npz(tmp_path / "layers.npz", layers)
    loaded = load_npz(tmp_path / "layers.npz")
    for name in ("diffuse_color", "object_id", "background", "view", "eye", "final"):
        original, restored = getattr(layers, name), getattr(loaded, name)
        assert restored.dtype == original.dtype
        np.testing.assert_array_equal(restored, original)
    assert loaded.smooth_normals == "aware"
    assert (loaded.height, loaded.width) == (4, 6)


def test_missing_layer_is_named(tmp_path: Path) -> None:
    layers = small_layers()
    arrays = {name: getattr(layers, name) for name in ("diffuse_color", "final", "view")}
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(LayerFormatError, match=r"missing layer.*normal"):
        load_npz(tmp_path / "partial.npz")


def test_wrong_dtype_and_shape_are_named(tmp_path: Path) -> None:
    layers = small_layers()
    with pytest.raises(LayerFormatError, match="object_id must be int32"):
        LayerSet(**{**vars(layers), "object_id": layers.object_id.astype(np.float32)})
    with pytest.raises(LayerFormatError, match=r"normal must have shape \(4, 6, 3\)"):
        LayerSet(**{**vars(layers), "normal": layers.normal[:, :5]})
    with pytest.raises(LayerFormatError, match="eye does not match"):
        LayerSet(**{**vars(layers), "eye": layers.eye + 1.0})


def test_not_an_npz_file(tmp_path: Path) -> None:
    path = tmp_path / "layers.npz"
    path.write_text("hello")
    with pytest.raises(LayerFormatError, match=r"not a layers\.npz \(that is a zip archive"):
        load_npz(path)


def test_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "layers.npz"
    save_npz(path, small_layers())
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(LayerFormatError, match=r"not a readable layers\.npz"):
        load_npz(path)
