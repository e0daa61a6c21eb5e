"""The settings of one harness run (the ``rwarp harness`` options) and the references a method
warps (``Mode``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from rwarp.common.camera import START_EYE, START_FOV_DEG, START_TARGET, Camera
from rwarp.common.pose_prediction import PREDICT_BY_DEFAULT
from rwarp.common.session_params import DEFAULT_SCENE, SessionParams
from rwarp.harness.defaults import HARNESS_SESSION
from rwarp.harness.scoring import Method
from rwarp.harness.server import scene_source

Mode = tuple[str, bool]  # the references a method warps: (smoothing, predicted)
UNSMOOTHED: Mode = ("off", False)


@dataclass(frozen=True)
class HarnessSettings:
    """One harness run (the ``rwarp harness`` options)."""

    methods: tuple[Method, ...]
    scene: str = DEFAULT_SCENE  # a built-in name or a .json scene file
    # What the harness asks the server for (width, height, guard band, codec); its scene is
    # set to the name ``scene`` is served by, its smoothing per method.
    session: SessionParams = HARNESS_SESSION
    path: str = "orbit"
    seconds: float = 3.0
    display_hz: float = 60.0
    render_ms: float | None = None  # None: the server's measured render + encode time
    keep_frames: tuple[int, ...] = ()
    flip: bool = True
    # The start camera of the built-in paths; None: the scene's own (``at_scene_camera``), the
    # built-in scenes' being START_EYE -> START_TARGET at START_FOV_DEG. ``up`` (no option):
    # None is +Y, else the scene camera's own, where +Y does not give its pose (a camera
    # looking straight down, a rolled one).
    eye: tuple[float, float, float] | None = None
    target: tuple[float, float, float] | None = None
    fov_deg: float | None = None
    up: tuple[float, float, float] | None = None
    server: str | None = None  # an rwarp serve to use instead of starting one
    realtime: bool = False  # through proxy.DelayProxy on the wall clock (harness/realtime.py)
    # The server renders for the pose predicted at display time, the lead being the median
    # age of the frames shown so far (as ``rwarp view`` does unless --no-predict).
    predict: bool = PREDICT_BY_DEFAULT

    def __post_init__(self) -> None:
        served = replace(self.session, scene=scene_source(self.scene).name)
        object.__setattr__(self, "session", served)

    def mode_of(self, method: Method) -> Mode:
        """The references ``method`` warps: their smoothing and whether they are predicted."""
        return method.smoothing, method.predict or self.predict

    @property
    def frames(self) -> int:
        return max(1, round(self.seconds * self.display_hz))

    def at_scene_camera(self, camera: Camera) -> HarnessSettings:
        """These settings with the start camera's unset parts taken from ``camera`` (the
        scene's): what the user set stays."""
        return replace(
            self,
            eye=_triple(camera.eye) if self.eye is None else self.eye,
            target=_triple(camera.target) if self.target is None else self.target,
            fov_deg=float(camera.fov_y_deg) if self.fov_deg is None else self.fov_deg,
            up=self.up if self.up is not None or _up_is_y(camera) else _triple(camera.up),
        )

    def start_camera(self) -> Camera:
        """The start camera; its unset parts the built-in scenes' (``at_scene_camera`` first
        for a scene file's)."""
        eye = START_EYE if self.eye is None else self.eye
        target = START_TARGET if self.target is None else self.target
        fov = START_FOV_DEG if self.fov_deg is None else self.fov_deg
        up = (0.0, 1.0, 0.0) if self.up is None else self.up
        return Camera.look_at(np.array(eye), np.array(target), np.array(up), fov_y_deg=fov)

    def json(self) -> dict[str, Any]:
        values = asdict(self)
        session = values.pop("session")
        del session["scene"]  # the served name; ``scene`` says where it came from
        values.update(session)
        values["methods"] = [method.name for method in self.methods]
        values["early_exit"] = all(m.settings.early_exit for m in self.methods)
        values["edge_fallback"] = all(m.settings.edge_fallback for m in self.methods)
        values["frames"] = self.frames
        return values


def _triple(vector: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (round(float(v), 9) for v in vector)  # JSON-friendly, float noise dropped
    return x, y, z


def _up_is_y(camera: Camera) -> bool:
    """Whether looking at ``camera``'s target with +Y up gives its pose."""
    try:
        upright = Camera.look_at(camera.eye, camera.target, fov_y_deg=camera.fov_y_deg)
    except ValueError:  # looking straight up or down
        return False
    return bool(np.allclose(upright.pose, camera.pose, atol=1e-9))
