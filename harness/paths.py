"""Camera paths of the harness: ``client.camera_path``'s (orbit, strafe, turn, files) and
``shake``, a head shake: the eye stays and the view swings about the vertical axis by
``amplitude · sin(2πt / period)``, ±8° at 2.5 Hz (peak 126°/s, four times ``turn``'s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rwarp.client.camera_path import BUILTIN_PATHS, CameraPath, make_path
from rwarp.common.camera import WORLD_UP, Camera

HARNESS_PATHS = (*BUILTIN_PATHS, "shake")


@dataclass(frozen=True)
class ShakePath:
    start: Camera
    amplitude_deg: float = 8.0
    period_s: float = 0.4

    def at(self, time_s: float) -> Camera:
        angle = math.radians(self.amplitude_deg) * math.sin(2.0 * math.pi * time_s / self.period_s)
        return self.start.turned(WORLD_UP, angle)


def harness_path(spec: str, start: Camera) -> CameraPath:
    """``shake`` or whatever ``client.camera_path.make_path`` knows."""
    return ShakePath(start) if spec == "shake" else make_path(spec, start)
