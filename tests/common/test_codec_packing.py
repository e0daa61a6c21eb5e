"""Pure packing helpers of the codecs (property-based)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from common.codec_packing import (
    column_fill,
    compress,
    decode_grid,
    decompress,
    encode_grid,
    octahedral_decode,
    octahedral_encode,
    pack_bits,
    shuffle_bytes,
    unpack_bits,
    unshuffle_bytes,
    unzigzag,
    zigzag,
)
from common.protocol import CloseCode, ProtocolError
from tests.common.test_codecs import NORMAL_BOUND, angle

unit_vectors = (
    st.tuples(*[st.floats(-1.0, 1.0)] * 3)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 1e-3)
    .map(lambda v: v / np.linalg.norm(v))
)
AXES = np.concatenate([np.eye(3), -np.eye(3)])


@settings(max_examples=200, deadline=None)
@given(st.lists(unit_vectors, min_size=1, max_size=50), st.sampled_from(sorted(NORMAL_BOUND)))
def test_octahedral_round_trip_within_bound(vectors: list[np.ndarray], bits: int) -> None:
    normals = np.concatenate([np.array(vectors), AXES]).astype(np.float32)
    codes = octahedral_encode(normals, bits)
    assert codes.shape == (len(normals), 2)
    assert codes.min() >= 0 and codes.max() < 1 << bits
    decoded = octahedral_decode(codes, bits)
    assert decoded.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(decoded, axis=-1), 1.0, atol=1e-6)
    assert angle(decoded, normals).max() <= NORMAL_BOUND[bits]


def test_octahedral_bounds_are_tight_enough_to_mean_something() -> None:
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(200_000, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    for bits, bound in NORMAL_BOUND.items():
        worst = angle(octahedral_decode(octahedral_encode(normals, bits), bits), normals).max()
        assert bound / 3 < worst <= bound, bits


def test_zero_vector_codes_plus_z() -> None:
    codes = octahedral_encode(np.zeros((1, 3)), 16)
    np.testing.assert_allclose(octahedral_decode(codes, 16), [[0.0, 0.0, 1.0]], atol=1e-4)


@given(st.lists(st.booleans(), max_size=200))
def test_bits_round_trip(values: list[bool]) -> None:
    mask = np.array(values, np.bool_)
    np.testing.assert_array_equal(unpack_bits(pack_bits(mask), len(values), "m"), mask)


@given(arrays(np.int32, st.integers(0, 50)))
def test_zigzag_round_trips_and_keeps_small_small(values: np.ndarray) -> None:
    unsigned = values.view(np.uint32)
    zigzagged = zigzag(unsigned)
    np.testing.assert_array_equal(unzigzag(zigzagged), unsigned)
    np.testing.assert_array_equal(zigzagged.astype(np.int64), 2 * np.abs(values.astype(np.int64))
                                  - (values < 0))  # fmt: skip


@given(st.sampled_from([np.uint8, np.uint16, np.uint32]), st.data())
def test_shuffle_round_trips(dtype: type, data: st.DataObject) -> None:
    values = data.draw(arrays(dtype, st.integers(0, 40)))
    shuffled = shuffle_bytes(values)
    assert len(shuffled) == values.nbytes
    np.testing.assert_array_equal(unshuffle_bytes(shuffled, values.itemsize), values)


grids = st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 2)).flatmap(
    lambda shape: st.tuples(
        arrays(np.uint32, (shape[2], shape[0], shape[1])), arrays(np.bool_, shape[:2])
    )
)


@settings(max_examples=150, deadline=None)
@given(grids)
def test_grid_round_trip_is_exact_at_the_mask(grid_and_mask: tuple[np.ndarray, np.ndarray]) -> None:
    grid, mask = grid_and_mask
    decoded = decode_grid(encode_grid(grid, mask), mask, grid.shape[0], "g")
    np.testing.assert_array_equal(decoded[:, mask], grid[:, mask])


def test_smooth_grids_compress_to_almost_nothing() -> None:
    rows, cols = np.mgrid[0:200, 0:300]
    plane = (1000 + 3 * rows + 7 * cols).astype(np.uint32)[None]
    mask = np.ones((200, 300), np.bool_)
    mask[50:120, 80:200] = False  # a hole costs only its edges
    assert len(encode_grid(plane, mask)) < 500


def test_column_fill_copies_the_nearest_masked_pixel_above() -> None:
    grid = np.arange(12, dtype=np.uint32).reshape(1, 4, 3)
    mask = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0]], np.bool_)
    expected = [[0, 1, 0], [3, 1, 0], [3, 1, 8], [3, 10, 8]]
    np.testing.assert_array_equal(column_fill(grid, mask)[0], expected)


@pytest.mark.parametrize(
    "data", [b"", b"\x28\xb5\x2f\xfd", b"not zstd at all", compress(b"x" * 10)[:-2]]
)
def test_bad_zstd_is_invalid_data(data: bytes) -> None:
    with pytest.raises(ProtocolError, match=r"^payload\.depth: ") as info:
        decompress(data, 10, "depth")
    assert info.value.close_code == CloseCode.INVALID_DATA


def test_zstd_size_must_match() -> None:
    for size in (9, 11):
        with pytest.raises(ProtocolError, match=r"payload\.depth"):
            decompress(compress(b"x" * 10), size, "depth")


def test_grid_header_is_checked() -> None:
    mask = np.ones((2, 2), np.bool_)
    blob = encode_grid(np.zeros((1, 2, 2), np.uint32), mask)
    for bad in (b"", blob[:1], b"\x03" + blob[1:], blob[:1] + b"\x02" + blob[2:]):
        with pytest.raises(ProtocolError, match=r"payload\.g"):
            decode_grid(bad, mask, 1, "g")
