"""Camera paths of the harness: ``rwarp.client.camera_path``'s (orbit, strafe, turn, files) and

* ``shake``, a head shake: the eye stays and the view swings about the vertical axis by
  ``amplitude · sin(2πt / period)``, ±8° at 2.5 Hz (peak 126°/s, four times ``turn``'s);
* ``stopgo``, stop and go: the orbit's circle at 40°/s for 0.5 s, then still for 0.5 s, and
  again (what a pose prediction must not overshoot).
"""

from __future__ import annotations

from dataclasses import dataclass

from rwarp.client.camera_path import CameraPath, OrbitPath, TurnPath, make_path
from rwarp.common.camera import Camera


@dataclass(frozen=True)
class StopGoPath:
    start: Camera
    degrees_per_s: float = 40.0
    moving_s: float = 0.5
    still_s: float = 0.5

    def at(self, time_s: float) -> Camera:
        period = self.moving_s + self.still_s
        laps, into = divmod(max(time_s, 0.0), period)
        moved_s = laps * self.moving_s + min(into, self.moving_s)
        return OrbitPath(self.start, self.degrees_per_s).at(moved_s)


def harness_path(spec: str, start: Camera) -> CameraPath:
    """``shake``, ``stopgo`` or whatever ``rwarp.client.camera_path.make_path`` knows."""
    if spec == "shake":
        return TurnPath(start, amplitude_deg=8.0, period_s=0.4)  # a faster, smaller turn
    if spec == "stopgo":
        return StopGoPath(start)
    return make_path(spec, start)
