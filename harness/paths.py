"""Camera paths of the harness: ``client.camera_path``'s (orbit, strafe, turn, files) and
``shake``, a head shake: the eye stays and the view swings about the vertical axis by
``amplitude · sin(2πt / period)``, ±8° at 2.5 Hz (peak 126°/s, four times ``turn``'s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rwarp.client.camera_path import BUILTIN_PATHS, CameraPath, make_path
from rwarp.common.camera import Camera, normalize

HARNESS_PATHS = (*BUILTIN_PATHS, "shake")


@dataclass(frozen=True)
class ShakePath:
    start: Camera
    amplitude_deg: float = 8.0
    period_s: float = 0.4

    def at(self, time_s: float) -> Camera:
        axis = normalize(self.start.up)
        angle = math.radians(self.amplitude_deg) * math.sin(2.0 * math.pi * time_s / self.period_s)
        forward = self.start.target - self.start.eye
        # Rodrigues' rotation of the view direction about the up axis.
        turned = (
            forward * math.cos(angle)
            + np.cross(axis, forward) * math.sin(angle)
            + axis * float(axis @ forward) * (1.0 - math.cos(angle))
        )
        start = self.start
        return Camera(
            start.eye, start.eye + turned, start.up, start.fov_y_deg, start.near, start.far
        )


def harness_path(spec: str, start: Camera) -> CameraPath:
    """``shake`` or whatever ``client.camera_path.make_path`` knows."""
    return ShakePath(start) if spec == "shake" else make_path(spec, start)
