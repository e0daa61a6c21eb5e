"""The server daemon end to end: real uvicorn on loopback, real websocket clients.

Frames must carry the camera they were rendered at and decode to what a direct
``Raytracer.render`` at that camera gives; sessions are independent; a burst of camera
updates is answered by far fewer frames, the last one for the last camera.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import moderngl
import msgpack
import numpy as np
import pytest

from rwarp.common.camera import guard_band
from rwarp.common.protocol import (
    PROTOCOL_VERSION,
    CloseCode,
    ErrorMessage,
    Frame,
    Hello,
    MessageType,
    SessionSettings,
)
from rwarp.server.builtin_scenes import BUILTIN_SCENES, builtin_scene
from rwarp.server.raytracer import Raytracer
from tests.common.codec_cases import decode_frame
from tests.server.app_harness import (
    HEIGHT,
    WIDTH,
    Client,
    check_serves,
    look_at,
)
from tests.servers import ServerUnderTest

SCENE_JSON = """{
  "camera": {"eye": [0, 2, 6], "target": [0, 1, 0], "fov_y_deg": 60},
  "objects": [{"type": "sphere", "center": [0, 1, 0], "radius": 1,
               "material": {"albedo": [0.8, 0.3, 0.2], "reflectivity": 0.5}}]
}
"""


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("scenes")
    (folder / "ball.json").write_text(SCENE_JSON)
    (folder / "broken.json").write_text("{not json")
    (folder / "bad name.json").write_text(SCENE_JSON)  # not a valid scene name: not offered
    (folder / "notes.txt").write_text("not a scene")
    return folder


@pytest.fixture(scope="module")
def server(scene_dir: Path) -> Iterator[ServerUnderTest]:
    with ServerUnderTest(scene_dir=scene_dir, max_pixels=200 * 120) as running:
        yield running


def test_health_and_scenes(server: ServerUnderTest) -> None:
    health = server.get("/health")
    assert health["status"] == "ok" and health["protocol_version"] == PROTOCOL_VERSION
    assert health["sessions"] == 0 and health["renderer"]
    scenes = server.get("/scenes")
    assert scenes["scenes"] == [*BUILTIN_SCENES, "ball"]
    assert list(scenes["broken"]) == ["broken"]
    assert scenes["broken"]["broken"].startswith("broken.json: invalid JSON at line 1")


def test_frames_carry_their_camera_and_match_a_direct_render(
    server: ServerUnderTest, ctx: moderngl.Context
) -> None:
    margin = 0.25
    with Client(server.ws_url) as client:
        welcome = client.hello(guard_band=margin, smooth_normals="aware")
        # 64x36 display, 0.25 band: 8 and 4.5 -> 5 whole pixels a side
        assert (welcome.reference_width, welcome.reference_height) == (80, 46)
        assert "ball" in welcome.scenes and welcome.session_id
        tracer = Raytracer(builtin_scene("thesis"), ctx)
        for seq, eye in enumerate([(0.0, 5.0, 9.0), (1.5, 3.0, 7.0)]):
            display = look_at(eye, (0.0, 1.0, -1.0))
            client.camera(seq, display)
            frame = client.frame()
            reference, width, height = guard_band(display, WIDTH, HEIGHT, margin)
            assert (frame.seq, frame.client_time_ms, frame.frame_number) == (seq, 1000.0 + seq, seq)
            np.testing.assert_allclose(frame.view, reference.view(), atol=1e-9)
            np.testing.assert_allclose(frame.proj, reference.proj(width / height), atol=1e-9)
            np.testing.assert_allclose(frame.eye, eye, atol=1e-9)
            assert frame.render_ms > 0 and frame.queue_ms >= 0 and frame.encode_ms > 0
            assert (frame.payload.width, frame.payload.height) == (width, height)
            expected = tracer.render(reference, width, height, "aware")
            check_decodes_to(frame, expected.final, expected.background)
            # The words on the wire are those the raytracer packs for the same camera.
            packed = tracer.render_packed(reference, width, height, "aware")
            for name, plane in decode_frame(frame.payload).planes.items():
                np.testing.assert_array_equal(plane, packed.planes[name], name)
        tracer.release()


def check_decodes_to(frame: Frame, final: np.ndarray, background: np.ndarray) -> None:
    from tests.common.reference_codec import dequantise

    words = decode_frame(frame.payload)
    decoded = dequantise(words, frame.view, frame.proj, frame.eye, frame.smooth_normals)
    np.testing.assert_array_equal(decoded.background, background)
    # Lossless mode keeps 8-bit colours: within one step of 1/255 (plus rounding) of float.
    error = np.abs(np.clip(decoded.final, 0, 1) - np.clip(final, 0, 1))
    assert float(error.max()) <= 2.5 / 255


def test_settings_change_re_renders_the_last_camera(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello()
        client.camera(3, look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0)))
        assert client.frame().payload.width == WIDTH
        client.send(SessionSettings(width=96, height=54, codec="lossy", quality=70, scene="ball"))
        frame = client.frame()
        assert (frame.seq, frame.payload.width, frame.payload.height) == (3, 96, 54)
        assert frame.payload.codec == "lossy"
        # Bad values are answered and change nothing: over max_pixels, unknown, unloadable.
        for settings, code in [
            (SessionSettings(width=400, height=200), CloseCode.INVALID_DATA),
            (SessionSettings(scene="nope"), CloseCode.INVALID_DATA),
            (SessionSettings(scene="broken"), CloseCode.INVALID_DATA),
        ]:
            client.send(settings)
            error = client.receive()
            assert isinstance(error, ErrorMessage) and error.code == code, error
        # So is a value that does not parse (the docs promise an ErrorMessage, not a close).
        client.ws.send(msgpack.packb({"type": int(MessageType.SETTINGS), "width": "x"}))
        error = client.receive()
        assert isinstance(error, ErrorMessage) and error.code == CloseCode.INVALID_DATA, error
        assert "width" in error.message
        client.camera(4, look_at((1.0, 4.0, 8.0), (0.0, 1.0, -1.0)))
        frame = client.frame()
        assert (frame.seq, frame.payload.width, frame.payload.codec) == (4, 96, "lossy")


def test_two_concurrent_clients_get_their_own_frames(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as first, Client(server.ws_url) as second:
        first.hello(scene="thesis", width=64, height=36)
        second.hello(scene="rough", width=48, height=32, codec="lossy")
        server.wait_sessions(2)
        for seq in range(4):
            cameras = (
                look_at((0.4 * seq, 5.0, 9.0), (0.0, 1.0, -1.0)),
                look_at((-0.4 * seq, 3.0, 7.0), (0.0, 1.0, -1.0)),
            )
            first.camera(seq, cameras[0])
            second.camera(100 + seq, cameras[1])
            for client, camera, seq_sent, width in zip(
                (first, second), cameras, (seq, 100 + seq), (64, 48), strict=True
            ):
                frame, _ = client.frame_with_seq(seq_sent)
                np.testing.assert_allclose(frame.view, camera.view(), atol=1e-9)
                assert frame.payload.width == width


def test_latest_camera_wins_under_a_burst(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello(scene="rough", width=160, height=90, smooth_normals="aware")
        cameras = [look_at((0.05 * i, 4.0, 8.0), (0.0, 1.0, -1.0)) for i in range(100)]
        for seq, camera in enumerate(cameras):
            client.camera(seq, camera)
        last, frames = client.frame_with_seq(99)
        np.testing.assert_allclose(last.view, cameras[-1].view(), atol=1e-9)
        assert frames < 50, f"{frames} frames rendered for a burst of 100 cameras"
        assert client.ping() == [], "no frame may follow the one for the last camera"


def test_a_broken_scene_file_is_refused_with_its_error(server: ServerUnderTest) -> None:
    with Client(server.ws_url) as client:
        client.hello(scene="ball")
        with Client(server.ws_url) as failing:
            failing.send(
                Hello(
                    version=PROTOCOL_VERSION, token=None, scene="broken", width=WIDTH, height=HEIGHT
                )
            )
            code, reason, errors = failing.closed()
            assert code == CloseCode.INVALID_DATA
            assert reason.startswith("scene 'broken' does not load: broken.json: invalid JSON")
            assert [error.code for error in errors] == [CloseCode.INVALID_DATA]
            assert "/" not in errors[0].message.split("broken.json")[0], "no server paths"
        client.camera(1, look_at((0.0, 2.0, 6.0), (0.0, 1.0, 0.0)))
        assert client.frame().seq == 1
    check_serves(server)
