"""A session's decisions without a socket (server/session_state.py): the HELLO and its token,
settings merged and refused, camera updates made render requests, and how sessions end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwarp.common.camera import Camera
from rwarp.common.control_messages import ErrorMessage, FrameAck, Ping, Unchanged
from rwarp.common.protocol import PROTOCOL_VERSION, CameraUpdate, Hello, Welcome, serialize
from rwarp.common.protocol_checks import CloseCode
from rwarp.common.session_params import SessionSettings
from rwarp.server.render_jobs import FrameRequest, RenderedFrame
from rwarp.server.scene_catalog import BrokenSceneError, UnknownSceneError
from rwarp.server.session_errors import ClientGoneError, SessionEndError, SettingsError
from rwarp.server.session_state import SessionLimits, SessionState, end_of

LIMITS = SessionLimits(b"secret", max_pixels=400_000, max_pings_per_s=20.0, scene_timeout_s=9.0)
CAMERA = Camera.look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0), fov_y_deg=60.0)


def hello(**changes: object) -> Hello:
    values: dict[str, object] = {"token": "secret", "scene": "thesis", "width": 320, "height": 180}
    values |= {"guard_band": 0.2, **changes}
    return Hello(version=PROTOCOL_VERSION, **values)  # type: ignore[arg-type]


def update(seq: int = 1, fov: float = 60.0) -> CameraUpdate:
    return CameraUpdate(seq, 5.0, CAMERA.view(), fov)


def running(**changes: object) -> SessionState:
    state = SessionState("s-1", LIMITS)
    params = state.check(state.hello(serialize(hello(**changes))).session_params())
    welcome = state.start(params, ["thesis", "rough"])
    assert isinstance(welcome, Welcome)
    return state


def request_for(state: SessionState, camera: CameraUpdate, received_at: float) -> object:
    """What ``camera`` comes to: its render request, or the state's answer to it."""
    answer = state.camera(camera, received_at)
    return answer if answer is not None else rendered(state, received_at)


def rendered(state: SessionState, received_at: float = 0.0) -> FrameRequest | Unchanged | None:
    """The render the state starts now (None: none waits; or its ``Unchanged``); a frame is
    then sent and acknowledged at once, so that the next camera may be rendered too."""
    request = state.next_request(received_at)
    if not isinstance(request, FrameRequest):
        return request
    number = state.shown.frame_number + 1 if state.shown is not None else 0
    frame = RenderedFrame(b"x" * 1000, number, request.seq, 0.0, 5.0, 1.0, 1000)
    state.sending(frame, received_at)
    state.acked(FrameAck(number, decoded=True), received_at + 0.01)
    return request


def test_the_first_message_must_be_a_hello_with_the_token() -> None:
    state = SessionState("s-1", LIMITS)
    cases = [
        (serialize(update()), CloseCode.PROTOCOL_ERROR, "must be HELLO, got CAMERA"),
        (
            b"\x82\xa4type\x04\xa5width\x05",  # {"type": SETTINGS, "width": 5}
            CloseCode.PROTOCOL_ERROR,
            "got an invalid SESSION_SETTINGS",
        ),
        (serialize(hello(token="guess")), CloseCode.POLICY_VIOLATION, "wrong token"),
        (serialize(hello(token=None)), CloseCode.POLICY_VIOLATION, "missing token"),
        (b"\xc1", CloseCode.PROTOCOL_ERROR, "not valid msgpack"),
    ]
    for data, code, reason in cases:
        with pytest.raises(SessionEndError) as info:
            state.hello(data)
        assert (info.value.code, reason in info.value.reason) == (code, True), info.value.reason
    assert state.hello(serialize(hello())).scene == "thesis"
    assert (
        SessionState("s-2", LIMITS.__class__(None, 1, 1.0, 1.0))
        .hello(serialize(hello(token=None)))
        .token
        is None
    )  # a server without a token takes any HELLO


def test_the_welcome_reports_the_session_as_run() -> None:
    state = SessionState("s-7", LIMITS)
    welcome = state.start(hello(width=100, height=50, guard_band=0.2).session_params(), ["a"])
    # The band is a whole number of pixels on each side: 100 * 0.2 / 2 = 10, 50 * 0.1 = 5.
    assert (welcome.reference_width, welcome.reference_height) == (120, 60)
    assert (welcome.session_id, welcome.scenes, welcome.guard_band) == ("s-7", ("a",), 0.2)


def test_settings_change_only_what_they_name() -> None:
    state = running()
    changed = state.settings(SessionSettings(codec="lossy", quality=40))
    assert (changed.codec, changed.quality) == ("lossy", 40)
    assert (changed.scene, changed.width, changed.height, changed.guard_band) == (
        "thesis",
        320,
        180,
        0.2,
    )
    assert state.params is not None and state.params.codec == "lossless"  # not yet applied


def test_a_bad_settings_value_is_answered_and_the_session_goes_on() -> None:
    state = running()
    answer = state.parse(b"\x82\xa4type\x04\xa7quality\xcc\xc8")  # quality 200
    assert isinstance(answer, ErrorMessage) and answer.code == CloseCode.INVALID_DATA
    assert "SessionSettings.quality must be in 1..100" in answer.message
    with pytest.raises(SessionEndError) as info:
        state.parse(b"\x81\xa4type\x63")  # type 99
    assert info.value.code == CloseCode.PROTOCOL_ERROR


def test_settings_over_the_pixel_limit_are_refused_with_the_numbers() -> None:
    state = running()
    with pytest.raises(SettingsError) as info:
        state.settings(SessionSettings(width=800, height=450))  # 960 x 540 = 518,400 pixels
    assert info.value.code == CloseCode.INVALID_DATA
    assert "renders 960x540 pixels, more than this server's limit of 400000" in info.value.message


def test_a_guard_band_too_wide_for_the_last_camera_is_refused() -> None:
    state = running()
    state.camera(update(fov=178.4), 0.0)
    with pytest.raises(SettingsError, match="past 179 degrees"):
        state.settings(SessionSettings(guard_band=1.0))


def test_a_camera_becomes_a_request_at_the_widened_reference() -> None:
    state = running()
    request = request_for(state, update(seq=4), 2.5)
    assert isinstance(request, FrameRequest)
    assert (request.width, request.height, request.seq, request.received_at) == (384, 216, 4, 2.5)
    # Same pose as sent; the field of view widened so the band has the display's pixel density.
    np.testing.assert_allclose(request.camera.view(), CAMERA.view(), atol=1e-12)
    expected = 2.0 * math.degrees(math.atan(math.tan(math.radians(30.0)) * 216 / 180))
    assert request.camera.fov_y_deg == pytest.approx(expected)
    assert state.last_camera is not None and state.last_camera.seq == 4


def test_applied_settings_render_the_last_camera_again() -> None:
    state = running()
    state.apply(state.settings(SessionSettings(smooth_normals="aware")), 1.0)
    assert rendered(state) is None  # no camera yet: nothing to render
    request_for(state, update(seq=9), 0.0)
    state.apply(state.settings(SessionSettings(width=160, height=90)), 3.0)
    again = rendered(state, 3.0)
    assert isinstance(again, FrameRequest)
    assert (again.seq, again.width, again.height, again.smooth_normals) == (9, 192, 108, "aware")


def test_an_unrenderable_camera_is_answered_not_fatal() -> None:
    state = running(width=160, height=90, guard_band=1.0)
    answer = state.camera(update(fov=178.4), 0.0)
    assert isinstance(answer, ErrorMessage) and answer.code == CloseCode.INVALID_DATA
    assert answer.message.startswith("CameraUpdate: guard band margin 1")
    assert state.last_camera is None


def test_pings_over_budget_and_a_second_hello_end_the_session() -> None:
    state = running()
    assert state.ping(Ping(7.0), 0.0, 99.0).client_time_ms == 7.0
    with pytest.raises(SessionEndError) as info:
        state.ping(Ping(7.0), 0.01, 99.0)
    assert (info.value.code, info.value.reason) == (
        CloseCode.POLICY_VIOLATION,
        "more than 20 PINGs a second",
    )
    with pytest.raises(SessionEndError) as info:
        state.other(hello())
    assert info.value.code == CloseCode.PROTOCOL_ERROR
    assert info.value.reason == "HELLO is only valid as the first message"


def test_scene_failures_map_to_their_codes() -> None:
    state = running()
    cases = [
        (UnknownSceneError("x"), CloseCode.INVALID_DATA, "unknown scene 'x' (GET /scenes"),
        (BrokenSceneError("x.json: bad"), CloseCode.INVALID_DATA, "x.json: bad"),
        (TimeoutError(), CloseCode.INTERNAL_ERROR, "was not ready within 9 s"),
        (RuntimeError("gone"), CloseCode.INTERNAL_ERROR, "could not be prepared: gone"),
    ]
    for error, code, text in cases:
        refusal = state.scene_refusal("x", error)
        assert isinstance(refusal, SettingsError)
        assert refusal.code == code and text in refusal.message, refusal.message
    with pytest.raises(KeyError):
        state.scene_refusal("x", KeyError("not a refusal"))


def test_how_a_session_ends() -> None:
    going = SessionEndError(CloseCode.GOING_AWAY, "server shutting down")
    assert end_of([ClientGoneError(), going]) == (going, None)
    assert end_of([ClientGoneError()]) == (None, None)
    bug = ZeroDivisionError()
    end, unexpected = end_of([ClientGoneError(), bug])
    assert end is not None and (end.code, end.reason) == (
        CloseCode.INTERNAL_ERROR,
        "internal server error",
    )
    assert unexpected is bug


def test_cameras_asking_for_a_lead_are_rendered_at_the_predicted_pose() -> None:
    state = running()

    def slid(time_ms: float, predict_ms: float) -> CameraUpdate:
        camera = CAMERA.moved((time_ms / 1e3, 0.0, 0.0))  # 1 unit/s to the right
        return CameraUpdate(int(time_ms), time_ms, camera.view(), 60.0, predict_ms=predict_ms)

    for time_ms in range(0, 320, 40):
        request_for(state, slid(time_ms, 0.0), 0.0)
    plain = request_for(state, slid(320.0, 0.0), 0.0)
    assert isinstance(plain, FrameRequest)
    np.testing.assert_allclose(plain.camera.eye - CAMERA.eye, [0.32, 0.0, 0.0], atol=1e-12)
    ahead = request_for(state, slid(360.0, 200.0), 0.0)  # steady for 360 ms >= 1.5 leads
    assert isinstance(ahead, FrameRequest)
    np.testing.assert_allclose(ahead.camera.eye - CAMERA.eye, [0.56, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(ahead.camera.view()[:3, :3], CAMERA.view()[:3, :3], atol=1e-12)
    state.apply(state.settings(SessionSettings(codec="lossy")), 0.0)  # same pose
    again = rendered(state)
    assert isinstance(again, FrameRequest) and again.codec == "lossy"
    np.testing.assert_allclose(again.camera.view(), ahead.camera.view(), atol=1e-12)


def test_an_adaptive_guard_band_widens_on_a_swing_within_its_pixel_budget() -> None:
    def swung(time_ms: float, degrees: float, lead_ms: float = 200.0) -> CameraUpdate:
        camera = CAMERA.turned((0.0, 1.0, 0.0), math.radians(degrees))
        return CameraUpdate(int(time_ms), time_ms, camera.view(), 60.0, lead_ms=lead_ms)

    def sizes(swing_ms: float = 1000.0, **changes: object) -> list[tuple[int, int, float]]:
        """A swing of +-10 degrees, then a drift at 0.25 deg/s (a new view each time) to 2 s."""
        state = running(**changes)
        drift = 0.25 / 1000.0
        answers = [
            request_for(state, swung(t, 10.0 * math.sin(min(t, swing_ms) / 100.0) + drift * t), 0.0)
            for t in range(0, 2000, 40)
        ]
        assert all(isinstance(a, FrameRequest) for a in answers)
        return [(a.width, a.height, a.camera.fov_y_deg) for a in answers]  # type: ignore[union-attr]

    plain_size = (384, 216)  # 320x180 with the 0.2 band
    assert {size[:2] for size in sizes()} == {plain_size}  # guard_budget 0: the plain band
    adaptive = sizes(guard_budget=2.0)
    # Warming up (the history spans < 250 ms): the widest even band within 2 x 82,944 pixels:
    # margin 0.65 is 320 + 2 * 104 by 180 + 2 * 59 = 157,344 pixels; 0.7 would be 166,464.
    assert adaptive[0][:2] == (528, 298)
    assert all(w * h <= 2.0 * 384 * 216 for w, h, _ in adaptive)
    swinging = adaptive[10:25]  # 400..960 ms
    widest = max(swinging, key=lambda size: size[0] / size[1])
    # The swing is about the world's up axis: the band widens sideways far more than up/down.
    assert widest[0] / widest[1] > 1.05 * 384 / 216
    # At the display's density: the field of view grows with the rows, 2 atan(tan 30 * rows
    # / 180).
    for _, height, fov in adaptive:
        assert fov == pytest.approx(
            2 * math.degrees(math.atan(math.tan(math.radians(30)) * height / 180)), abs=1e-9
        )
    # Slow for more than 1.25 leads: back to the plain band.
    assert adaptive[-1][:2] == plain_size
    # A client that measured no lead yet: every turn in the history counts.
    state = running(guard_budget=2.0)
    for t in range(0, 800, 40):
        answer = request_for(state, swung(t, 10.0 * math.sin(t / 100.0), lead_ms=0.0), 0.0)
    assert isinstance(answer, FrameRequest) and answer.width > plain_size[0]


def test_a_guard_budget_past_the_pixel_limit_is_held_to_the_limit() -> None:
    """5 x 82,944 pixels would pass the limit of 400,000: the band widens to the limit only
    (a budget is a most; the session goes on)."""
    state = running()
    state.apply(state.settings(SessionSettings(guard_budget=5.0)), 0.0)
    first = request_for(state, update(seq=1), 0.0)  # warming up: the widest even band
    assert isinstance(first, FrameRequest)
    assert 0.9 * 400_000 < first.width * first.height <= 400_000


def test_a_still_camera_gets_one_best_frame_and_then_unchanged() -> None:
    state = running(codec="auto")
    first = request_for(state, update(seq=1), 0.0)
    assert isinstance(first, FrameRequest) and first.codec == "lossy"  # nothing measured yet
    refined = request_for(state, update(seq=2), 0.1)  # the same view again: the best frame
    assert isinstance(refined, FrameRequest) and (refined.codec, refined.seq) == ("lossless", 2)
    assert (refined.width, refined.height) == (384, 216)  # at the full density
    for seq in (3, 4):
        answer = request_for(state, update(seq=seq), 0.2)
        assert isinstance(answer, Unchanged)
        assert (answer.frame_number, answer.seq, answer.client_time_ms) == (1, seq, 5.0)
        assert rendered(state) is None
    moved = CameraUpdate(5, 6.0, CAMERA.moved((0.1, 0.0, 0.0)).view(), 60.0)
    assert isinstance(request_for(state, moved, 0.3), FrameRequest)


def test_a_render_waits_for_room_in_the_window() -> None:
    state = running()
    state.camera(update(seq=1), 0.0)
    request = state.next_request(0.0)
    assert request is not None and request.seq == 1
    state.sending(RenderedFrame(b"x" * 500, 0, 1, 0.0, 5.0, 1.0, 500), 0.01)
    moved = CameraUpdate(2, 6.0, CAMERA.moved((0.1, 0.0, 0.0)).view(), 60.0)
    assert state.camera(moved, 0.02) is None
    assert state.next_request(0.02) is None  # frame 0 is in flight: the window of 1 is full
    state.acked(FrameAck(0, decoded=True, hold_ms=1.0, rtt_ms=1.0), 0.03)
    after = state.next_request(0.03)
    assert after is not None and after.seq == 2


def test_a_forged_acknowledgement_ends_the_session_with_invalid_data() -> None:
    state = running()
    with pytest.raises(SessionEndError) as info:
        state.acked(FrameAck(3, decoded=True), 0.0)
    assert info.value.code == CloseCode.INVALID_DATA
    assert (
        info.value.reason
        == "FrameAck.frame_number 3 was never sent (the newest frame sent: none yet)"
    )


def test_a_camera_of_the_view_being_rendered_is_answered_once_its_frame_is_sent() -> None:
    state = running()
    state.camera(update(seq=1), 0.0)
    assert isinstance(state.next_request(0.0), FrameRequest)
    state.camera(update(seq=2), 0.01)  # the same view, while it renders
    assert state.next_request(0.01) is None
    state.sending(RenderedFrame(b"x" * 500, 0, 1, 0.0, 5.0, 1.0, 500), 0.02)
    answer = state.next_request(0.02)  # the window is full, but nothing needs rendering
    assert isinstance(answer, Unchanged) and (answer.frame_number, answer.seq) == (0, 2)


def test_a_damaged_newest_frame_is_rendered_again() -> None:
    state = running()
    first = request_for(state, update(seq=1), 0.0)  # sent and acknowledged as decoded
    assert isinstance(first, FrameRequest)
    assert isinstance(request_for(state, update(seq=2), 0.1), Unchanged)
    state.camera(CameraUpdate(3, 6.0, CAMERA.moved((0.1, 0.0, 0.0)).view(), 60.0), 0.2)
    assert isinstance(state.next_request(0.2), FrameRequest)
    state.sending(RenderedFrame(b"x" * 500, 1, 3, 0.0, 5.0, 1.0, 500), 0.21)
    state.acked(FrameAck(1, decoded=False), 0.25)  # the client could not decode it
    again = state.next_request(0.25)
    assert isinstance(again, FrameRequest) and again.seq == 3
    assert again.key and not first.key  # its colour streams start again


def test_one_intra_frame_answers_every_frame_lost_before_it() -> None:
    """Frames 1 and 2 are in flight when 1 turns out damaged: 2 was coded against it and
    fails too, but the intra frame asked for after 1 already restarts the streams."""
    state = running()
    assert state.camera(update(seq=1), 0.0) is None
    first = state.next_request(0.0)
    assert isinstance(first, FrameRequest) and not first.key
    state.sending(RenderedFrame(b"x" * 500, 0, 1, 0.0, 5.0, 1.0, 500), 0.0)
    state.acked(FrameAck(0, True, 0.0, 100.0), 0.1)  # a 100 ms round trip: a window of more
    for number, seq in ((1, 2), (2, 3)):
        moved = CAMERA.moved((0.1 * seq, 0.0, 0.0))
        state.camera(CameraUpdate(seq, 2.0 * seq, moved.view(), 60.0), 0.1 * seq)
        request = state.next_request(0.1 * seq)
        assert isinstance(request, FrameRequest) and not request.key
        state.sending(RenderedFrame(b"x" * 500, number, seq, 0.0, 5.0, 1.0, 500), 0.1 * seq)
    state.acked(FrameAck(1, decoded=False), 0.4)
    state.camera(CameraUpdate(4, 8.0, CAMERA.moved((0.5, 0.0, 0.0)).view(), 60.0), 0.4)
    key = state.next_request(0.4)
    assert isinstance(key, FrameRequest) and key.key
    state.acked(FrameAck(2, decoded=False), 0.41)  # while the intra frame renders
    state.sending(RenderedFrame(b"x" * 500, 3, 4, 0.0, 5.0, 1.0, 500), 0.42)
    state.acked(FrameAck(3, decoded=True), 0.5)
    state.camera(CameraUpdate(5, 10.0, CAMERA.moved((0.6, 0.0, 0.0)).view(), 60.0), 0.5)
    after = state.next_request(0.5)
    assert isinstance(after, FrameRequest) and not after.key
    state.sending(RenderedFrame(b"x" * 500, 4, 5, 0.0, 5.0, 1.0, 500), 0.51)
    state.acked(FrameAck(4, decoded=False), 0.6)  # a new loss after the intra frame
    state.camera(CameraUpdate(6, 12.0, CAMERA.moved((0.7, 0.0, 0.0)).view(), 60.0), 0.6)
    again = state.next_request(0.6)
    assert isinstance(again, FrameRequest) and again.key
