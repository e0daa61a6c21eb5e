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
from rwarp.common.packed_frame import ID_MASK, UNFOLDED_BIT, PackedFrame
from rwarp.common.protocol import ProtocolError
from rwarp.common.video_codes import WINDOW, video_intra
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
from tests.common.codec_cases import orbit_frames
from tests.glass_scenes import GLASS, box, striped_wall
from tests.server.test_raytracer import make_scene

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
    return orbit_frames(gl_context, 6, 1.5, WIDTH, HEIGHT)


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
    frames = [
        orbit[0],
        replace(orbit[1], planes={**orbit[1].planes, "depth": wide.view(np.uint32)}),
    ]
    frames += orbit[2:4]
    encoder, decoder = FrameEncoder(), FrameDecoder()
    kinds, bases = [], []
    for number, frame in enumerate(frames):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        kinds.append(payload.layers["depth"][0])
        bases.append(base)
        assert_geometry_exact(decoder.decode(payload, None, number, base), frame)
    assert kinds == [
        BlobFormat.VIDEO_LOG,
        BlobFormat.LOG,
        BlobFormat.VIDEO_LOG,
        BlobFormat.VIDEO_LOG,
    ]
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


def test_unfolded_glass_paths_keep_their_bit(gl_context: moderngl.Context) -> None:
    """Bit 26 (a glass path unfolded) has no place in the labels: such a frame's id flags go
    per frame, and come back with it (the warp would match mirror-image ends otherwise)."""
    camera = Camera.look_at(np.array([2.6, 0.8, 3.0]), np.array([0.0, 0.3, 0.0]), fov_y_deg=40)
    scene = make_scene((*striped_wall(), box((0.0, 0.3, 0.0), (1.2, 1.4, 1.2), GLASS)), camera)
    frame = Raytracer(scene, gl_context).render_packed(camera, WIDTH, HEIGHT, "off", "lossy")
    unfolded = (frame.planes["id_flags"] & np.uint32(UNFOLDED_BIT)) != 0
    assert unfolded.sum() > 50  # the view has them
    payload, _ = FrameEncoder().encode(frame, "lossy", 90, 0)
    assert payload.layers["id_flags"][0] == BlobFormat.WORDS
    decoded = FrameDecoder().decode(payload, None, 0, None)
    np.testing.assert_array_equal(decoded.planes["id_flags"], frame.planes["id_flags"])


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
    header = {"id_flags": 10, "depth": 22, "normal": 11, "reflected_distance": 22}[name]
    garbage = blob[:header] + bytes(len(blob) - header)  # the packet zeroed
    with pytest.raises(ProtocolError, match=f"payload.{name}:") as raised:
        decoder.decode(damaged(payloads[1][0], name, garbage), None, 1, 0)
    assert raised.value.close_code == 1007
    with pytest.raises(ProtocolError, match="holds none"):
        decoder.decode(payloads[2][0], None, 2, 1)
    intra, base = FrameEncoder().encode(orbit[3], "lossy", 90, 3)
    assert base is None
    assert_geometry_exact(decoder.decode(intra, None, 3, None), orbit[3])


LOG_HEADER = "<BdBHHiI"  # format, step, intra, x0, y0, offset, packet length


def log_blob(step: float, intra: int, offset: int, length: int, packet: bytes) -> bytes:
    return struct.pack(LOG_HEADER, BlobFormat.VIDEO_LOG, step, intra, 0, 0, offset, length) + packet


@pytest.mark.parametrize(
    ("forge", "message"),
    [
        (lambda p: log_blob(4e-3, 1, 0, len(p) + 1, p), "declares a"),  # length past the end
        (lambda p: log_blob(4e-3, 2, 0, len(p), p), "depth: is intra-coded otherwise"),
        (lambda p: log_blob(4e-3, 1, (1 << 30) + 1, len(p), p), "at offset"),  # too far out
        (
            lambda p: (
                log_blob(4e-3, 1, 0, len(p), p)[:1]
                + log_blob(4e-3, 1, 0, len(p), p)[1:10]
                + struct.pack("<HHiI", 3, 0, 0, len(p))
                + p
            ),
            "holds no 97x55 frame at \\(3, 0\\)",
        ),
        (lambda p: log_blob(math.nan, 1, 0, len(p), p), "log step nan"),
        (lambda p: log_blob(4e-3, 0, 0, len(p), p), "depth: is intra-coded otherwise"),
        (lambda p: log_blob(4e-3, 1, 0, len(p), p[: len(p) // 2]), "depth:"),  # truncated
        (lambda p: log_blob(4e-3, 1, 0, len(p), p)[:5], "shorter than its"),
    ],
)
def test_forged_depth_headers_are_refused_by_name(  # type: ignore[no-untyped-def]
    orbit: list[PackedFrame], forge, message: str
) -> None:
    payload, _ = chain(orbit, 1)[0]
    blob = payload.layers["depth"]
    packet = blob[struct.calcsize(LOG_HEADER) :]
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
        with pytest.raises(ProtocolError, match=f"payload.{name}: decodes to a 95x"):
            FrameDecoder().decode(damaged(payload, name, wrong.layers[name]), None, 0, None)
    # 8-bit normal samples where the header says 10 bits
    normal = bytearray(payload.layers["normal"])
    normal[1] = 10
    with pytest.raises(ProtocolError, match="picture, expected 10-bit samples"):
        FrameDecoder().decode(damaged(payload, "normal", bytes(normal)), None, 0, None)


def banded(gl_context: moderngl.Context, margins: list[float]) -> list[PackedFrame]:
    """Lossy frames of the thesis camera turning 1 degree a frame, each with its own guard
    band margin (an adaptive band: whole pixels on each side, the same pixel density)."""
    from rwarp.common.camera import guard_band

    scene = builtin_scene("thesis")
    tracer = Raytracer(scene, gl_context)
    frames = []
    for k, margin in enumerate(margins):
        display = scene.camera.turned((0.0, 1.0, 0.0), math.radians(k))
        camera, width, height = guard_band(display, 64, 36, margin)
        frames.append(tracer.render_packed(camera, width, height, "off", "lossy"))
    tracer.release()
    return frames


def test_a_narrower_band_goes_on_in_the_same_streams_and_a_wider_one_starts_them_again(
    gl_context: moderngl.Context,
) -> None:
    frames = banded(gl_context, [0.6, 0.2, 0.4, 0.8, 0.8])
    sizes = [(frame.width, frame.height) for frame in frames]
    assert sizes == [(102, 58), (76, 44), (90, 50), (116, 64), (116, 64)]
    encoder, decoder = FrameEncoder(), FrameDecoder()
    bases, origins, predicted, alone = [], [], 0, 0
    for number, frame in enumerate(frames):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        bases.append(base)
        origins.append(struct.unpack_from("<HH", payload.layers["diffuse_color"], 2))
        decoded = decoder.decode(payload, None, number, base)
        assert_geometry_exact(decoded, frame)
        if number in (1, 2):  # predicted across the change of size
            predicted += payload.total_bytes
            alone += FrameEncoder().encode(frame, "lossy", 90, 0)[0].total_bytes
    # centred in the first frame's 102x58 pictures, then in the wider frame's own
    assert bases == [None, 0, 1, None, 3]
    assert origins == [(0, 0), (13, 7), (6, 4), (0, 0), (0, 0)]
    assert predicted < 0.6 * alone


def test_the_streamed_blobs_read_as_docs_protocol_says(orbit: list[PackedFrame]) -> None:
    """An independent reader of docs/protocol.md's VIDEO_LOG, VIDEO_OCTAHEDRAL and VIDEO_LABELS
    (struct layouts, one H.264 access unit, the luma samples as they are) gets the codes."""
    import av

    payloads = chain(orbit, 2)
    decoders = {name: av.CodecContext.create("h264", "r") for name in GEOMETRY}
    for (payload, _), frame in zip(payloads, orbit, strict=False):
        masks = read_masks(frame)
        for name, mask in GEOMETRY.items():
            blob = payload.layers[name]
            if blob[0] == BlobFormat.VIDEO_LOG:
                _, _, _, x0, y0, offset, length = struct.unpack_from(LOG_HEADER, blob)
                packet, wide, rows = blob[22:], True, HEIGHT
            elif blob[0] == BlobFormat.VIDEO_OCTAHEDRAL:
                _, bits, _, x0, y0, length = struct.unpack_from("<BBBHHI", blob)
                packet, wide, rows = blob[11:], bits > 8, 2 * HEIGHT
            else:
                _, _, x0, y0, length = struct.unpack_from("<BBHHI", blob)
                packet, wide, rows = blob[10:], True, HEIGHT
            assert (x0, y0) == (0, 0)  # frames of one size fill their pictures
            assert length == len(packet)
            (picture,) = decoders[name].decode(av.Packet(packet))
            plane = picture.planes[0]
            dtype = np.dtype("<u2") if wide else np.dtype(np.uint8)
            luma = np.frombuffer(plane, dtype).reshape(rows, plane.line_size // dtype.itemsize)
            x = luma[:, :WIDTH].astype(np.int64)
            if blob[0] == BlobFormat.VIDEO_LOG:
                words = (x + offset).astype(np.int32).view(np.uint32)
            elif blob[0] == BlobFormat.VIDEO_OCTAHEDRAL:
                words = (x[:HEIGHT] | x[HEIGHT:] << 16).astype(np.uint32)
            else:
                words = ((x & 31) | (x >> 5) << 27).astype(np.uint32)
            read = np.ones(words.shape, bool) if mask is None else masks[mask]
            np.testing.assert_array_equal(words[read], frame.planes[name][read], name)
