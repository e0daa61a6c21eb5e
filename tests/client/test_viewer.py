"""The desktop viewer: a real window under Xvfb whose screenshot shows the scene as a direct
raytrace does; the pieces it draws with (colour buffer, overlay text); its one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import moderngl
import numpy as np
import pytest
from PIL import Image

from rwarp.client.decoding import ReceivedFrame
from rwarp.client.display import ClientOptions, DisplayFrame
from rwarp.client.stats import ConnectionState, ReceiverStats
from rwarp.client.viewer import overlay_lines, render_text
from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.client.warp_upload import decode_received
from rwarp.common.camera import Camera
from rwarp.common.frame_codec import FrameDecoder, FrameEncoder
from rwarp.common.protocol import Frame
from rwarp.common.visualize import color_to_8bit
from rwarp.server.builtin_scenes import load_scene
from rwarp.server.raytracer import Raytracer
from tests.servers import ServerUnderTest

START = Camera.look_at(
    eye=np.array([0.0, 5.0, 9.0]), target=np.array([0.0, 1.0, -1.0]), fov_y_deg=60.0
)
WIDTH, HEIGHT = 480, 270
# The overlay sits in the top-left corner, about 110 pixels tall; compare below it.
BELOW_OVERLAY = 130


@pytest.fixture
def tracer(ctx: moderngl.Context) -> Iterator[Raytracer]:
    raytracer = Raytracer(load_scene("thesis"), ctx)
    yield raytracer
    raytracer.release()


def test_color_buffer_holds_what_a_readback_returns(
    ctx: moderngl.Context, tracer: Raytracer
) -> None:
    pipeline = WarpPipeline(ctx)
    try:
        pipeline.upload(tracer.render_packed(START, 64, 36))
        moved = Camera.look_at(START.eye + np.array([0.3, 0.0, 0.0]), START.target)
        pipeline.warp_on_gpu(moved, 64, 36)
        buffer = np.frombuffer(pipeline.color_buffer().read(), np.float32).reshape(36, 64, 4)
        result = pipeline.warp(moved, 64, 36)
    finally:
        pipeline.release()
    np.testing.assert_array_equal(buffer[..., :3], result.color)


def test_overlay_text_is_white_on_a_translucent_box() -> None:
    rgba = render_text(["CONNECTED", "display 60.0 fps"])
    assert rgba.ndim == 3 and rgba.shape[2] == 4 and rgba.shape[0] < 80
    assert (rgba[..., 3] == 150).mean() > 0.5  # mostly the box
    assert np.all(rgba[rgba[..., 0] > 250][:, 3] > 240)  # white text is (nearly) opaque
    assert (rgba[..., 0] > 250).sum() > 50


def test_overlay_names_the_codec_quality_and_link_the_server_chose(tracer: Raytracer) -> None:
    camera = tracer.scene.camera
    packed = tracer.render_packed(camera, 64, 36, "off", "lossy")
    payload, base = FrameEncoder().encode(packed, "lossy", 70, 0)
    view, proj, _ = packed.camera()
    header = Frame(0, 1, 0.0, view, proj, "off", 0.0, 1.0, 1.0, 0.0, payload, base, 70, 4.26)
    decoded, arrays = decode_received(FrameDecoder(), header)
    shown = ReceivedFrame(header, decoded, arrays, 1, 0.0, 1.0, 5000)
    stats = ReceiverStats(
        ConnectionState.CONNECTED, 2.0, 2.0, 3.1, 10.0, 1.0, 1, 1, 0, 5000, 1, 0, 1, None, None
    )
    frame = DisplayFrame(1, 1, 0.0, camera, shown, 50.0, 0.0, 1.0, None, stats, 30.0)
    options = ClientOptions(start=camera)
    lines = overlay_lines(frame, options, WarpSettings("full"), "off")
    assert "frames lossy q70 64x36  link ~4.3 Mbit/s" in lines
    entry = frame.log_entry()["shown"]
    assert (entry["codec"], entry["quality"], entry["size"]) == ("lossy", 70, [64, 36])
    assert entry["link_mbps"] == 4.26 and entry["base_frame"] is None


def view_command(url: str, *extra: str) -> list[str]:
    return [
        *(sys.executable, "-m", "rwarp", "view", "--server", url),
        *("--width", str(WIDTH), "--height", str(HEIGHT), "--no-vsync", *extra),
    ]


def test_viewer_window_shows_the_scene(display: str, tracer: Raytracer, tmp_path: Path) -> None:
    shot = tmp_path / "shot.png"
    with ServerUnderTest() as server:
        result = subprocess.run(
            view_command(server.url, "--frames", "30", "--screenshot", str(shot)),
            env={**os.environ, "DISPLAY": display},
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert result.returncode == 0, result.stderr
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("RGB")).astype(np.float64)
    assert pixels.shape == (HEIGHT, WIDTH, 3)
    assert pixels.std() > 20.0, "blank screenshot"
    # The camera did not move: the warp shows the reference's centre, i.e. the raytrace.
    direct = color_to_8bit(tracer.render(START, WIDTH, HEIGHT).final).astype(np.float64)
    difference = np.abs(pixels - direct)[BELOW_OVERLAY:]
    assert difference.mean() < 3.0
    assert (difference.max(axis=-1) > 24).mean() < 0.01
    # The overlay is drawn: bright text on a darkened box in the top-left corner.
    corner = pixels[10:60, 10:200]
    assert (corner.min(axis=-1) > 240).mean() > 0.02


def test_viewer_without_a_display_says_so_in_one_line() -> None:
    env = {key: value for key, value in os.environ.items() if key != "DISPLAY"}
    env.pop("WAYLAND_DISPLAY", None)
    result = subprocess.run(
        view_command("ws://127.0.0.1:9/ws", "--frames", "1"),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "--headless" in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--headless", "--frames", "3"], "--headless needs --frames and --out"),
        (["--screenshot", "x.png"], "--screenshot needs --frames"),
        (["--headless", "--frames", "3", "--out", "o", "--record", "p.json"], "window"),
        (["--width", "8"], "--width must be in 16..4096, got 8"),
        (["--guard-band", "1.5"], "--guard-band must be a finite number in [0, 1], got 1.5"),
        (["--server", "localhost:8765"], "--server"),
        (["--headless", "--frames", "3", "--out", "o", "--path", "missing.json"], "missing"),
        (["--steps", "-1"], "--steps must be in 0..1000, got -1"),
        (["--method", "stale", "--references", "2"], "--references 2 needs a warping method"),
    ],
)
def test_view_argument_errors_are_one_line(args: list[str], message: str, tmp_path: Path) -> None:
    result = subprocess.run(
        view_command("ws://127.0.0.1:9/ws", *args),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and message in result.stderr
