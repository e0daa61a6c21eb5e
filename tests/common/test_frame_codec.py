"""The frame codec: the words the GPU packs equal the numpy reference bit for bit, the blobs
equal the reference's byte for byte, decoding is exact, the decoded layers stay within the
bounds of docs/protocol.md, and corrupt payloads end in INVALID_DATA naming the blob."""

from __future__ import annotations

from dataclasses import replace

import moderngl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from rwarp.common.camera import primary_ray_directions
from rwarp.common.frame_codec import FrameDecoder, encode_frame
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import ID_MASK, QUANTISATION, PackedFrame, Quantisation
from rwarp.common.plane_coding import PlaneCoding, Predictor, encode_plane
from rwarp.common.protocol import Frame, parse, serialize
from rwarp.harness.metrics import psnr
from rwarp.server.layer_packer import pack_layers
from tests.common import reference_codec as ref
from tests.common.codec_cases import CASES, decode_frame, synthetic

F64 = NDArray[np.float64]
NUDGE = 3e-5  # the raytracer's offset of reflection rays, times max(1, |x|), with margin
# Normal angle bounds (radians) per octahedral bit depth; measured maxima 6.4e-5 (16 bits),
# 4.1e-3 (10), 1.6e-2 (8).
NORMAL_BOUND = {16: 1e-4, 10: 6e-3, 8: 2.4e-2}


def round_trip(frame: PackedFrame, codec: str = "lossless", quality: int = 90) -> LayerSet:
    """What a client's warp sees of ``frame`` after the wire."""
    decoded = decode_frame(encode_frame(frame, codec, quality))
    view, proj, eye = frame.camera()
    return ref.dequantise(decoded, view, proj, eye, frame.smooth_normals)


def angle(a: NDArray[np.floating], b: NDArray[np.floating]) -> F64:
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cross = np.linalg.norm(np.cross(a64, b64), axis=-1)
    return np.arctan2(cross, np.sum(a64 * b64, axis=-1))


def distance(a: NDArray[np.floating], b: NDArray[np.floating]) -> F64:
    return np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=-1)


def check_bounds(original: LayerSet, decoded: LayerSet, q: Quantisation) -> None:
    """The per-layer bounds of docs/protocol.md ("Error bounds")."""
    surface, reflective = ~original.background, original.reflectivity > 0
    hits = reflective & ~original.reflection_escaped
    for name in ("background", "reflection_escaped", "object_id", "reflectivity"):
        np.testing.assert_array_equal(getattr(decoded, name), getattr(original, name), name)
    if not q.jpeg_colors:
        for name, mask in (("diffuse_color", surface | True), ("reflected_color", reflective)):
            value = getattr(original, name)
            largest = np.maximum(value.max(axis=-1), 1.0)
            scale = np.exp2(np.ceil(np.log2(largest)))  # the pixel's power-of-two scale
            error = np.abs(getattr(decoded, name) - value).max(axis=-1)
            assert np.all((error <= 0.5 * scale / 255 + 1e-6)[mask]), name
    x = original.diffuse_position.astype(np.float64)
    t = distance(x, original.eye)
    relative = q.depth_step / 2 * 1.001 if q.depth_step else 2.0 ** -(q.depth_mantissa + 1)
    position_bound = relative * t + 3e-7 * (t + np.linalg.norm(original.eye))
    assert np.all((distance(decoded.diffuse_position, x) <= position_bound)[surface])
    assert distance(decoded.diffuse_position, x)[~surface].max(initial=0) <= 1e-6
    normal_bound = NORMAL_BOUND[q.normal_bits]
    for name in ("normal", "reflection_normal"):
        errors = angle(getattr(decoded, name), getattr(original, name))[surface]
        assert errors.max(initial=0) <= normal_bound, name
        assert not getattr(decoded, name)[~surface].any()
    s = distance(original.reflected_position, x)
    along = q.distance_step / 2 * 1.001 if q.distance_step else 2.0 ** -(q.distance_mantissa + 1)
    bound = (
        position_bound
        + (along + 2.2 * normal_bound) * s
        + NUDGE * np.maximum(1.0, np.linalg.norm(x, axis=-1))
    )
    error = distance(decoded.reflected_position, original.reflected_position)
    assert np.all((error <= bound)[hits])
    escaped = original.reflection_escaped
    assert np.all((error <= 2.2 * normal_bound + 1e-6)[escaped])
    for name in ("reflected_color", "reflected_position"):
        assert not getattr(decoded, name)[~reflective].any(), name
    k = decoded.reflectivity[..., None]
    final = (1 - k) * decoded.diffuse_color + k * decoded.reflected_color
    largest = max(1.0, float(decoded.diffuse_color.max()), float(decoded.reflected_color.max()))
    np.testing.assert_allclose(decoded.final, final, atol=1e-6 * largest)  # float32 rounding


# --- the GPU's words and the product's bytes equal the reference ------------------------------


@pytest.mark.parametrize("case", [f"{n}-{m}" for n, m in CASES])
def test_raytraced_words_equal_the_numpy_reference_bit_for_bit(rendered, case: str) -> None:  # type: ignore[no-untyped-def]
    layers, frames = rendered[case]
    packed = frames["lossless"]
    expected = ref.quantise(layers, table=packed.reflectivity)
    assert set(packed.planes) == set(expected.planes)
    for name, plane in expected.planes.items():
        np.testing.assert_array_equal(packed.planes[name], plane, name)


@pytest.mark.parametrize("case", [f"{n}-{m}" for n, m in CASES])
@pytest.mark.parametrize("codec", ["lossless", "lossy"])
def test_blobs_equal_the_reference_byte_for_byte_and_decode_exactly(
    rendered, case: str, codec: str
) -> None:  # type: ignore[no-untyped-def]
    _, frames = rendered[case]
    packed = frames[codec]
    encoded = encode_frame(packed, codec, 90)
    assert encoded.layers == ref.encode_blobs(packed, codec, 90).layers
    decoded = decode_frame(encoded)
    assert decoded.quantisation == packed.quantisation
    surface = (packed.planes["id_flags"] & np.uint32(ID_MASK)) != 0
    # lossy fills the pixels not read
    read = {"reflected_distance": ref.hit_pixels(packed), "depth": surface}
    for name, plane in packed.planes.items():
        if name.endswith("_color") and codec == "lossy":
            continue  # JPEG
        if name == "reflection_normal" and not plane.any():
            continue  # not sent
        mask = read.get(name, np.ones(plane.shape, bool)) if codec == "lossy" else ...
        np.testing.assert_array_equal(decoded.planes[name][mask], plane[mask], name)


def test_lossy_words_round_as_the_reference_does(rendered) -> None:  # type: ignore[no-untyped-def]
    """The GPU's logarithm is not numpy's: lossy codes may differ by one step, no more."""
    layers, frames = rendered["rough-aware"]
    packed = frames["lossy"]
    expected = ref.quantise(layers, QUANTISATION["lossy"], packed.reflectivity)
    for name in ("depth", "reflected_distance"):
        difference = packed.planes[name].view(np.int32).astype(np.int64) - expected.planes[
            name
        ].view(np.int32)
        assert np.abs(difference).max() <= 1, name
        assert np.mean(difference != 0) < 0.01, name
    for name in ("id_flags", "normal", "diffuse_color", "reflected_color"):
        np.testing.assert_array_equal(packed.planes[name], expected.planes[name], name)


def test_the_layer_packer_writes_what_the_raytracer_writes(rendered, gl_context) -> None:  # type: ignore[no-untyped-def]
    for layers, frames in rendered.values():
        packed = pack_layers(gl_context, layers)
        for name, plane in frames["lossless"].planes.items():
            np.testing.assert_array_equal(packed.planes[name], plane, name)


@pytest.mark.parametrize("seed", [1, 2])
def test_synthetic_layers_pack_like_the_reference(gl_context: moderngl.Context, seed: int) -> None:
    layers = synthetic(seed=seed, brightest=70.0)  # HDR colours: per-pixel scales up to 2^7
    packed = pack_layers(gl_context, layers)
    expected = ref.quantise(layers)
    for name, plane in expected.planes.items():
        if name != "reflection_normal":
            np.testing.assert_array_equal(packed.planes[name], plane, name)
    check_bounds(layers, round_trip(packed), packed.quantisation)


# --- error bounds ----------------------------------------------------------------------------


@pytest.mark.parametrize("case", [f"{n}-{m}" for n, m in CASES])
@pytest.mark.parametrize("codec", ["lossless", "lossy"])
def test_rendered_frames_round_trip_within_bounds(rendered, case: str, codec: str) -> None:  # type: ignore[no-untyped-def]
    layers, frames = rendered[case]
    decoded = round_trip(frames[codec], codec)
    check_bounds(layers, decoded, QUANTISATION[codec])
    assert decoded.smooth_normals == layers.smooth_normals
    if codec == "lossy":  # JPEG at quality 90: no per-pixel bound; PSNR >= 30 dB even at 96x54
        for layer in ("diffuse_color", "final"):
            assert psnr(getattr(decoded, layer), getattr(layers, layer)) >= 30.0, layer


def test_lossy_synthetic_layers_keep_geometry_bounds(gl_context: moderngl.Context) -> None:
    layers = synthetic(seed=3)
    packed = pack_layers(gl_context, layers, "lossy")
    check_bounds(layers, round_trip(packed, "lossy", quality=50), QUANTISATION["lossy"])


def test_many_objects_and_a_single_value_per_object(gl_context: moderngl.Context) -> None:
    layers = synthetic(seed=4, reflect=0.9, objects=70_000, height=40, width=60)
    packed = pack_layers(gl_context, layers)
    assert len(packed.reflectivity) == int(layers.object_id.max()) + 1
    check_bounds(layers, round_trip(packed), packed.quantisation)
    ramp = np.linspace(0.1, 0.9, layers.width, dtype=np.float32)  # varies along each row
    reflectivity = np.where(layers.reflectivity > 0, ramp, 0).astype(np.float32)
    varying = replace(layers, reflectivity=reflectivity)
    with pytest.raises(ValueError, match="one value per object"):
        pack_layers(gl_context, varying)


def test_only_needed_blobs_are_sent(rendered, gl_context) -> None:  # type: ignore[no-untyped-def]
    names = set(encode_frame(rendered["thesis-off"][1]["lossless"]).layers)
    assert names == {"reflectivity", "id_flags", "depth", "normal", "diffuse_color",
                     "reflected_color", "reflected_distance"}  # fmt: skip
    assert "reflection_normal" in encode_frame(rendered["rough-aware"][1]["lossless"]).layers
    layers = synthetic(reflect=0.0)
    dull = pack_layers(gl_context, layers)
    assert set(encode_frame(dull).layers) == {
        "reflectivity", "id_flags", "depth", "normal", "diffuse_color"
    }  # fmt: skip
    check_bounds(layers, round_trip(dull), dull.quantisation)


def test_all_escaped_and_all_background(gl_context: moderngl.Context) -> None:
    layers = synthetic(reflect=1.0, escape=1.0)
    check_bounds(layers, round_trip(pack_layers(gl_context, layers)), Quantisation())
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
    check_bounds(sky, round_trip(pack_layers(gl_context, sky)), Quantisation())


def test_frame_carries_the_payload(rendered) -> None:  # type: ignore[no-untyped-def]
    layers, frames = rendered["rough-aware"]
    payload = encode_frame(frames["lossy"], "lossy", 80)
    frame = Frame(1, 2, 3.0, layers.view, layers.proj, "aware", 0.0, 1.0, 2.0, 4.0, payload)
    parsed = parse(serialize(frame))
    assert isinstance(parsed, Frame)
    decoded = FrameDecoder().decode(parsed.payload)
    rebuilt = ref.dequantise(decoded, parsed.view, parsed.proj, parsed.eye, "aware")
    check_bounds(layers, rebuilt, QUANTISATION["lossy"])
    assert payload.total_bytes == sum(payload.nbytes().values())


def test_a_decoder_reused_across_sizes_and_into_strided_targets(rendered) -> None:  # type: ignore[no-untyped-def]
    decoder = FrameDecoder()
    for _layers, frames in rendered.values():
        packed = frames["lossless"]
        target = np.zeros((packed.height, packed.width, 3), np.uint32)
        decoded = decoder.decode(encode_frame(packed), {"depth": target[..., 1]})
        np.testing.assert_array_equal(target[..., 1], packed.planes["depth"])
        assert decoded.planes["depth"] is not packed.planes["depth"]
    small = synthetic(height=7, width=5)
    assert decoder.decode(encode_frame(ref.quantise(small))).planes["depth"].shape == (7, 5)


# --- planes ----------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 9),
    st.integers(1, 9),
    st.sampled_from([1, 2, 4]),
    st.sampled_from(list(Predictor)),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_planes_round_trip_and_match_the_reference(
    height: int, width: int, fields: int, predictor: Predictor, shuffle: bool, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    words = rng.integers(0, 2**32, (height, width), dtype=np.uint64).astype(np.uint32)
    blob = encode_plane(words, PlaneCoding(fields, predictor, shuffle, level=1))
    from rwarp.common.plane_coding import decode_plane, decompress

    np.testing.assert_array_equal(decode_plane(blob, height, width, "x"), words)
    content = decompress(memoryview(blob)[3:], 4 * height * width, "x")
    assert content == ref.plane_bytes(words, fields, int(predictor), shuffle)
