"""The client against a real server on loopback: frames for the cameras sent, newest camera
only, the headless runner's frames and log, reconnection after a server restart, refusal."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
import pytest
from PIL import Image

from rwarp.client.camera_path import make_path
from rwarp.client.display import ClientOptions, DisplayLoop, camera_update
from rwarp.client.receiver import Receiver
from rwarp.client.stats import ConnectionState, RateMeter
from rwarp.client.warp import WarpPipeline
from rwarp.common.camera import Camera
from rwarp.common.protocol import SessionSettings
from rwarp.common.session_params import SessionParams
from tests.servers import ServerUnderTest

START = Camera.look_at(
    eye=np.array([0.0, 5.0, 9.0]), target=np.array([0.0, 1.0, -1.0]), fov_y_deg=60.0
)
WIDTH, HEIGHT = 96, 54
WAIT_S = 120.0  # generous: llvmpipe on two cores, the first frame compiles shaders


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest() as live:
        yield live


def options(url: str, token: str | None = None) -> ClientOptions:
    session = SessionParams.tool_defaults(width=WIDTH, height=HEIGHT)
    return ClientOptions(start=START, server=url, token=token, session=session)


def views_match(a: Any, b: Any) -> bool:
    return bool(np.allclose(np.asarray(a), np.asarray(b), atol=1e-9))


def test_rate_meter_counts_a_sliding_window() -> None:
    meter = RateMeter(1000.0)
    for index in range(10):
        meter.add(100.0 * index, 1000)
    assert meter.rates(950.0) == (10.0, 10_000.0)
    assert meter.rates(1450.0) == (5.0, 5000.0)  # events before 450 ms have left


def test_frames_answer_the_newest_camera_sent(server: ServerUnderTest) -> None:
    """Cameras queued before the connection collapse into the newest; its frame echoes it."""
    with options(server.url).receiver() as receiver:
        cameras = [make_path("turn", START).at(0.1 * i) for i in range(20)]
        for seq, camera in enumerate(cameras, start=1):
            receiver.send_camera(camera_update(seq, camera))
        assert receiver.wait_for("frame", WAIT_S), receiver.stats()
        frame = receiver.latest()
        assert frame is not None
        stats = receiver.stats()
    assert frame.header.seq == len(cameras)
    assert views_match(frame.header.view, cameras[-1].view())
    assert stats.cameras_sent + stats.cameras_dropped == len(cameras)
    assert stats.cameras_dropped >= len(cameras) - 2  # at most one sent before the rest came
    assert stats.welcome is not None and stats.welcome.width == WIDTH
    # A young session's first frame takes the adaptive band's widest even band (the tools'
    # guard budget 2): at least the plain band the Welcome names, within twice its pixels.
    plain = stats.welcome.reference_width * stats.welcome.reference_height
    assert frame.frame.width >= stats.welcome.reference_width
    assert frame.frame.width * frame.frame.height <= 2 * plain
    assert frame.arrays.geometry.shape == (frame.frame.height, frame.frame.width, 4)
    assert stats.rtt_ms is None or stats.rtt_ms >= 0.0


def headless_orbit(server: ServerUnderTest, out: Path, *options: str) -> dict[str, Any]:
    """The log of a 24-frame headless orbit at 20 fps."""
    result = subprocess.run(
        [
            *(sys.executable, "-m", "rwarp", "view", "--headless", "--server", server.url),
            *("--width", str(WIDTH), "--height", str(HEIGHT), "--frames", "24", "--fps", "20"),
            *("--path", "orbit", "--out", str(out), *options),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    # Progress on the way, about every tenth of the frames, then the summary line.
    progress = [line for line in result.stderr.splitlines() if line.startswith("view: ")]
    assert progress[0].startswith("view: 3/24 (12%)") and progress[-1].startswith("view: done, 24")
    log: dict[str, Any] = json.loads((out / "log.json").read_text())
    return log


def eye_of(view: list[list[float]]) -> np.ndarray:
    matrix = np.array(view)
    return -matrix[:3, :3].T @ matrix[:3, 3]


def test_headless_run_writes_frames_for_the_cameras_it_sent(
    server: ServerUnderTest, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    log = headless_orbit(server, out, "--no-predict")
    frames = log["frames"]
    assert len(frames) == 24 and len(list(out.glob("frame_*.png"))) == 24
    sent = {entry["seq"]: entry["camera"]["view"] for entry in frames}
    sent[log["start_seq"]] = START.view().tolist()
    shown = [entry["shown"] for entry in frames]
    assert all(entry is not None for entry in shown)
    for entry in shown:
        assert views_match(entry["view"], sent[entry["seq"]]), entry["seq"]
        assert entry["age_ms"] > 0.0
    assert len({entry["seq"] for entry in shown}) >= 2, "no frame arrived during the run"
    # what the server chose for the link (auto: lossless or lossy) and its estimate of it
    for entry in shown:
        assert entry["codec"] in ("lossless", "lossy")
        assert entry["quality"] == (100 if entry["codec"] == "lossless" else 90)
        # The plain 0.2 band, or the adaptive band's (wider, within twice its pixels).
        plain = [WIDTH + 2 * round(WIDTH * 0.1), HEIGHT + 2 * round(HEIGHT * 0.1)]
        width, height = entry["size"]
        assert width >= plain[0] and height >= plain[1]
        assert width * height <= 2 * plain[0] * plain[1]
    estimated = [entry["link_mbps"] for entry in shown if entry["link_mbps"] is not None]
    assert estimated and min(estimated) > 1.0  # loopback: far above a megabit
    distinct = {entry["frame_number"]: entry["bytes"] for entry in shown}
    assert log["receiver"]["bytes_received"] > sum(distinct.values())
    assert log["summary"]["display_fps"] > 0 and log["summary"]["rtt_ms_median"] is not None
    with Image.open(out / "frame_00024.png") as image:
        pixels = np.asarray(image.convert("RGB"))
    assert pixels.shape == (HEIGHT, WIDTH, 3) and pixels.std() > 20.0


def test_headless_run_predicts_by_default(server: ServerUnderTest, tmp_path: Path) -> None:
    """Without --no-predict the frames are rendered for where the orbit will be when they are
    shown: nearer the camera they are warped to than the camera they were asked for."""
    log = headless_orbit(server, tmp_path / "run")
    assert log["options"]["predict"] is True
    sent = {entry["seq"]: entry["camera"]["view"] for entry in log["frames"]}
    nearer = farther = 0
    for entry in log["frames"]:
        shown = entry["shown"]
        if shown["seq"] not in sent or views_match(shown["view"], sent[shown["seq"]]):
            continue  # the start camera, or not predicted (yet: a motion must last)
        shown_at = eye_of(entry["camera"]["view"])
        predicted = np.linalg.norm(eye_of(shown["view"]) - shown_at)
        asked = np.linalg.norm(eye_of(sent[shown["seq"]]) - shown_at)
        nearer, farther = nearer + int(predicted < asked), farther + int(predicted >= asked)
    # Nearly all: a frame that crosses in under half the horizon the client predicted for ends
    # past the camera it is shown at (seen once, 1 of 21, with two test workers sharing the
    # two cores of the CI machine).
    assert nearer >= 3 and farther <= nearer // 10, (nearer, farther)


@pytest.fixture
def pipeline(ctx: moderngl.Context) -> Iterator[WarpPipeline]:
    warp = WarpPipeline(ctx)
    yield warp
    warp.release()


def step_until(loop: DisplayLoop, condition: Any, camera: Camera = START) -> Any:
    """Step the display loop (as a render loop would) until ``condition(frame)`` holds."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        frame = loop.step(camera)
        if condition(frame):
            return frame
        time.sleep(0.01)  # a display frame's worth of time
    raise AssertionError(f"condition not met: {loop.receiver.stats()}")


def test_reconnects_after_a_server_restart(pipeline: WarpPipeline) -> None:
    server = ServerUnderTest()
    server.start()
    receiver = options(server.url).receiver()
    receiver.backoff_max_s = 0.5
    loop = DisplayLoop(pipeline, receiver, WIDTH, HEIGHT)
    receiver.start()
    try:
        first = step_until(loop, lambda frame: frame.shown is not None)
        before = first.shown
        server.stop()
        assert receiver.wait_for(ConnectionState.DISCONNECTED, 30.0)
        # Disconnected: every display frame still warps the last frame received.
        for _ in range(3):
            frame = loop.step(START)
            assert frame.shown is not None and frame.result is not None
            assert frame.receiver.state != ConnectionState.CONNECTED
        assert loop.shown is not None and loop.shown.number >= before.number
        kept = loop.shown.number
        server.start()  # the same port
        resumed = step_until(
            loop, lambda frame: frame.shown is not None and frame.shown.number > kept
        )
    finally:
        receiver.stop()
        server.stop()
    assert resumed.receiver.connections == 2
    assert resumed.receiver.state == ConnectionState.CONNECTED
    assert resumed.shown is not None and resumed.shown.header.seq > first.seq
    assert resumed.result is not None and resumed.result.color.std() > 0.05


def test_a_wrong_token_is_refused_for_good() -> None:
    with (
        ServerUnderTest(token="secret") as server,
        Receiver(server.url, options(server.url, token="wrong").hello()) as receiver,
    ):
        assert receiver.wait_for(ConnectionState.REFUSED, 30.0), receiver.stats()
        stats = receiver.stats()
    assert stats.connections == 0
    assert stats.error is not None and "1008" in stats.error


def test_a_full_server_is_retried_until_a_session_frees() -> None:
    with ServerUnderTest(max_sessions=1) as server:
        first = Receiver(server.url, options(server.url).hello())
        second = Receiver(server.url, options(server.url).hello())
        second.backoff_max_s = 0.2
        with first:
            assert first.wait_for(ConnectionState.CONNECTED, WAIT_S)
            with second:
                # Refused with 1013 "try again later", again and again, but never for good.
                for _ in range(3):
                    assert second.wait_for(ConnectionState.DISCONNECTED, WAIT_S)
                    assert "1013" in str(second.stats().error)
                    assert second.wait_for(ConnectionState.CONNECTING, WAIT_S)
                first.stop()
                assert second.wait_for(ConnectionState.CONNECTED, WAIT_S), second.stats()


def test_settings_hold_across_a_reconnect_unless_refused() -> None:
    server = ServerUnderTest()
    server.start()
    receiver = options(server.url).receiver()
    try:
        receiver.start()
        receiver.send_camera(camera_update(1, START))
        receiver.send_settings(SessionSettings(smooth_normals="thesis"))
        # No acknowledgement: the server renders the last camera again with the settings.
        until(lambda: smoothing_shown(receiver) == "thesis", receiver)
        receiver.send_settings(SessionSettings(scene="no-such-scene"))
        until(lambda: "1007" in str(receiver.stats().error), receiver)
        assert receiver.stats().state == ConnectionState.CONNECTED
        server.stop()
        server.start()
        until(lambda: receiver.stats().connections == 2, receiver)
        welcome = receiver.stats().welcome
    finally:
        receiver.stop()
        server.stop()
    assert welcome is not None
    assert (welcome.scene, welcome.smooth_normals) == ("thesis", "thesis")


def smoothing_shown(receiver: Receiver) -> str | None:
    frame = receiver.latest()
    return None if frame is None else frame.header.smooth_normals


def until(condition: Callable[[], bool], receiver: Receiver) -> None:
    """Wait for ``condition`` (checked every 10 ms), failing with the receiver's stats."""
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, receiver.stats()
        time.sleep(0.01)


def test_a_predicting_loop_gets_frames_rendered_ahead_of_its_cameras(
    server: ServerUnderTest, pipeline: WarpPipeline
) -> None:
    """With ``predict`` the camera updates ask for the median lead the loop has seen, and the
    server renders ahead along the motion (here a slide to the right at 2 units/s)."""
    receiver = options(server.url).receiver()
    loop = DisplayLoop(pipeline, receiver, WIDTH, HEIGHT, predict=True)
    started = time.monotonic()

    def slid() -> Camera:
        return START.moved((2.0 * (time.monotonic() - started), 0.0, 0.0))

    sent: dict[int, Camera] = {}
    ahead = []
    with receiver:
        deadline = started + WAIT_S
        while len(ahead) < 8 and time.monotonic() < deadline:
            camera = slid()
            frame = loop.step(camera)
            sent[frame.seq] = camera
            shown = frame.shown
            if shown is not None and shown.header.seq in sent and frame.number > 10:
                rendered = shown.header.eye[0] - sent[shown.header.seq].eye[0]
                ahead.append(rendered)
            time.sleep(0.02)
    assert len(ahead) == 8, receiver.stats()
    # Rendered to the right of the camera it answers: the lead (tens of ms) times 2 units/s.
    assert np.median(ahead) > 0.02 and max(ahead) < 2.0


def test_a_fast_turn_gets_wider_references_from_an_adaptive_guard_band(
    server: ServerUnderTest, pipeline: WarpPipeline
) -> None:
    """Every camera update carries the lead the loop measured (``lead_ms``), predicting or
    not; with ``guard_budget`` the server widens the band over a fast turn (here 360 deg/s:
    on loopback the lead is tens of ms, and the plain band covers 5 deg) within the budget's
    pixels, the frames keeping the display's pixel aspect. Not predicting: a steady turn the
    prediction follows needs no wider band (tests/server/test_adaptive_guard.py)."""
    session = SessionParams.tool_defaults(width=WIDTH, height=HEIGHT, guard_budget=1.5)
    receiver = replace(options(server.url), session=session).receiver()
    loop = DisplayLoop(pipeline, receiver, WIDTH, HEIGHT, predict=False)
    plain_width, plain_height = session.reference_size
    started = time.monotonic()
    widths = []
    with receiver:
        deadline = started + WAIT_S
        while len(widths) < 40 and time.monotonic() < deadline:
            angle = math.radians(360.0) * (time.monotonic() - started)
            frame = loop.step(START.turned((0.0, 1.0, 0.0), angle))
            shown = frame.shown
            if shown is not None and frame.number > 10:
                width, height = shown.frame.width, shown.frame.height
                assert width * height <= 1.5 * plain_width * plain_height
                widths.append(width / plain_width)
            time.sleep(0.02)
    assert len(widths) == 40, receiver.stats()
    assert max(widths) > 1.2  # the band widened sideways
