"""Lossy colours as H.264 streams (``FrameEncoder``/``FrameDecoder``): each frame coded
against the one before it, its colours close to the packed codes, every other plane exact,
and a frame whose base the decoder does not hold refused -- never shown wrong."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest

from rwarp.common.frame_codec import FrameDecoder, FrameEncoder, encode_frame, read_masks
from rwarp.common.packed_frame import REFLECTIVE_BIT, TRANSMISSIVE_BIT, PackedFrame
from rwarp.common.protocol import ProtocolError
from tests.common.codec_cases import decode_frame, orbit_frames

WIDTH, HEIGHT = 97, 55  # odd on purpose: the reference sizes a guard band makes


@pytest.fixture(scope="module")
def orbit(gl_context: moderngl.Context) -> list[PackedFrame]:
    """Five lossy frames of a camera turning 1 degree a frame around the thesis scene."""
    return orbit_frames(gl_context, 5, 1.0, WIDTH, HEIGHT)


def codes(frame: PackedFrame, name: str) -> np.ndarray:
    return frame.planes[name].view(np.uint8).reshape(HEIGHT, WIDTH, 4)


def code_psnr(a: PackedFrame, b: PackedFrame, name: str) -> float:
    """PSNR of ``a``'s colour codes against ``b``'s where the warp reads them (reflected
    colours only where the surface reflects: the encoder fills the rest; refracted colours
    only where the glass lets light through)."""
    error = codes(a, name)[..., :3].astype(np.float64) - codes(b, name)[..., :3]
    read = colour_read(b, name)
    return float(10.0 * np.log10(255.0**2 / max(np.mean(error[read] ** 2), 1e-12)))


def colour_read(frame: PackedFrame, name: str) -> np.ndarray:
    bit = {"reflected_color": REFLECTIVE_BIT, "refracted_color": TRANSMISSIVE_BIT}.get(name)
    if bit is None:
        return np.ones((HEIGHT, WIDTH), bool)
    return (frame.planes["id_flags"] & np.uint32(bit)) != 0


def test_a_chain_decodes_close_to_the_codes_and_exact_elsewhere(orbit: list[PackedFrame]) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    sizes = []
    for number, frame in enumerate(orbit):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        assert base == (None if number == 0 else number - 1)
        decoded = decoder.decode(payload, None, number, base)
        alone = decode_frame(encode_frame(frame, "lossy", 90))  # JPEG colours, same geometry
        masks = read_masks(frame)  # (geometry streams: tests/common/test_video_codes.py)
        for name, mask in (("depth", "surface"), ("reflected_distance", "hits")):
            read = masks[mask]
            np.testing.assert_array_equal(decoded.planes[name][read], alone.planes[name][read])
        for name in ("id_flags", "normal"):
            np.testing.assert_array_equal(decoded.planes[name], alone.planes[name], name)
        for name in ("diffuse_color", "reflected_color"):
            # at least as close as a JPEG of the same quality (4:2:0), in fewer bytes from the
            # second frame on
            assert code_psnr(decoded, frame, name) > max(35.0, code_psnr(alone, frame, name))
            if number > 0:
                assert len(payload.layers[name]) < len(encode_frame(frame, "lossy").layers[name])
            read = colour_read(frame, name)
            exponents = codes(decoded, name)[..., 3], codes(frame, name)[..., 3]
            np.testing.assert_array_equal(exponents[0][read], exponents[1][read])
        sizes.append(len(payload.layers["diffuse_color"]))
    # the frames after the first are predicted from the one before: far fewer bytes
    assert max(sizes[1:]) < 0.5 * sizes[0]


def test_the_light_through_glass_streams_like_the_other_colours(
    gl_context: moderngl.Context,
) -> None:
    """docs/protocol.md "Error bounds": in a session the refracted colour is its own stream,
    far closer than a JPEG of the same quality on the glass (measured 32.8-37.6 dB against
    23.5-23.9), its exponents exact, in fewer bytes from the second frame on."""
    encoder, decoder = FrameEncoder(), FrameDecoder()
    for number, frame in enumerate(orbit_frames(gl_context, 4, 1.0, WIDTH, HEIGHT, "glass")):
        payload, base = encoder.encode(frame, "lossy", 90, number)
        decoded = decoder.decode(payload, None, number, base)
        alone = encode_frame(frame, "lossy", 90)
        read = colour_read(frame, "refracted_color")
        assert read.sum() > 200  # the built-in room's sphere and block
        jpeg = code_psnr(decode_frame(alone), frame, "refracted_color")
        assert code_psnr(decoded, frame, "refracted_color") > max(30.0, jpeg + 6.0)
        exponents = (codes(f, "refracted_color")[..., 3][read] for f in (decoded, frame))
        np.testing.assert_array_equal(*exponents)
        if number > 0:
            assert len(payload.layers["refracted_color"]) < len(alone.layers["refracted_color"])


def test_the_stream_restarts_on_request_and_on_a_new_quality(orbit: list[PackedFrame]) -> None:
    encoder = FrameEncoder()
    bases = [
        encoder.encode(orbit[0], "lossy", 90, 0)[1],
        encoder.encode(orbit[1], "lossy", 90, 1)[1],
        encoder.encode(orbit[2], "lossy", 90, 2, key=True)[1],  # the client lost the stream
        encoder.encode(orbit[3], "lossy", 70, 3)[1],  # another quality: another stream
        encoder.encode(orbit[4], "lossy", 70, 4)[1],
    ]
    assert bases == [None, 0, None, None, 3]


def test_a_frame_coded_against_one_the_client_lacks_is_refused(
    orbit: list[PackedFrame],
) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    payloads = [encoder.encode(frame, "lossy", 90, n) for n, frame in enumerate(orbit[:3])]
    decoder.decode(payloads[0][0], None, 0, None)
    # frame 1 never arrived (a reconnect, a damaged frame): frame 2 needs it
    with pytest.raises(ProtocolError, match="coded against frame 1, but this client holds frame 0"):
        decoder.decode(payloads[2][0], None, 2, payloads[2][1])
    # and after a refusal only an intra frame decodes
    with pytest.raises(ProtocolError, match="holds none"):
        decoder.decode(payloads[2][0], None, 2, 1)
    intra, base = encoder.encode(orbit[3], "lossy", 90, 3, key=True)
    assert base is None
    assert code_psnr(decoder.decode(intra, None, 3, None), orbit[3], "diffuse_color") > 40.0


def test_a_new_session_holds_no_base_of_the_old_one(orbit: list[PackedFrame]) -> None:
    """After a reconnect frame numbers start again: the old session's frame 0 is no base for
    the new session's frame 1."""
    old, new, decoder = FrameEncoder(), FrameEncoder(), FrameDecoder()
    decoder.decode(old.encode(orbit[0], "lossy", 90, 0)[0], None, 0, None)
    new.encode(orbit[1], "lossy", 90, 0)  # the new session's frame 0 never arrives
    predicted, base = new.encode(orbit[2], "lossy", 90, 1)
    assert base == 0
    decoder.forget()
    with pytest.raises(ProtocolError, match="holds none"):
        decoder.decode(predicted, None, 1, base)


def test_a_header_that_contradicts_the_blobs_is_refused(orbit: list[PackedFrame]) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    intra, _ = encoder.encode(orbit[0], "lossy", 90, 0)
    with pytest.raises(ProtocolError, match="intra-coded otherwise"):
        decoder.decode(intra, None, 1, 0)  # says it is predicted from frame 0
    decoder.decode(intra, None, 0, None)
    predicted, base = encoder.encode(orbit[1], "lossy", 90, 1)
    assert base == 0
    with pytest.raises(ProtocolError, match="intra-coded otherwise"):
        decoder.decode(predicted, None, 1, None)  # says it decodes alone


def test_a_damaged_packet_is_refused_and_the_next_intra_frame_decodes(
    orbit: list[PackedFrame],
) -> None:
    encoder, decoder = FrameEncoder(), FrameDecoder()
    first, _ = encoder.encode(orbit[0], "lossy", 90, 0)
    decoder.decode(first, None, 0, None)
    payload, base = encoder.encode(orbit[1], "lossy", 90, 1)
    blob = bytearray(payload.layers["diffuse_color"])
    blob[6:] = bytes(len(blob) - 6)  # the packet zeroed after its header
    layers = {**payload.layers, "diffuse_color": bytes(blob)}
    damaged = type(payload)(payload.width, payload.height, payload.codec, layers)
    with pytest.raises(ProtocolError, match=r"payload\.diffuse_color"):
        decoder.decode(damaged, None, 1, base)
    intra, _ = encoder.encode(orbit[2], "lossy", 90, 2, key=True)
    assert code_psnr(decoder.decode(intra, None, 2, None), orbit[2], "diffuse_color") > 40.0


def test_lossless_frames_stay_alone_and_break_the_chain(orbit: list[PackedFrame]) -> None:
    encoder = FrameEncoder()
    assert encoder.encode(orbit[0], "lossy", 90, 0)[1] is None
    lossless = PackedFrame(WIDTH, HEIGHT, dict(orbit[1].planes), orbit[1].reflectivity)
    assert encoder.encode(lossless, "lossless", 100, 1)[1] is None
    assert encoder.encode(orbit[2], "lossy", 90, 2)[1] is None  # a new stream
