"""Camera paths: generated paths start at the given camera and move continuously; recorded
paths interpolate their keyframes; the file format round-trips and names bad fields."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwarp.client.camera_path import (
    BUILTIN_PATHS,
    CameraPathError,
    FlyCamera,
    Keyframe,
    RecordedPath,
    load_path,
    make_path,
    parse_path,
    path_json,
    record,
    save_path,
)
from rwarp.common.camera import Camera, normalize

START = Camera.look_at(
    eye=np.array([0.0, 5.0, 9.0]), target=np.array([0.0, 1.0, -1.0]), fov_y_deg=60.0
)
STEP_S = 1.0 / 240.0


def direction(camera: Camera) -> np.ndarray:
    return normalize(camera.target - camera.eye)


def assert_same_view(a: Camera, b: Camera) -> None:
    np.testing.assert_allclose(a.view(), b.view(), atol=1e-9)
    assert a.fov_y_deg == pytest.approx(b.fov_y_deg)


@pytest.mark.parametrize("name", BUILTIN_PATHS)
def test_builtin_paths_start_at_the_given_camera(name: str) -> None:
    assert_same_view(make_path(name, START).at(0.0), START)


@pytest.mark.parametrize("name", BUILTIN_PATHS)
def test_builtin_paths_are_continuous_and_move(name: str) -> None:
    cameras = [make_path(name, START).at(i * STEP_S) for i in range(6 * 240)]
    eyes = np.array([camera.eye for camera in cameras])
    directions = np.array([direction(camera) for camera in cameras])
    eye_steps = np.linalg.norm(np.diff(eyes, axis=0), axis=1)
    turn_steps = np.degrees(np.arccos(np.clip((directions[1:] * directions[:-1]).sum(1), -1, 1)))
    # Per 1/240 s: orbit 20 deg/s at radius 10 moves 0.015, strafe at most 0.007.
    assert eye_steps.max() < 0.02
    assert turn_steps.max() < 0.2
    moved = np.linalg.norm(eyes - eyes[0], axis=1).max()
    turned = np.degrees(np.arccos(np.clip(directions @ directions[0], -1, 1))).max()
    assert moved > 0.5 or turned > 10.0


def test_orbit_keeps_its_distance_strafe_its_direction_turn_its_eye() -> None:
    radius = np.linalg.norm(START.eye - START.target)
    for t in np.linspace(0.0, 10.0, 37):
        orbit = make_path("orbit", START).at(t)
        assert np.linalg.norm(orbit.eye - orbit.target) == pytest.approx(radius)
        assert orbit.eye[1] == pytest.approx(START.eye[1])
        strafe = make_path("strafe", START).at(t)
        np.testing.assert_allclose(direction(strafe), direction(START), atol=1e-12)
        turn = make_path("turn", START).at(t)
        np.testing.assert_allclose(turn.eye, START.eye, atol=1e-12)


def test_recorded_path_passes_through_keyframes_and_holds_its_ends() -> None:
    generated = make_path("orbit", START)
    recorded = record(generated, frames=31, fps=10.0)
    assert recorded.duration_s == pytest.approx(3.0)
    for key in recorded.keyframes:
        assert_same_view(recorded.at(key.time_s), key.camera)
    assert_same_view(recorded.at(-1.0), recorded.keyframes[0].camera)
    assert_same_view(recorded.at(99.0), recorded.keyframes[-1].camera)
    # Between keyframes it stays close to the path it sampled (0.1 s apart, 2 degrees).
    for t in np.linspace(0.0, 3.0, 47):
        np.testing.assert_allclose(recorded.at(t).eye, generated.at(t).eye, atol=0.01)


def test_recorded_path_is_continuous_between_keyframes() -> None:
    recorded = record(make_path("turn", START), frames=16, fps=5.0)
    cameras: list[Camera] = [recorded.at(i * STEP_S) for i in range(int(3.0 / STEP_S))]
    directions = np.array([direction(camera) for camera in cameras])
    assert np.linalg.norm(np.diff(directions, axis=0), axis=1).max() < 0.01


def test_a_pause_between_equal_keyframes_is_a_camera_that_stands_still() -> None:
    """Bit for bit: the server answers a camera that repeats the last view with Unchanged,
    and only a view equal to the last one's counts."""
    moved = START.moved((0.3, 0.0, 0.0))
    path = RecordedPath((Keyframe(0.0, START), Keyframe(1.0, moved), Keyframe(2.5, moved)))
    views = [path.at(1.0 + k / 30.0).view() for k in range(46)]
    assert all(np.array_equal(view, views[0]) for view in views)
    assert not np.array_equal(path.at(0.5).view(), views[0])


def test_file_round_trip(tmp_path: Path) -> None:
    recorded = record(make_path("strafe", START), frames=20, fps=30.0)
    file = tmp_path / "strafe.json"
    save_path(file, recorded)
    loaded = load_path(file)
    assert len(loaded.keyframes) == 20
    for original, copy in zip(recorded.keyframes, loaded.keyframes, strict=True):
        assert copy.time_s == original.time_s
        np.testing.assert_allclose(copy.camera.eye, original.camera.eye, atol=1e-12)
        np.testing.assert_allclose(copy.camera.target, original.camera.target, atol=1e-12)
        np.testing.assert_allclose(copy.camera.up, original.camera.up, atol=1e-12)
        assert (copy.camera.near, copy.camera.far) == (original.camera.near, original.camera.far)
    assert_same_view(make_path(str(file), START).at(0.0), recorded.keyframes[0].camera)


finite = st.floats(-100.0, 100.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.001, 5.0), st.tuples(finite, finite, finite), finite),
        min_size=1,
        max_size=8,
    )
)
def test_round_trip_of_any_path(
    steps: list[tuple[float, tuple[float, float, float], float]],
) -> None:
    keyframes, t = [], 0.0
    for gap, eye, yaw in steps:
        t += gap
        fly = FlyCamera(np.array(eye), yaw, 0.0, fov_y_deg=70.0)
        keyframes.append(Keyframe(t, fly.camera()))
    path = RecordedPath(tuple(keyframes))
    copy = parse_path(json.loads(json.dumps(path_json(path))))
    for a, b in zip(path.keyframes, copy.keyframes, strict=True):
        assert a.time_s == b.time_s
        # JSON keeps every float64; the pose is rebuilt from eye and target within rounding
        np.testing.assert_allclose(a.camera.view(), b.camera.view(), atol=1e-12)


def keyframe(t: float, **changes: object) -> dict[str, object]:
    return {"t": t, "eye": [0, 1, 2], "target": [0, 1, 0], **changes}


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ([], "format"),
        ({"format": "rwarp-camera-path", "version": 2, "keyframes": []}, "version"),
        ({"format": "rwarp-camera-path", "version": 1, "keyframes": {}}, "keyframes"),
        ({"format": "rwarp-camera-path", "version": 1, "keyframes": []}, "at least one"),
        (
            {"format": "rwarp-camera-path", "version": 1, "keyframes": [keyframe(1), keyframe(1)]},
            "increase",
        ),
        (
            {"format": "rwarp-camera-path", "version": 1, "keyframes": [keyframe(0, fov=3)]},
            r"keyframes\[0\]: .*unknown field\(s\) fov",
        ),
        (
            {"format": "rwarp-camera-path", "version": 1, "keyframes": [keyframe(0, eye=[1])]},
            r"keyframes\[0\]: eye",
        ),
        (
            {"format": "rwarp-camera-path", "version": 1, "keyframes": [keyframe("0")]},
            r"keyframes\[0\]: t must be a number",
        ),
        (
            {"format": "rwarp-camera-path", "version": 1, "keyframes": [keyframe(-1.0)]},
            "finite number >= 0",
        ),
    ],
)
def test_bad_files_name_the_field(document: object, message: str, tmp_path: Path) -> None:
    file = tmp_path / "bad.json"
    file.write_text(json.dumps(document))
    with pytest.raises(CameraPathError, match=message):
        load_path(file)


def test_unreadable_files_are_path_errors(tmp_path: Path) -> None:
    with pytest.raises(CameraPathError, match="cannot read"):
        make_path(str(tmp_path / "missing.json"), START)
    (tmp_path / "text.json").write_text("orbit please")
    with pytest.raises(CameraPathError, match="not JSON"):
        load_path(tmp_path / "text.json")


def test_fly_camera_round_trips_a_camera_and_moves_level() -> None:
    fly = FlyCamera.from_camera(START)
    np.testing.assert_allclose(direction(fly.camera()), direction(START), atol=1e-12)
    np.testing.assert_allclose(fly.camera().eye, START.eye)
    fly.look(90.0, 0.0)
    fly.move(forward=1.0, right=0.0, up=0.0)
    np.testing.assert_allclose(fly.eye, START.eye + np.array([1.0, 0.0, 0.0]), atol=1e-12)
    fly.look(0.0, 500.0)
    assert fly.pitch_deg == pytest.approx(89.0)
    assert math.isfinite(float(fly.camera().view().sum()))
