"""Layer codecs: round trips within the bounds of docs/protocol.md, exact masks and ids,
only the blobs a frame needs, and clear errors for corrupt payloads."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import moderngl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from common.camera import Camera, primary_ray_directions
from common.codecs import CODEC_PARAMETERS, EncodedLayers, decode_layers, encode_layers
from common.layers import LayerSet
from common.metrics import psnr
from common.protocol import CloseCode, Frame, ProtocolError, parse, serialize
from server.builtin_scenes import builtin_scene
from server.raytracer import Raytracer

F64 = NDArray[np.float64]
NUDGE = 3e-5  # the raytracer's offset of reflection rays, times max(1, |x|), with margin
# Normal angle bounds (radians) per octahedral bit depth; the measured maxima are 6.4e-5
# (16 bits), 1.0e-3 (12), 4.1e-3 (10) and 1.6e-2 (8).
NORMAL_BOUND = {16: 1e-4, 12: 1.5e-3, 10: 6e-3, 8: 2.5e-2}


@pytest.fixture(scope="module")
def rendered(gl_context: moderngl.Context) -> dict[str, LayerSet]:
    layers = {}
    for name, mode in (("thesis", "off"), ("rough", "aware"), ("rough", "thesis")):
        scene = builtin_scene(name)
        tracer = Raytracer(scene, gl_context)
        layers[f"{name}-{mode}"] = tracer.render(scene.camera, 96, 54, mode)
        tracer.release()
    return layers


def synthetic(
    height: int = 20,
    width: int = 28,
    seed: int = 1,
    reflect: float = 0.5,
    levels: int = 4,
    escape: float = 0.3,
) -> LayerSet:
    """Layers that keep the conventions of common.layers, with random content."""
    rng = np.random.default_rng(seed)
    camera = Camera(eye=np.array([0.5, 1.5, 4.0]), target=np.array([0.0, 0.5, 0.0]))
    view, proj = camera.view(), camera.proj(width / height)
    d = primary_ray_directions(view, proj, width, height)
    background = rng.random((height, width)) < 0.2
    t = rng.uniform(0.5, 40.0, (height, width))
    x = camera.eye + t[..., None] * d
    n = rng.normal(size=(height, width, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n *= -np.sign(np.sum(n * d, axis=-1, keepdims=True))  # facing the viewer
    palette = np.linspace(0.0, 1.0, levels, dtype=np.float32)
    k = np.where(rng.random((height, width)) < reflect, rng.choice(palette[1:], (height, width)), 0)
    k = np.where(background, 0.0, k).astype(np.float32)
    reflective = k > 0
    escaped = reflective & (rng.random((height, width)) < escape)
    r = d - 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n
    s = rng.uniform(1e-3, 20.0, (height, width))
    reflected = np.where(escaped[..., None], r, x + s[..., None] * r)
    reflected = np.where(reflective[..., None], reflected, 0.0)
    diffuse = rng.uniform(0.0, 1.3, (height, width, 3)).astype(np.float32)
    reflected_color = np.where(reflective[..., None], rng.uniform(0, 1, (height, width, 3)), 0)
    object_id = np.where(background, -1, rng.integers(0, 300, (height, width)))
    return LayerSet(
        diffuse_color=diffuse,
        diffuse_position=np.where(background[..., None], d, x).astype(np.float32),
        normal=np.where(background[..., None], 0.0, n).astype(np.float32),
        reflection_normal=np.where(background[..., None], 0.0, n).astype(np.float32),
        reflected_color=reflected_color.astype(np.float32),
        reflected_position=reflected.astype(np.float32),
        reflectivity=k,
        object_id=object_id.astype(np.int32),
        background=background,
        reflection_escaped=escaped,
        final=((1 - k[..., None]) * diffuse + k[..., None] * reflected_color).astype(np.float32),
        view=view,
        proj=proj,
        eye=camera.eye,
    )


def round_trip(layers: LayerSet, codec: str = "lossless", quality: int = 90) -> LayerSet:
    encoded = encode_layers(layers, codec, quality)
    return decode_layers(encoded, layers.view, layers.proj, layers.eye, layers.smooth_normals)


def angle(a: NDArray[np.floating], b: NDArray[np.floating]) -> F64:
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cross = np.linalg.norm(np.cross(a64, b64), axis=-1)
    return np.arctan2(cross, np.sum(a64 * b64, axis=-1))


def distance(a: NDArray[np.floating], b: NDArray[np.floating]) -> F64:
    return np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=-1)


def check_bounds(original: LayerSet, decoded: LayerSet, codec: str) -> None:
    """The per-layer bounds of docs/protocol.md."""
    params = CODEC_PARAMETERS[codec]
    surface, reflective = ~original.background, original.reflectivity > 0
    hits = reflective & ~original.reflection_escaped
    for name in ("background", "reflection_escaped", "object_id", "reflectivity"):
        np.testing.assert_array_equal(getattr(decoded, name), getattr(original, name), name)
    if not params.image_colors:
        for name, mask in (("diffuse_color", surface | True), ("reflected_color", reflective)):
            scale = max(1.0, float(getattr(original, name)[mask].max(initial=0)))
            error = np.abs(getattr(decoded, name) - getattr(original, name))
            assert error.max() <= 0.5 * scale / 255 + 1e-6, name
    x = original.diffuse_position.astype(np.float64)
    t = distance(x, original.eye)
    depth_error = (params.depth_step or 0.0) / 2 * 1.001
    position_bound = depth_error * t + 1e-6 * (t + np.linalg.norm(original.eye))
    assert np.all((distance(decoded.diffuse_position, x) <= position_bound)[surface])
    assert distance(decoded.diffuse_position, x)[~surface].max(initial=0) <= 1e-6
    normal_bound = NORMAL_BOUND[params.normal_bits]
    for name in ("normal", "reflection_normal"):
        assert (
            angle(getattr(decoded, name), getattr(original, name))[surface].max(initial=0)
            <= normal_bound
        )
        assert not getattr(decoded, name)[~surface].any()
    s = distance(original.reflected_position, x)
    relative = (params.distance_step or 0.0) / 2 * 1.001 + 2.2 * normal_bound
    bound = position_bound + relative * s + NUDGE * np.maximum(1.0, np.linalg.norm(x, axis=-1))
    error = distance(decoded.reflected_position, original.reflected_position)
    assert np.all((error <= bound)[hits])
    escaped = original.reflection_escaped
    assert np.all((error <= 2.2 * normal_bound + 1e-6)[escaped])
    for name in ("reflected_color", "reflected_position"):
        assert not getattr(decoded, name)[~reflective].any(), name
    k = decoded.reflectivity[..., None]
    final = (1 - k) * decoded.diffuse_color + k * decoded.reflected_color
    np.testing.assert_allclose(decoded.final, final, atol=1e-6)


@pytest.mark.parametrize("name", ["thesis-off", "rough-aware", "rough-thesis"])
@pytest.mark.parametrize("codec", ["lossless", "lossy"])
def test_rendered_layers_round_trip_within_bounds(
    rendered: dict[str, LayerSet], name: str, codec: str
) -> None:
    layers = rendered[name]
    decoded = round_trip(layers, codec)
    check_bounds(layers, decoded, codec)
    assert decoded.smooth_normals == layers.smooth_normals
    if codec == "lossy":  # JPEG at quality 90: no per-pixel bound; PSNR >= 30 dB even at 96x54
        for layer in ("diffuse_color", "final"):
            assert psnr(getattr(decoded, layer), getattr(layers, layer)) >= 30.0, layer


@pytest.mark.parametrize("seed", [1, 2])
def test_synthetic_layers_round_trip_losslessly(seed: int) -> None:
    layers = synthetic(seed=seed)
    check_bounds(layers, round_trip(layers), "lossless")


def test_lossy_synthetic_layers_keep_geometry_bounds() -> None:
    layers = synthetic(seed=3)
    check_bounds(layers, round_trip(layers, "lossy", quality=50), "lossy")


def test_many_reflectivities_and_large_ids() -> None:
    layers = synthetic(seed=4, reflect=0.9, levels=2000)
    encoded = encode_layers(layers)
    assert encoded.layers["reflectivity"][0] == 4  # FIXED16: more than 256 distinct values
    assert encoded.layers["object_id"][1] == 2  # ids up to 300 need 16 bits
    decoded = round_trip(layers)
    assert np.abs(decoded.reflectivity - layers.reflectivity).max() <= 0.5 / 65535 + 1e-7
    np.testing.assert_array_equal(decoded.reflectivity > 0, layers.reflectivity > 0)
    np.testing.assert_array_equal(decoded.object_id, layers.object_id)


def test_only_needed_blobs_are_sent(rendered: dict[str, LayerSet]) -> None:
    names = set(encode_layers(rendered["thesis-off"]).layers)
    assert "final" not in names and "reflection_normal" not in names
    assert {"reflected_color", "reflection_escaped", "reflected_distance"} <= names
    assert "reflection_normal" in encode_layers(rendered["rough-aware"]).layers
    layers = synthetic(reflect=0.0)
    assert not layers.reflectivity.any()
    dull = encode_layers(layers)
    assert set(dull.layers) == {
        "background", "object_id", "reflectivity", "diffuse_color", "depth", "normal"
    }  # fmt: skip
    check_bounds(layers, round_trip(layers), "lossless")


def test_all_escaped() -> None:
    layers = synthetic(reflect=1.0, escape=1.0)
    assert "reflected_distance" not in encode_layers(layers).layers
    check_bounds(layers, round_trip(layers), "lossless")


def test_all_background() -> None:
    layers = synthetic()
    d = primary_ray_directions(layers.view, layers.proj, layers.width, layers.height)
    zeros = np.zeros_like(layers.normal)
    sky = replace(
        layers,
        background=np.ones_like(layers.background),
        object_id=np.full_like(layers.object_id, -1),
        reflectivity=np.zeros_like(layers.reflectivity),
        reflection_escaped=np.zeros_like(layers.background),
        normal=zeros,
        reflection_normal=zeros,
        reflected_color=zeros,
        reflected_position=zeros,
        diffuse_position=d.astype(np.float32),
    )
    check_bounds(sky, round_trip(sky), "lossless")


def test_frame_carries_the_payload(rendered: dict[str, LayerSet]) -> None:
    layers = rendered["rough-aware"]
    payload = encode_layers(layers, "lossy", 80)
    frame = Frame(
        1, 2, 3.0, layers.view, layers.proj, layers.eye, "aware", 0.0, 1.0, 2.0, 4.0, payload
    )
    parsed = parse(serialize(frame))
    assert isinstance(parsed, Frame)
    decoded = decode_layers(parsed.payload, parsed.view, parsed.proj, parsed.eye, "aware")
    check_bounds(layers, decoded, "lossy")
    assert payload.total_bytes == sum(payload.nbytes().values())


Corruption = Callable[[dict[str, bytes]], None]


def _truncate(name: str, keep: int) -> Corruption:
    def corrupt(blobs: dict[str, bytes]) -> None:
        blobs[name] = blobs[name][:keep]

    return corrupt


def _flip(name: str, index: int) -> Corruption:
    def corrupt(blobs: dict[str, bytes]) -> None:
        blob = bytearray(blobs[name])
        blob[index % len(blob)] ^= 0x5A
        blobs[name] = bytes(blob)

    return corrupt


CORRUPTIONS: dict[str, Corruption] = {
    **{f"truncated {n}": _truncate(n, -3) for n in ("depth", "normal", "reflected_distance")},
    **{f"header of {n}": _truncate(n, 1) for n in ("diffuse_color", "reflectivity", "object_id")},
    "empty background": _truncate("background", 0),
    "format byte": _flip("depth", 0),
    "grid item size": _flip("normal", 2),
    "zstd body": _flip("reflected_distance", 20),
    "jpeg body": _flip("diffuse_color", 200),
    "missing depth": lambda blobs: blobs.pop("depth") and None,
    "missing escaped": lambda blobs: blobs.pop("reflection_escaped") and None,
    "unknown blob": lambda blobs: blobs.update(final=b"\x00"),
    "swapped": lambda blobs: blobs.update(depth=blobs["normal"]),
}


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_corrupt_payloads_raise_invalid_data(
    rendered: dict[str, LayerSet], corruption: str
) -> None:
    layers = rendered["thesis-off"]
    codec = "lossy" if "jpeg" in corruption else "lossless"
    blobs = dict(encode_layers(layers, codec).layers)
    CORRUPTIONS[corruption](blobs)
    encoded = EncodedLayers(layers.width, layers.height, codec, blobs)
    with pytest.raises(ProtocolError, match=r"^payload\.?\w*") as info:
        decode_layers(encoded, layers.view, layers.proj, layers.eye, "off")
    assert info.value.close_code == CloseCode.INVALID_DATA
    assert "\n" not in str(info.value)


def test_wrong_size_payload_is_invalid(rendered: dict[str, LayerSet]) -> None:
    layers = rendered["thesis-off"]
    encoded = encode_layers(layers)
    smaller = EncodedLayers(layers.width - 1, layers.height, "lossless", encoded.layers)
    with pytest.raises(ProtocolError, match=r"payload\.background"):
        decode_layers(smaller, layers.view, layers.proj, layers.eye, "off")


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["background", "object_id", "reflectivity", "depth", "normal"]),
    st.integers(0, 10_000),
    st.integers(1, 255),
)
def test_mutated_blobs_raise_only_protocol_errors(name: str, index: int, value: int) -> None:
    layers = synthetic(seed=5)
    blobs = dict(encode_layers(layers).layers)
    blob = bytearray(blobs[name])
    blob[index % len(blob)] ^= value
    blobs[name] = bytes(blob[: len(blob) - index % 3])
    try:
        decode_layers(
            EncodedLayers(28, 20, "lossless", blobs), layers.view, layers.proj, layers.eye, "off"
        )
    except ProtocolError as error:
        assert error.close_code == CloseCode.INVALID_DATA
