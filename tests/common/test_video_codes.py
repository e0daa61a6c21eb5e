"""Lossy geometry as lossless H.264 streams (``rwarp.common.video_codes``, ``FrameEncoder``):
every code the warp reads arrives exact, in fewer bytes than coded per frame; a window its
codes leave starts the streams again, one they overflow goes per frame, and a damaged or
forged blob is refused naming it -- never decoded wrong."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import moderngl
import numpy as np
import pytest

from rwarp.common.camera import Camera
from rwarp.common.codec_format import BlobFormat, EncodedLayers
from rwarp.common.frame_codec import (
    FrameDecoder,
    FrameEncoder,
    code_spans,
    encode_frame,
    read_masks,
    window_offset,
)
from rwarp.common.packed_frame import ID_MASK, PackedFrame
from rwarp.common.protocol import ProtocolError
from rwarp.common.video_codes import WINDOW, video_intra
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer

WIDTH, HEIGHT = 97, 55  # odd on purpose: the reference sizes a guard band makes
GEOMETRY = {"id_flags": None, "depth": "surface", "normal": None, "reflected_distance": "hits"}
VIDEO_FORMATS = {
    "id_flags": BlobFormat.VIDEO_LABELS,
    "depth": BlobFormat.VIDEO_LOG,
    "normal": BlobFormat.VIDEO_OCTAHEDRAL,
    "reflected_distance": BlobFormat.VIDEO_LOG,
}


@pytest.fixture(scope="module")
def orbit(gl_context: moderngl.Context) -> list[PackedFrame]:
    """Six lossy frames of a camera turning 1.5 degrees a frame around the thesis scene."""
    scene = builtin_scene("thesis")
    tracer = Raytracer(scene, gl_context)
    start = scene.camera
    frames = []
    for k in range(6):
        angle = math.radians(1.5 * k)
        c, s = math.cos(angle), math.sin(angle)
        offset = start.eye - start.target
        eye = start.target + np.array(
            [c * offset[0] + s * offset[2], offset[1], -s * offset[0] + c * offset[2]]
        )
        camera = Camera.look_at(eye, start.target, (0.0, 1.0, 0.0), start.fov_y_deg)
        frames.append(tracer.render_packed(camera, WIDTH, HEIGHT, "off", "lossy"))
    tracer.release()
    return frames


def assert_geometry_exact(decoded: PackedFrame, frame: PackedFrame) -> None:
    """Every geometry code the warp reads is the packed one (the rest is the encoder's fill)."""
    masks = read_masks(frame)
    for name, mask in GEOMETRY.items():
        read = np.ones(frame.planes[name].shape, bool) if mask is None else masks[mask]
        np.testing.assert_array_equal(decoded.planes[name][read], frame.planes[name][read], name)


def test_a_chain_is_exact_where_read_and_smaller_than_frames_alone(
    orbit: list[PackedFrame],
) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    streamed, alone = 0, 0
    for number, frame in enumerate(orbit):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        assert base == (None if number == 0 else number - 1)
        for name, kind in VIDEO_FORMATS.items():
            assert payload.layers[name][0] == kind, name
            assert video_intra(payload.layers[name]) == (number == 0)
        assert_geometry_exact(decoder.decode(payload, None, number, base), frame)
        if number > 0:
            per_frame = encode_frame(frame, "lossy", 90).layers
            streamed += sum(len(payload.layers[name]) for name in GEOMETRY)
            alone += sum(len(per_frame[name]) for name in GEOMETRY)
    assert streamed < 0.8 * alone  # predicted from the frame before


def test_the_window_holds_the_codes_read_with_room_on_both_sides(orbit: list[PackedFrame]) -> None:
    spans = code_spans(orbit[0])
    surface = read_masks(orbit[0])["surface"]
    depth = orbit[0].planes["depth"].view(np.int32)[surface]
    assert spans["depth"] == (int(depth.min()), int(depth.max()))
    assert spans["normal"] == (0, 0) and spans["id_flags"] == (0, 0)
    for low, high in [(465, 688), (-10, 1013), (0, 0), (-403, 73)]:
        offset = window_offset(low, high)
        assert offset <= low and high <= offset + WINDOW - 1
        assert abs((low - offset) - (offset + WINDOW - 1 - high)) <= 1


def shifted(frame: PackedFrame, codes: int) -> PackedFrame:
    """``frame`` with every depth code moved by ``codes`` (all distances scaled alike)."""
    depth = (frame.planes["depth"].view(np.int32) + np.int32(codes)).view(np.uint32)
    return replace(frame, planes={**frame.planes, "depth": depth})


def test_codes_leaving_the_window_start_every_stream_again(orbit: list[PackedFrame]) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    low, high = code_spans(orbit[0])["depth"] or (0, 0)
    room = (WINDOW - 1 - (high - low)) // 2
    frames = [orbit[0], shifted(orbit[1], room), shifted(orbit[2], room + 1)]
    bases = []
    for number, frame in enumerate(frames):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        bases.append(base)
        intra = {video_intra(blob) for blob in payload.layers.values()} - {None}
        assert intra == {base is None}  # all streams together, as the decoder demands
        assert_geometry_exact(decoder.decode(payload, None, number, base), frame)
    assert bases == [None, 0, None]  # the edge of the window still fits; one more does not


def test_codes_wider_than_a_window_go_per_frame_and_return_to_a_new_stream(
    orbit: list[PackedFrame],
) -> None:
    wide = orbit[1].planes["depth"].view(np.int32).copy()
    surface = read_masks(orbit[1])["surface"]
    far = np.flatnonzero(surface)[:3]
    wide.flat[far] += WINDOW  # three pixels far beyond the others (a sky-box, a far wall)
    frames = [orbit[0], replace(orbit[1], planes={**orbit[1].planes, "depth": wide.view(np.uint32)})]
    frames += orbit[2:4]
    encoder, decoder = FrameEncoder(), FrameDecoder()
    kinds, bases = [], []
    for number, frame in enumerate(frames):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        kinds.append(payload.layers["depth"][0])
        bases.append(base)
        assert_geometry_exact(decoder.decode(payload, None, number, base), frame)
    assert kinds == [BlobFormat.VIDEO_LOG, BlobFormat.LOG, BlobFormat.VIDEO_LOG, BlobFormat.VIDEO_LOG]
    assert bases == [None, 0, None, 2]  # the other streams went on; depth's came back intra


def test_ids_past_the_labels_go_per_frame(orbit: list[PackedFrame]) -> None:
    many = orbit[0].planes["id_flags"].copy()
    surface = (many & np.uint32(ID_MASK)) != 0
    many[surface] = (many[surface] & ~np.uint32(ID_MASK)) | np.uint32(40)  # object 39
    table = np.zeros(40, np.float32)
    table[: len(orbit[0].reflectivity)] = orbit[0].reflectivity
    table[39] = orbit[0].reflectivity.max()
    frame = replace(orbit[0], planes={**orbit[0].planes, "id_flags": many}, reflectivity=table)
    payload, _ = FrameEncoder().encode(frame, "lossy", 90, 0)
    assert payload.layers["id_flags"][0] == BlobFormat.WORDS
    assert_geometry_exact(FrameDecoder().decode(payload, None, 0, None), frame)


def chain(orbit: list[PackedFrame], count: int) -> list[tuple[EncodedLayers, int | None]]:
    encoder = FrameEncoder()
    return [encoder.encode(frame, "lossy", 90, n) for n, frame in enumerate(orbit[:count])]


def damaged(payload: EncodedLayers, name: str, blob: bytes) -> EncodedLayers:
    return replace(payload, layers={**payload.layers, name: blob})


@pytest.mark.parametrize("name", list(GEOMETRY))
def test_a_damaged_packet_is_refused_by_name_and_only_an_intra_frame_decodes_after(
    orbit: list[PackedFrame], name: str
) -> None:
    payloads = chain(orbit, 3)
    decoder = FrameDecoder()
    decoder.decode(payloads[0][0], None, 0, None)
    blob = payloads[1][0].layers[name]
    header = {"id_flags": 6, "depth": 18, "normal": 7, "reflected_distance": 18}[name]
    garbage = blob[:header] + bytes(len(blob) - header)  # the packet zeroed
    with pytest.raises(ProtocolError, match=f"payload.{name}:") as raised:
        decoder.decode(damaged(payloads[1][0], name, garbage), None, 1, 0)
    assert raised.value.close_code == 1007
    with pytest.raises(ProtocolError, match="holds none"):
        decoder.decode(payloads[2][0], None, 2, 1)
    intra, base = FrameEncoder().encode(orbit[3], "lossy", 90, 3)
    assert base is None
    assert_geometry_exact(decoder.decode(intra, None, 3, None), orbit[3])


def log_blob(step: float, intra: int, offset: int, length: int, packet: bytes) -> bytes:
    return struct.pack("<BdBiI", BlobFormat.VIDEO_LOG, step, intra, offset, length) + packet


@pytest.mark.parametrize(
    ("forge", "message"),
    [
        (lambda p: log_blob(4e-3, 1, 0, len(p) + 1, p), "declares a"),  # length past the end
        (lambda p: log_blob(4e-3, 2, 0, len(p), p), "depth: is intra-coded otherwise"),
        (lambda p: log_blob(4e-3, 1, (1 << 30) + 1, len(p), p), "at offset"),  # too far out
        (lambda p: log_blob(math.nan, 1, 0, len(p), p), "log step nan"),
        (lambda p: log_blob(4e-3, 0, 0, len(p), p), "depth: is intra-coded otherwise"),
        (lambda p: log_blob(4e-3, 1, 0, len(p), p[: len(p) // 2]), "depth:"),  # truncated
        (lambda p: log_blob(4e-3, 1, 0, len(p), p)[:5], "shorter than its"),
    ],
)
def test_forged_depth_headers_are_refused_by_name(orbit: list[PackedFrame], forge, message: str) -> None:  # type: ignore[no-untyped-def]
    payload, _ = chain(orbit, 1)[0]
    blob = payload.layers["depth"]
    packet = blob[struct.calcsize("<BdBiI") :]
    with pytest.raises(ProtocolError, match=message):
        FrameDecoder().decode(damaged(payload, "depth", forge(packet)), None, 0, None)


def test_a_picture_of_another_size_or_depth_is_refused(orbit: list[PackedFrame]) -> None:
    other = orbit[0]  # the blobs of a narrower frame put into this one's payload
    cropped = PackedFrame(
        WIDTH - 2,
        HEIGHT,
        {name: np.ascontiguousarray(plane[:, : WIDTH - 2]) for name, plane in other.planes.items()},
        other.reflectivity,
        other.quantisation,
        other.view,
        other.proj,
    )
    payload, _ = FrameEncoder().encode(other, "lossy", 90, 0)
    wrong, _ = FrameEncoder().encode(cropped, "lossy", 90, 0)
    for name in GEOMETRY:
        with pytest.raises(ProtocolError, match=f"payload.{name}: decodes to frames"):
            FrameDecoder().decode(damaged(payload, name, wrong.layers[name]), None, 0, None)
    # 8-bit normal samples where the header says 10 bits
    normal = bytearray(payload.layers["normal"])
    normal[1] = 10
    with pytest.raises(ProtocolError, match="picture, expected 10-bit samples"):
        FrameDecoder().decode(damaged(payload, "normal", bytes(normal)), None, 0, None)
