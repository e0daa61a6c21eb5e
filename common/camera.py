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

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DEFAULT_NEAR = 0.05
DEFAULT_FAR = 500.0
WORLD_UP = np.array([0.0, 1.0, 0.0])  # +Y; read-only
WORLD_UP.setflags(write=False)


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
    """A pinhole camera: its pose, a rigid world-to-camera matrix (the one representation, from
    the client's input to the server's render and back: ``eye`` and the axes are read off it),
    and its vertical field of view and clip planes. ``look_at`` places one by eye and target."""

    pose: FloatArray
    fov_y_deg: float = 60.0
    near: float = DEFAULT_NEAR
    far: float = DEFAULT_FAR
    focus: float = 1.0  # distance to the point looked at (``target``): orbits turn about it

    def __post_init__(self) -> None:
        pose = np.array(self.pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be a finite 4x4 matrix, got shape {pose.shape}")
        if not is_rigid(pose):
            raise ValueError("pose must be a rigid world-to-camera matrix")
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        if not 0.0 < float(self.fov_y_deg) < 179.0:
            raise ValueError(f"fov_y_deg must be in (0, 179), got {self.fov_y_deg}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near} far={self.far}")
        if not 0.0 < self.focus < math.inf:
            raise ValueError(f"focus must be a positive distance, got {self.focus}")

    @classmethod
    def look_at(
        cls,
        eye: object,
        target: object,
        up: object = (0.0, 1.0, 0.0),
        fov_y_deg: float = 60.0,
        near: float = DEFAULT_NEAR,
        far: float = DEFAULT_FAR,
    ) -> Camera:
        """The camera at ``eye`` looking at ``target``, ``up`` giving the image's +Y side."""
        focus = float(np.linalg.norm(_vec3(target, "target") - _vec3(eye, "eye")))
        return cls(look_at_view(eye, target, up), fov_y_deg, near, far, focus or 1.0)

    @classmethod
    def from_view(
        cls,
        view: FloatArray,
        fov_y_deg: float,
        near: float = DEFAULT_NEAR,
        far: float = DEFAULT_FAR,
    ) -> Camera:
        """The camera of a (nearly, see ``is_rigid``) rigid ``view``, its rotation made exactly
        orthonormal and its eye kept."""
        view = np.asarray(view, dtype=np.float64)
        if view.shape != (4, 4) or not is_rigid(view):
            raise ValueError("view must be a rigid world-to-camera matrix")
        u, _, vt = np.linalg.svd(view[:3, :3])
        pose = np.eye(4)
        pose[:3, :3] = u @ vt
        pose[:3, 3] = -pose[:3, :3] @ eye_from_view(view)
        return cls(pose, fov_y_deg, near, far)

    @property
    def eye(self) -> FloatArray:
        return eye_from_view(self.pose)

    @property
    def forward(self) -> FloatArray:
        """The unit viewing direction (the camera's -Z axis) in world space."""
        return -self.pose[2, :3]

    @property
    def target(self) -> FloatArray:
        """The point looked at, ``focus`` ahead of the eye."""
        return self.eye + self.focus * self.forward

    @property
    def up(self) -> FloatArray:
        return self.pose[1, :3].copy()

    def basis(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World-space (right, up, back) unit vectors: the camera's +X, +Y and +Z axes."""
        return self.pose[0, :3].copy(), self.pose[1, :3].copy(), self.pose[2, :3].copy()

    def view(self) -> FloatArray:
        """World-to-camera matrix (a copy of the pose)."""
        return self.pose.copy()

    def proj(self, aspect: float) -> FloatArray:
        """OpenGL perspective matrix for width/height ratio ``aspect``."""
        return perspective(self.fov_y_deg, aspect, self.near, self.far)

    def with_fov(self, fov_y_deg: float) -> Camera:
        return replace(self, fov_y_deg=fov_y_deg)

    def moved(self, offset: object) -> Camera:
        """This camera with its eye moved by ``offset`` (world space), turned the same way."""
        return self.placed(self.eye + _vec3(offset, "offset"))

    def placed(self, eye: object) -> Camera:
        """This camera with its eye at ``eye``, turned the same way."""
        pose = self.pose.copy()
        pose[:3, 3] = -pose[:3, :3] @ _vec3(eye, "eye")
        return replace(self, pose=pose)

    def turned(self, axis: object, angle_rad: float) -> Camera:
        """This camera turned by ``angle_rad`` about the world ``axis`` through its eye."""
        rotation = axis_rotation(_vec3(axis, "axis"), angle_rad)
        pose = self.pose.copy()
        pose[:3, :3] = self.pose[:3, :3] @ rotation.T
        return replace(self, pose=pose).placed(self.eye)


# Where the tools start when not told (rwarp view, the harness, the built-in scenes): just
# outside the built-in room's open side, above its floor, looking down into it.
START_EYE = (0.0, 5.0, 9.0)
START_TARGET = (0.0, 1.0, -1.0)
START_FOV_DEG = 60.0


def start_camera() -> Camera:
    """The camera at ``START_EYE`` looking at ``START_TARGET`` through ``START_FOV_DEG``."""
    return Camera.look_at(np.array(START_EYE), np.array(START_TARGET), fov_y_deg=START_FOV_DEG)


def look_at_view(eye: object, target: object, up: object = (0.0, 1.0, 0.0)) -> FloatArray:
    """The rigid world-to-camera matrix of a camera at ``eye`` looking at ``target``."""
    eye_, target_, up_ = _vec3(eye, "eye"), _vec3(target, "target"), _vec3(up, "up")
    forward = target_ - eye_
    if np.linalg.norm(forward) < 1e-12:
        raise ValueError("eye and target must differ")
    if np.linalg.norm(np.cross(forward, up_)) < 1e-9 * np.linalg.norm(forward):
        raise ValueError("up must not be parallel to the viewing direction")
    back = normalize(eye_ - target_)
    right = normalize(np.cross(up_, back))
    rotation = np.stack([right, np.cross(back, right), back])
    view = np.eye(4)
    view[:3, :3] = rotation
    view[:3, 3] = -rotation @ eye_
    return view


def axis_rotation(axis: FloatArray, angle_rad: float) -> FloatArray:
    """The 3x3 rotation by ``angle_rad`` about ``axis`` (right-handed; Rodrigues' formula)."""
    k = normalize(np.asarray(axis, dtype=np.float64))
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rotation: FloatArray = np.eye(3) + math.sin(angle_rad) * cross
    rotation += (1.0 - math.cos(angle_rad)) * (cross @ cross)
    return rotation


def is_rigid(view: FloatArray, tolerance: float = 1e-4) -> bool:
    """Whether ``view`` is a rotation plus translation (within ``tolerance``)."""
    rotation = view[:3, :3]
    return bool(
        np.allclose(view[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6)
        # Entries of an orthonormal matrix are at most 1: checked first, so that huge (finite)
        # ones cannot overflow the product below.
        and np.abs(rotation).max() <= 1.0 + tolerance
        and np.allclose(rotation @ rotation.T, np.eye(3), atol=tolerance)
        and np.linalg.det(rotation) > 0.0
    )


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


def frustum(proj: FloatArray) -> tuple[float, float, float]:
    """(fov_y_deg, near, far) of an OpenGL perspective matrix; the default planes when its
    depth terms are not a finite near < far."""
    fov = float(np.degrees(2.0 * np.arctan(1.0 / proj[1, 1])))
    a, b = float(proj[2, 2]), float(proj[2, 3])
    if a in (1.0, -1.0):
        return fov, DEFAULT_NEAR, DEFAULT_FAR
    near, far = b / (a - 1.0), b / (a + 1.0)
    if not (0.0 < near < far < math.inf):
        return fov, DEFAULT_NEAR, DEFAULT_FAR
    return fov, near, far


def ray_basis(view: FloatArray, proj: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """World vectors (per NDC x, per NDC y, forward) whose sum ``x dx + y dy + f`` is the ray
    through NDC point (x, y): the raytracer's and the warp's camera rays."""
    rotation_to_world = view[:3, :3].T
    return (
        rotation_to_world[:, 0] / proj[0, 0],
        rotation_to_world[:, 1] / proj[1, 1],
        -rotation_to_world[:, 2],
    )


def pixel_to_ray(view: FloatArray, proj: FloatArray, width: int, height: int) -> FloatArray:
    """3x3 matrix taking (column, row, 1) at a pixel corner of a ``width`` x ``height`` image
    to its world ray (not normalised): column 0 is per column, 1 per row, 2 the ray at (0, 0)."""
    per_x, per_y, forward = ray_basis(view, proj)
    columns = (2.0 / width * per_x, -2.0 / height * per_y, forward - per_x + per_y)
    matrix: FloatArray = np.stack(columns, axis=-1)
    return matrix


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


Margin = float | tuple[float, float]  # one for both axes, or (sideways, up/down)


def guard_band(
    camera: Camera, width: int, height: int, margin: Margin, density: float = 1.0
) -> tuple[Camera, int, int]:
    """The reference camera and size that render a guard band around a display view.

    ``margin`` widens the image plane by about that fraction on every side (0.2: the
    reference sees 20 % of the display's half-width beyond each edge), at exactly the
    display's pixel density: the band is a whole number of pixels on each side and the field
    of view is widened to match, so the reference's pixel centres line up with the display's
    (an odd band would offset every pixel by half a pixel). The warp can then turn by up to
    ``atan((1 + margin) t) - atan(t)`` without black edges, with ``t`` the tangent of the
    display's half field of view along that axis (60 degrees vertical at 16:9 and margin
    0.2: about 4.7 degrees up/down and 5.2 degrees sideways).

    ``margin`` may be two: sideways and up/down. ``density`` < 1 renders the same field at
    that fraction of the pixels per side (the adaptive guard band, ``rwarp.server.adaptive_guard``);
    the pixel centres no longer line up.
    """
    if not 0.05 <= density <= 1.0:
        raise ValueError(f"guard band density must be in [0.05, 1], got {density}")
    ref_width, ref_height = guard_band_size(width, height, margin)
    tan_half = np.tan(np.radians(camera.fov_y_deg) / 2.0) * ref_height / height
    fov = float(np.degrees(2.0 * np.arctan(tan_half)))
    if fov >= 179.0:
        raise ValueError(f"guard band margin {margin} widens the field of view past 179 degrees")
    if density < 1.0:
        ref_width = max(1, int(ref_width * density))  # rounded down: within the budget
        ref_height = max(1, int(ref_height * density))
    return camera.with_fov(fov), ref_width, ref_height


def guard_band_size(width: int, height: int, margin: Margin) -> tuple[int, int]:
    """The reference size ``guard_band`` renders: a whole number of pixels on each side."""
    margin_x, margin_y = (margin, margin) if isinstance(margin, float | int) else margin
    for value in (margin_x, margin_y):
        if not 0.0 <= value <= 2.0:
            raise ValueError(f"guard band margin must be in [0, 2], got {value}")
    band_x = int(width * margin_x / 2.0 + 0.5)
    band_y = int(height * margin_y / 2.0 + 0.5)
    return width + 2 * band_x, height + 2 * band_y
