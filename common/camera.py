"""Camera math shared by the server (ray generation) and the client (re-projection).

Conventions, used everywhere in rwarp:

* World space is right-handed with +Y up.
* The camera looks down its local -Z axis; +X is right and +Y is up in the image.
* ``view`` maps world to camera coordinates (a rigid 4x4 matrix).
* ``proj`` is OpenGL's symmetric perspective matrix: normalised device z is in [-1, 1],
  -1 at the near plane.
* Images are stored row-major with row 0 at the *top*. Pixel (row i, col j) is sampled
  through its centre, at NDC ``x = (j + 0.5) / W * 2 - 1`` and ``y = 1 - (i + 0.5) / H * 2``.
* A point "at infinity" in direction ``d`` is the homogeneous point ``(d, 0)``; it projects
  through the same matrices (translation drops out), which is how background pixels warp.

All functions take and return float64 numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DEFAULT_NEAR = 0.05
DEFAULT_FAR = 500.0


def _vec3(value: object, name: str) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return array


def normalize(v: FloatArray) -> FloatArray:
    """Normalise vectors along the last axis; zero vectors stay zero."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(length > 0.0, v / np.where(length > 0.0, length, 1.0), 0.0)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera placed with eye/target/up and a vertical field of view."""

    eye: FloatArray
    target: FloatArray
    up: FloatArray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_y_deg: float = 60.0
    near: float = DEFAULT_NEAR
    far: float = DEFAULT_FAR

    def __post_init__(self) -> None:
        object.__setattr__(self, "eye", _vec3(self.eye, "eye"))
        object.__setattr__(self, "target", _vec3(self.target, "target"))
        object.__setattr__(self, "up", _vec3(self.up, "up"))
        if not 0.0 < float(self.fov_y_deg) < 179.0:
            raise ValueError(f"fov_y_deg must be in (0, 179), got {self.fov_y_deg}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near} far={self.far}")
        forward = self.target - self.eye
        if np.linalg.norm(forward) < 1e-12:
            raise ValueError("eye and target must differ")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-9 * np.linalg.norm(forward):
            raise ValueError("up must not be parallel to the viewing direction")

    def basis(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World-space (right, up, back) unit vectors: the camera's +X, +Y and +Z axes."""
        back = normalize(self.eye - self.target)
        right = normalize(np.cross(self.up, back))
        true_up = np.cross(back, right)
        return right, true_up, back

    def view(self) -> FloatArray:
        """World-to-camera matrix."""
        right, up, back = self.basis()
        rotation = np.stack([right, up, back])
        view = np.eye(4)
        view[:3, :3] = rotation
        view[:3, 3] = -rotation @ self.eye
        return view

    def proj(self, aspect: float) -> FloatArray:
        """OpenGL perspective matrix for width/height ratio ``aspect``."""
        return perspective(self.fov_y_deg, aspect, self.near, self.far)

    def with_fov(self, fov_y_deg: float) -> Camera:
        return Camera(self.eye, self.target, self.up, fov_y_deg, self.near, self.far)


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> FloatArray:
    """OpenGL's perspective projection (NDC z in [-1, 1])."""
    f = 1.0 / np.tan(np.radians(fov_y_deg) / 2.0)
    proj = np.zeros((4, 4))
    proj[0, 0] = f / aspect
    proj[1, 1] = f
    proj[2, 2] = (far + near) / (near - far)
    proj[2, 3] = 2.0 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


def pixel_ndc(width: int, height: int) -> tuple[FloatArray, FloatArray]:
    """NDC x and y of every pixel centre, each of shape (height, width)."""
    x = (np.arange(width) + 0.5) / width * 2.0 - 1.0
    y = 1.0 - (np.arange(height) + 0.5) / height * 2.0
    return np.broadcast_to(x, (height, width)), np.broadcast_to(y[:, None], (height, width))


def primary_ray_directions(
    view: FloatArray, proj: FloatArray, width: int, height: int
) -> FloatArray:
    """Unit world-space directions of the rays through every pixel centre, (H, W, 3)."""
    x, y = pixel_ndc(width, height)
    camera_dir = np.stack([x / proj[0, 0], y / proj[1, 1], -np.ones_like(x)], axis=-1)
    rotation_to_world = view[:3, :3].T
    return normalize(camera_dir @ rotation_to_world.T)


def eye_from_view(view: FloatArray) -> FloatArray:
    """Camera position in world space recovered from a rigid world-to-camera matrix."""
    return -view[:3, :3].T @ view[:3, 3]


def project(
    points: FloatArray, w: FloatArray | float, view: FloatArray, proj: FloatArray
) -> FloatArray:
    """Clip-space coordinates (..., 4) of homogeneous world points ``(points, w)``."""
    w_array = np.broadcast_to(np.asarray(w, dtype=np.float64), points.shape[:-1])
    homogeneous = np.concatenate([points, w_array[..., None]], axis=-1)
    return homogeneous @ (proj @ view).T


def clip_to_pixel(clip: FloatArray, width: int, height: int) -> FloatArray:
    """Continuous (row, col) image coordinates of clip-space points; pixel centres are at +0.5."""
    ndc = clip[..., :2] / clip[..., 3:4]
    col = (ndc[..., 0] + 1.0) * 0.5 * width
    row = (1.0 - ndc[..., 1]) * 0.5 * height
    return np.stack([row, col], axis=-1)


def guard_band(camera: Camera, width: int, height: int, margin: float) -> tuple[Camera, int, int]:
    """The reference camera and size that render a guard band around a display view.

    ``margin`` widens the image plane by about that fraction on every side (0.2: the
    reference sees 20 % of the display's half-width beyond each edge), at exactly the
    display's pixel density: the band is a whole number of pixels on each side and the field
    of view is widened to match, so the reference's pixel centres line up with the display's
    (an odd band would offset every pixel by half a pixel). The warp can then turn by up to
    ``atan((1 + margin) t) - atan(t)`` without black edges, with ``t`` the tangent of the
    display's half field of view along that axis (60 degrees vertical at 16:9 and margin
    0.2: about 4.7 degrees up/down and 5.2 degrees sideways).
    """
    ref_width, ref_height = guard_band_size(width, height, margin)
    tan_half = np.tan(np.radians(camera.fov_y_deg) / 2.0) * ref_height / height
    fov = float(np.degrees(2.0 * np.arctan(tan_half)))
    if fov >= 179.0:
        raise ValueError(f"guard band margin {margin} widens the field of view past 179 degrees")
    return camera.with_fov(fov), ref_width, ref_height


def guard_band_size(width: int, height: int, margin: float) -> tuple[int, int]:
    """The reference size ``guard_band`` renders: a whole number of pixels on each side."""
    if not 0.0 <= margin <= 2.0:
        raise ValueError(f"guard band margin must be in [0, 2], got {margin}")
    band_x = int(width * margin / 2.0 + 0.5)
    band_y = int(height * margin / 2.0 + 0.5)
    return width + 2 * band_x, height + 2 * band_y
