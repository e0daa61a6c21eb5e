"""layers.npz: round trip and clear errors for malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rwarp.common.camera import Camera
from rwarp.common.layers import LayerFormatError, LayerSet, load_npz, packed_arrays, save_npz
from rwarp.common.packed_frame import (
    CORE_PLANES,
    GLASS_COLUMNS,
    GLASS_PLANES,
    ID_MASK,
)
from tests.common.codec_cases import damage_glass_flags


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


def packed_entries(layers: LayerSet) -> dict[str, np.ndarray]:
    """A lossless packed frame's arrays of the layers' size (glass table and planes)."""
    size = (layers.height, layers.width)
    rng = np.random.default_rng(3)
    planes = {
        name: rng.integers(0, 2**32, size, dtype=np.uint64).astype(np.uint32)
        for name in (*CORE_PLANES, *GLASS_PLANES)
    }
    table = np.array([0.0, 0.0, 0.5], np.float32)
    glass = np.zeros((3, len(GLASS_COLUMNS)), np.float32)
    glass[1] = (1.0, 1.5, 0.0)
    return {**planes, "reflectivity": table, "glass": glass}


def test_a_damaged_packed_frame_is_named(tmp_path: Path) -> None:
    layers = small_layers()
    entries = packed_entries(layers)
    entries["exit_distance"] = entries["exit_distance"][:2]
    with pytest.raises(LayerFormatError, match="packed frame: plane exit_distance must be uint32"):
        LayerSet(**{**vars(small_layers()), "packed": entries})
    del entries["exit_distance"]
    with pytest.raises(LayerFormatError, match="needs the plane exit_distance"):
        LayerSet(**{**vars(small_layers()), "packed": entries})
    entries = packed_entries(layers)
    entries["glass"] = entries["glass"].astype(np.float64)
    with pytest.raises(LayerFormatError, match="packed_glass must be a float32 array"):
        LayerSet(**{**vars(small_layers()), "packed": entries})


@pytest.fixture(scope="module")
def glass_layers(gl_context):  # type: ignore[no-untyped-def]
    """The built-in glass room's layers with the packed frame ``rwarp render`` adds."""
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer

    scene = builtin_scene("glass")
    tracer = Raytracer(scene, gl_context)
    layers = tracer.render(scene.camera, 24, 16, "off")
    layers.packed = packed_arrays(tracer.render_packed(scene.camera, 24, 16, "off", "lossless"))
    tracer.release()
    return layers


def damage_packed(packed: dict[str, np.ndarray], damage: str) -> tuple[str, str]:
    """Damage the values (not sizes or types) of ``packed`` in place; the entry a frame decoder
    would refuse, and what its refusal says."""
    flags = packed["id_flags"]
    glass_row = int(np.flatnonzero(packed["glass"][:, 0] > 0)[0])
    on_glass = (flags & np.uint32(ID_MASK)) == glass_row + 1
    if damage == "ior 5":
        packed["glass"][glass_row, 1] = 5.0
        return "glass", "values out of range"
    if damage == "transmission NaN":
        packed["glass"][glass_row, 0] = np.nan
        return "glass", "values out of range"
    if damage == "a reserved bit":
        flags |= np.uint32(1 << 24)
        return "id_flags", "sets reserved bits"
    if damage == "an id past the table":
        flags[0, 0] = ID_MASK
        return "id_flags", "holds object ids beyond"
    if damage == "refractive bit on the background":
        damage_glass_flags(flags, packed["glass"], damage)
        return "id_flags", "refractive"
    assert damage == "exit distance NaN"
    packed["exit_distance"][on_glass] = 0x7FC00000  # a NaN's bits
    return "exit_distance", "not finite"


NPZ_DAMAGE = (
    "ior 5", "transmission NaN", "a reserved bit", "an id past the table",
    "refractive bit on the background", "exit distance NaN",
)  # fmt: skip


def test_a_packed_frame_rides_along_exactly(glass_layers, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Scenes with glass keep their lossless packed frame in layers.npz (the refraction layer
    is only words): it comes back bit for bit, as a frame of the layers' camera."""
    save_npz(tmp_path / "layers.npz", glass_layers)
    loaded = load_npz(tmp_path / "layers.npz")
    assert loaded.packed is not None and set(loaded.packed) == set(glass_layers.packed)
    assert {*CORE_PLANES, *GLASS_PLANES, "reflectivity", "glass"} <= set(loaded.packed)
    for name, array in glass_layers.packed.items():
        np.testing.assert_array_equal(loaded.packed[name], array, name)
    frame = loaded.packed_frame()
    assert frame is not None and frame.glass is not None
    np.testing.assert_array_equal(frame.view, glass_layers.view)
    assert frame.smooth_normals == "off" and frame.width == glass_layers.width
    assert small_layers().packed_frame() is None  # without glass there is none


@pytest.mark.parametrize("damage", NPZ_DAMAGE)
def test_load_npz_checks_the_packed_frame_as_a_decoder(
    glass_layers, tmp_path: Path, damage: str
) -> None:  # type: ignore[no-untyped-def]
    """A packed frame whose words or tables a frame decoder would refuse is refused by
    load_npz, naming the entry (``rwarp warp`` warped such files to NaN before)."""
    save_npz(tmp_path / "good.npz", glass_layers)
    assert load_npz(tmp_path / "good.npz").packed_frame() is not None
    packed = {key: value.copy() for key, value in glass_layers.packed.items()}
    name, says = damage_packed(packed, damage)
    save_npz(tmp_path / "bad.npz", LayerSet(**{**vars(glass_layers), "packed": packed}))
    with pytest.raises(LayerFormatError, match=rf"bad\.npz: packed_{name}: .*{says}"):
        load_npz(tmp_path / "bad.npz")
