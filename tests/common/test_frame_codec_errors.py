"""Corrupt payloads end in INVALID_DATA naming the blob, and only ever in a ProtocolError."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from rwarp.common.codec_format import EncodedLayers
from rwarp.common.frame_codec import encode_frame
from rwarp.common.packed_frame import TRANSMISSIVE_BIT
from rwarp.common.plane_coding import PlaneCoding, Predictor, encode_plane
from rwarp.common.protocol import CloseCode, ProtocolError
from tests.common import reference_codec as ref
from tests.common.codec_cases import (
    GLASS_FLAG_DAMAGE,
    Corruption,
    damage_glass_flags,
    decode_frame,
    flip,
    synthetic,
    truncate,
)

# --- corrupt payloads ------------------------------------------------------------------------


def _plane(name: str, words: Callable[[NDArray[np.uint32]], NDArray[np.uint32]]) -> Corruption:
    """Replace a plane by other (well-compressed) words, keeping its blob header."""

    def corrupt(blobs: dict[str, bytes]) -> None:
        header_size = {"id_flags": 1, "depth": 2, "reflected_distance": 2, "diffuse_color": 2}[name]
        decoded = decode_frame(EncodedLayers(96, 54, "lossless", blobs)).planes[name]
        coding = PlaneCoding(1, Predictor.NONE, shuffle=True, level=1)
        blobs[name] = blobs[name][:header_size] + encode_plane(words(decoded), coding)

    return corrupt


CORRUPTIONS: dict[str, Corruption] = {
    **{f"truncated {n}": truncate(n, -3) for n in ("depth", "normal", "reflected_distance")},
    **{f"header of {n}": truncate(n, 1) for n in ("diffuse_color", "reflectivity", "id_flags")},
    "oversized depth": lambda blobs: blobs.update(depth=blobs["depth"] + b"\0\0"),
    "format byte": flip("depth", 0),
    "plane header": flip("normal", 3),
    "zstd body": flip("reflected_distance", 20),
    "jpeg body": flip("diffuse_color", 200),
    "missing depth": lambda blobs: blobs.pop("depth") and None,
    "missing reflected colour": lambda blobs: blobs.pop("reflected_color") and None,
    "unknown blob": lambda blobs: blobs.update(final=b"\x00"),
    "swapped": lambda blobs: blobs.update(depth=blobs["normal"]),
    "table out of range": lambda blobs: blobs.update(
        reflectivity=blobs["reflectivity"][:5]
        + np.float32(2.0).tobytes() * ((len(blobs["reflectivity"]) - 5) // 4)
    ),
    "reserved bits": _plane("id_flags", lambda w: w | np.uint32(1 << 26)),
    "ids past the table": _plane("id_flags", lambda w: w + np.uint32(50)),
    "infinite depth": _plane("depth", lambda w: np.full_like(w, 0x7FF00000 >> 3)),
    "huge colour scale": _plane("diffuse_color", lambda w: w | np.uint32(0x7F000000)),
}


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_corrupt_payloads_raise_invalid_data(rendered, corruption: str) -> None:  # type: ignore[no-untyped-def]
    codec = "lossy" if "jpeg" in corruption else "lossless"
    packed = rendered["thesis-off"][1][codec]
    blobs = dict(encode_frame(packed, codec).layers)
    CORRUPTIONS[corruption](blobs)
    encoded = EncodedLayers(packed.width, packed.height, codec, blobs)
    with pytest.raises(ProtocolError, match=r"^payload\.\w+") as info:
        decode_frame(encoded)
    assert info.value.close_code == CloseCode.INVALID_DATA
    assert "\n" not in str(info.value)


def test_wrong_size_payload_is_invalid(rendered) -> None:  # type: ignore[no-untyped-def]
    packed = rendered["thesis-off"][1]["lossless"]
    encoded = encode_frame(packed)
    smaller = EncodedLayers(packed.width - 1, packed.height, "lossless", encoded.layers)
    with pytest.raises(ProtocolError, match=r"payload\.\w+: declares"):
        decode_frame(smaller)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["reflectivity", "id_flags", "depth", "normal", "diffuse_color"]),
    st.integers(0, 10_000),
    st.integers(1, 255),
)
def test_mutated_blobs_raise_only_protocol_errors(name: str, index: int, value: int) -> None:
    blobs = dict(encode_frame(ref.quantise(synthetic(seed=5))).layers)
    blob = bytearray(blobs[name])
    blob[index % len(blob)] ^= value
    blobs[name] = bytes(blob[: len(blob) - index % 3])
    try:
        decode_frame(EncodedLayers(28, 20, "lossless", blobs))
    except ProtocolError as error:
        assert error.close_code == CloseCode.INVALID_DATA


# --- glass: the refraction layer's blobs ------------------------------------------------------


@pytest.fixture(scope="module")
def glass_frames(gl_context):  # type: ignore[no-untyped-def]
    from rwarp.server.builtin_scenes import builtin_scene
    from rwarp.server.raytracer import Raytracer

    scene = builtin_scene("glass")
    tracer = Raytracer(scene, gl_context)
    frames = {
        codec: tracer.render_packed(scene.camera, 96, 54, "off", codec)
        for codec in ("lossless", "lossy")
    }
    tracer.release()
    return frames


def test_a_glass_frame_round_trips(glass_frames) -> None:  # type: ignore[no-untyped-def]
    packed = glass_frames["lossless"]
    decoded = decode_frame(encode_frame(packed))
    assert decoded.glass is not None and np.array_equal(decoded.glass, packed.glass)
    for name, plane in packed.planes.items():
        assert np.array_equal(decoded.planes[name], plane), name


def _glass_table(values: list[float]) -> Corruption:
    def corrupt(blobs: dict[str, bytes]) -> None:
        table = np.frombuffer(blobs["glass"][5:], "<f4").copy()
        table[: len(values)] = values
        blobs["glass"] = blobs["glass"][:5] + table.tobytes()

    return corrupt


# name -> (the blob the refusal must name, the damage)
GLASS_CORRUPTIONS: dict[str, tuple[str, Corruption]] = {
    "missing exit direction": (
        "exit_direction",
        lambda blobs: blobs.pop("exit_direction") and None,
    ),
    "glass planes without the table": (
        "refracted_color",
        lambda blobs: blobs.pop("glass") and None,
    ),
    "ior out of range": ("glass", _glass_table([1.0, 5.0, 0.0])),
    "transmission out of range": ("glass", _glass_table([-0.5])),
    "ior NaN": ("glass", _glass_table([1.0, float("nan"), 0.0])),
    "table of another length": ("glass", truncate("glass", -12)),
    "truncated refracted distance": ("refracted_distance", truncate("refracted_distance", -3)),
    "zstd body of the exit distance": ("exit_distance", flip("exit_distance", 20)),
}


@pytest.mark.parametrize("codec", ["lossless", "lossy"])
@pytest.mark.parametrize("corruption", GLASS_CORRUPTIONS)
def test_corrupt_glass_blobs_raise_invalid_data(glass_frames, corruption: str, codec: str) -> None:  # type: ignore[no-untyped-def]
    packed = glass_frames[codec]
    blobs = dict(encode_frame(packed, codec).layers)
    blob, damage = GLASS_CORRUPTIONS[corruption]
    damage(blobs)
    with pytest.raises(ProtocolError, match=rf"^payload\.{blob}: ") as info:
        decode_frame(EncodedLayers(packed.width, packed.height, codec, blobs))
    assert info.value.close_code == CloseCode.INVALID_DATA


def test_exit_directions_of_other_bits_are_refused(glass_frames) -> None:  # type: ignore[no-untyped-def]
    packed = glass_frames["lossless"]
    blobs = dict(encode_frame(packed).layers)
    blobs["exit_direction"] = blobs["exit_direction"][:1] + b"\x0c" + blobs["exit_direction"][2:]
    with pytest.raises(ProtocolError, match=r"^payload\.exit_direction: "):
        decode_frame(EncodedLayers(packed.width, packed.height, "lossless", blobs))


@pytest.mark.parametrize("codec", ["lossless", "lossy"])
@pytest.mark.parametrize("damage", GLASS_FLAG_DAMAGE)
def test_glass_bits_must_match_the_glass_table(glass_frames, damage: str, codec: str) -> None:  # type: ignore[no-untyped-def]
    packed = glass_frames[codec]
    flags = packed.planes["id_flags"].copy()
    damage_glass_flags(flags, packed.glass, damage)
    damaged = replace(packed, planes={**packed.planes, "id_flags": flags})
    blobs = encode_frame(damaged, codec).layers
    with pytest.raises(ProtocolError, match=r"^payload\.id_flags: ") as info:
        decode_frame(EncodedLayers(packed.width, packed.height, codec, blobs))
    assert info.value.close_code == CloseCode.INVALID_DATA
    decode_frame(encode_frame(packed, codec))  # the frame itself decodes


def test_glass_bits_need_the_glass_table(rendered) -> None:  # type: ignore[no-untyped-def]
    packed = rendered["thesis-off"][1]["lossless"]
    blobs = dict(encode_frame(packed).layers)
    _plane("id_flags", lambda w: w | np.uint32(TRANSMISSIVE_BIT))(blobs)
    with pytest.raises(ProtocolError, match=r"payload\.id_flags: sets glass bits"):
        decode_frame(EncodedLayers(packed.width, packed.height, "lossless", blobs))
