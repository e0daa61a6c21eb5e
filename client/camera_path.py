"""Camera motion for the client: generated paths, recorded paths and the viewer's fly camera.

A ``CameraPath`` answers ``at(time_s) -> Camera``. The generated paths start at the camera
they are given (``at(0)`` is that camera) and move continuously for as long as asked:

* ``orbit``: the eye circles the target about the vertical axis through it (a constant
  angular speed), always looking at the target.
* ``strafe``: eye and target slide together along the camera's right axis, back and forth
  (a sine), the view direction unchanged.
* ``turn``: a head turn; the eye stays put and the view direction swings left and right
  about the vertical axis (a sine).

A ``RecordedPath`` is keyframes at increasing times, interpolated linearly (eye, view
direction, up, field of view) and held before the first and after the last. It is what the
viewer records and what a camera-path file holds (``docs/camera-paths.md``).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rwarp.common.camera import WORLD_UP, Camera, FloatArray, axis_rotation, normalize

PATH_FORMAT = "rwarp-camera-path"
PATH_VERSION = 1
BUILTIN_PATHS = ("orbit", "strafe", "turn")
MAX_PITCH_DEG = 89.0


class CameraPathError(ValueError):
    """A camera-path file or name that cannot be used; the message says which field."""


class CameraPath(Protocol):
    def at(self, time_s: float) -> Camera: ...


@dataclass(frozen=True)
class OrbitPath:
    start: Camera
    degrees_per_s: float = 20.0

    def at(self, time_s: float) -> Camera:
        start = self.start
        turn = axis_rotation(WORLD_UP, math.radians(self.degrees_per_s * time_s))
        eye = start.target + turn @ (start.eye - start.target)
        return Camera.look_at(eye, start.target, WORLD_UP, start.fov_y_deg, start.near, start.far)


@dataclass(frozen=True)
class StrafePath:
    start: Camera
    amplitude: float = 1.0  # scene units to either side
    period_s: float = 4.0

    def at(self, time_s: float) -> Camera:
        right, _, _ = self.start.basis()
        shift = right * self.amplitude * math.sin(2.0 * math.pi * time_s / self.period_s)
        return self.start.moved(shift)


@dataclass(frozen=True)
class TurnPath:
    start: Camera
    amplitude_deg: float = 15.0
    period_s: float = 3.0

    def at(self, time_s: float) -> Camera:
        angle = math.radians(self.amplitude_deg) * math.sin(2.0 * math.pi * time_s / self.period_s)
        return self.start.turned(WORLD_UP, angle)


@dataclass(frozen=True)
class Keyframe:
    time_s: float
    camera: Camera


@dataclass(frozen=True)
class RecordedPath:
    keyframes: tuple[Keyframe, ...]

    def __post_init__(self) -> None:
        if not self.keyframes:
            raise CameraPathError("keyframes: a path needs at least one keyframe")
        times = [key.time_s for key in self.keyframes]
        if not all(math.isfinite(t) and t >= 0.0 for t in times):
            raise CameraPathError("keyframes: every t must be a finite number >= 0")
        if any(later <= earlier for earlier, later in itertools.pairwise(times)):
            raise CameraPathError("keyframes: t must increase from one keyframe to the next")

    @property
    def duration_s(self) -> float:
        return self.keyframes[-1].time_s

    def at(self, time_s: float) -> Camera:
        keys = self.keyframes
        if time_s <= keys[0].time_s:
            return keys[0].camera
        if time_s >= keys[-1].time_s:
            return keys[-1].camera
        index = int(np.searchsorted([key.time_s for key in keys], time_s, side="right"))
        before, after = keys[index - 1], keys[index]
        weight = (time_s - before.time_s) / (after.time_s - before.time_s)
        return _interpolate(before.camera, after.camera, weight)


def _interpolate(a: Camera, b: Camera, weight: float) -> Camera:
    if np.array_equal(a.view(), b.view()) and a.fov_y_deg == b.fov_y_deg:
        # A pause: the keyframe itself, bit for bit, so that the camera stands still (the
        # server answers a repeated view with Unchanged) and does not jump at its end.
        return a

    def lerp(x: FloatArray, y: FloatArray) -> FloatArray:
        mixed: FloatArray = (1.0 - weight) * x + weight * y
        return mixed

    eye = lerp(a.eye, b.eye)
    forward = lerp(normalize(a.target - a.eye), normalize(b.target - b.eye))
    fov = (1.0 - weight) * a.fov_y_deg + weight * b.fov_y_deg
    return Camera.look_at(eye, eye + forward, lerp(a.up, b.up), fov, a.near, a.far)


def record(path: CameraPath, frames: int, fps: float) -> RecordedPath:
    """``frames`` samples of ``path`` at ``fps``, as keyframes (for saving a generated path)."""
    return RecordedPath(tuple(Keyframe(i / fps, path.at(i / fps)) for i in range(frames)))


def make_path(spec: str, start: Camera) -> CameraPath:
    """A built-in path (``orbit``, ``strafe``, ``turn``) starting at ``start``, or a file."""
    if spec == "orbit":
        return OrbitPath(start)
    if spec == "strafe":
        return StrafePath(start)
    if spec == "turn":
        return TurnPath(start)
    return load_path(spec)


def camera_json(camera: Camera) -> dict[str, Any]:
    return {
        "eye": [float(v) for v in camera.eye],
        "target": [float(v) for v in camera.target],
        "up": [float(v) for v in camera.up],
        "fov_y_deg": float(camera.fov_y_deg),
        "near": float(camera.near),
        "far": float(camera.far),
    }


def path_json(path: RecordedPath) -> dict[str, Any]:
    keyframes = [{"t": key.time_s, **camera_json(key.camera)} for key in path.keyframes]
    return {"format": PATH_FORMAT, "version": PATH_VERSION, "keyframes": keyframes}


def save_path(file: str | Path, path: RecordedPath) -> None:
    Path(file).write_text(json.dumps(path_json(path), indent=1) + "\n")


def load_path(file: str | Path) -> RecordedPath:
    """Read a camera-path file; ``CameraPathError`` names the file and the bad field."""
    try:
        document = json.loads(Path(file).read_text())
    except OSError as error:
        raise CameraPathError(f"{file}: cannot read ({error.strerror})") from None
    except ValueError as error:
        raise CameraPathError(f"{file}: not JSON ({error})") from None
    try:
        return parse_path(document)
    except CameraPathError as error:
        raise CameraPathError(f"{file}: {error}") from None


def parse_path(document: object) -> RecordedPath:
    if not isinstance(document, dict) or document.get("format") != PATH_FORMAT:
        raise CameraPathError(f'format: expected "{PATH_FORMAT}"')
    if document.get("version") != PATH_VERSION:
        raise CameraPathError(f"version: expected {PATH_VERSION}, got {document.get('version')!r}")
    entries = document.get("keyframes")
    if not isinstance(entries, list):
        raise CameraPathError("keyframes: expected a list")
    keyframes = []
    for index, entry in enumerate(entries):
        try:
            keyframes.append(_keyframe(entry))
        except (TypeError, ValueError, KeyError) as error:
            raise CameraPathError(f"keyframes[{index}]: {error}") from None
    return RecordedPath(tuple(keyframes))


def _keyframe(entry: object) -> Keyframe:
    if not isinstance(entry, dict):
        raise TypeError("expected an object")
    unknown = set(entry) - {"t", "eye", "target", "up", "fov_y_deg", "near", "far"}
    if unknown:
        raise KeyError(f"unknown field(s) {', '.join(sorted(unknown))}")
    numbers = {name: entry[name] for name in ("t", "fov_y_deg", "near", "far") if name in entry}
    for name, value in numbers.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"{name} must be a number")
    camera = Camera.look_at(
        eye=np.asarray(entry["eye"], np.float64),
        target=np.asarray(entry["target"], np.float64),
        up=np.asarray(entry.get("up", WORLD_UP), np.float64),
        fov_y_deg=float(entry.get("fov_y_deg", 60.0)),
        **{name: float(numbers[name]) for name in ("near", "far") if name in numbers},
    )
    return Keyframe(float(entry["t"]), camera)


@dataclass
class FlyCamera:
    """The viewer's camera: a position, a heading (yaw) and a pitch, +Y up.

    Yaw 0 looks down -Z; positive yaw turns right. Pitch is clamped short of straight up/down.
    """

    eye: FloatArray
    yaw_deg: float
    pitch_deg: float
    fov_y_deg: float = 60.0
    near: float = 0.05
    far: float = 500.0

    @classmethod
    def from_camera(cls, camera: Camera) -> FlyCamera:
        forward = normalize(camera.target - camera.eye)
        pitch = math.degrees(math.asin(float(np.clip(forward[1], -1.0, 1.0))))
        yaw = math.degrees(math.atan2(float(forward[0]), float(-forward[2])))
        pitch = float(np.clip(pitch, -MAX_PITCH_DEG, MAX_PITCH_DEG))
        return cls(camera.eye.copy(), yaw, pitch, camera.fov_y_deg, camera.near, camera.far)

    def forward(self) -> FloatArray:
        yaw, pitch = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        return np.array(
            [math.cos(pitch) * math.sin(yaw), math.sin(pitch), -math.cos(pitch) * math.cos(yaw)]
        )

    def camera(self) -> Camera:
        return Camera.look_at(
            self.eye, self.eye + self.forward(), WORLD_UP, self.fov_y_deg, self.near, self.far
        )

    def look(self, yaw_deg: float, pitch_deg: float) -> None:
        self.yaw_deg = (self.yaw_deg + yaw_deg + 180.0) % 360.0 - 180.0
        self.pitch_deg = float(np.clip(self.pitch_deg + pitch_deg, -MAX_PITCH_DEG, MAX_PITCH_DEG))

    def move(self, forward: float, right: float, up: float) -> None:
        """Move by scene units along the heading (level), the right axis and world up."""
        yaw = math.radians(self.yaw_deg)
        heading = np.array([math.sin(yaw), 0.0, -math.cos(yaw)])
        side = np.array([math.cos(yaw), 0.0, math.sin(yaw)])
        self.eye = self.eye + forward * heading + right * side + up * WORLD_UP
