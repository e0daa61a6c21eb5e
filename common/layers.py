"""The layered G-buffer that the server renders for one reference camera.

One ``LayerSet`` is what a client needs to warp a frame: the per-pixel layers of
DESIGN.md section 2 plus the camera they were rendered at. It is the in-memory form of
``layers.npz`` (format documented in ``docs/layers.md``).

Conventions:

* Colour layers are linear RGB, float32, shape (H, W, 3); row 0 is the top of the image.
* ``diffuse_position`` is the world position of the primary hit. Where ``background`` is
  set there is no hit and it holds the unit ray direction instead (a point at infinity).
* ``reflected_position`` is the world position of the reflected hit. Where
  ``reflection_escaped`` is set it holds the unit reflected direction instead. Where the
  surface does not reflect (``reflectivity == 0``) it, ``reflected_color`` and the flag are 0.
* ``normal`` is the interpolated shading normal, turned to face the viewer; 0 on background.
  ``reflection_normal`` is the normal the reflection ray was traced with: the smoothed normal
  when the server smoothed normals, otherwise equal to ``normal``.
* ``object_id`` indexes the scene's object list; -1 on background.
* ``final = (1 - k) * diffuse_color + k * reflected_color`` with ``k = reflectivity``.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import eye_from_view
from rwarp.common.frame_codec import FrameDecoder, encode_frame
from rwarp.common.packed_frame import QUANTISATION, PackedFrame
from rwarp.common.protocol_checks import ProtocolError

COLOR_LAYERS = ("diffuse_color", "reflected_color", "final")
VECTOR_LAYERS = ("diffuse_position", "normal", "reflection_normal", "reflected_position")
SCALAR_LAYERS = ("reflectivity",)
MASK_LAYERS = ("background", "reflection_escaped")
ID_LAYERS = ("object_id",)
SMOOTHING_MODES = ("off", "thesis", "aware")
NPZ_MAGIC = b"PK\x03\x04"  # an .npz is a zip archive
# Scenes with glass: the lossless packed frame of the same raytrace rides along as entries
# ``packed_<plane>`` and ``packed_reflectivity``, ``packed_glass`` (docs/layers.md "The
# packed frame"): the refraction layer exists only as its words, and ``rwarp warp`` warps it.
PACKED_PREFIX = "packed_"


class LayerFormatError(ValueError):
    """A layer set (or a layers.npz file) does not have the documented shape or types."""


@dataclass
class LayerSet:
    """All layers of one reference view plus its camera."""

    diffuse_color: NDArray[np.float32]
    diffuse_position: NDArray[np.float32]
    normal: NDArray[np.float32]
    reflection_normal: NDArray[np.float32]
    reflected_color: NDArray[np.float32]
    reflected_position: NDArray[np.float32]
    reflectivity: NDArray[np.float32]
    object_id: NDArray[np.int32]
    background: NDArray[np.bool_]
    reflection_escaped: NDArray[np.bool_]
    final: NDArray[np.float32]
    view: NDArray[np.float64]
    proj: NDArray[np.float64]
    eye: NDArray[np.float64]
    smooth_normals: str = "off"
    # Scenes with glass: plane name (and "reflectivity", "glass") -> the arrays of the lossless
    # packed frame of the same raytrace, whose glass planes are the refraction layer.
    packed: dict[str, NDArray[np.generic]] | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def height(self) -> int:
        return int(self.final.shape[0])

    @property
    def width(self) -> int:
        return int(self.final.shape[1])

    def validate(self) -> None:
        """Raise ``LayerFormatError`` naming the first layer that is malformed."""
        if self.final.ndim != 3:
            raise LayerFormatError(f"final must have shape (H, W, 3), got {self.final.shape}")
        size = self.final.shape[:2]
        expected: dict[str, tuple[tuple[int, ...], type]] = {}
        for name in COLOR_LAYERS + VECTOR_LAYERS:
            expected[name] = ((*size, 3), np.float32)
        expected["reflectivity"] = (size, np.float32)
        expected["object_id"] = (size, np.int32)
        for name in MASK_LAYERS:
            expected[name] = (size, np.bool_)
        expected["view"] = ((4, 4), np.float64)
        expected["proj"] = ((4, 4), np.float64)
        expected["eye"] = ((3,), np.float64)
        for name, (shape, dtype) in expected.items():
            array = getattr(self, name)
            if not isinstance(array, np.ndarray):
                raise LayerFormatError(f"{name} must be a numpy array, got {type(array).__name__}")
            if array.shape != shape:
                raise LayerFormatError(f"{name} must have shape {shape}, got {array.shape}")
            if array.dtype != dtype:
                raise LayerFormatError(f"{name} must be {np.dtype(dtype)}, got {array.dtype}")
        for name in ("view", "proj", "eye"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise LayerFormatError(f"{name} must be finite")
        if self.smooth_normals not in SMOOTHING_MODES:
            raise LayerFormatError(
                f"smooth_normals must be one of {SMOOTHING_MODES}, got {self.smooth_normals!r}"
            )
        if not np.allclose(
            eye_from_view(self.view), self.eye, atol=1e-6 * (1 + np.abs(self.eye).max())
        ):
            raise LayerFormatError("eye does not match the camera position encoded in view")
        if self.packed is not None:
            self.packed_frame()  # raises naming what is wrong

    def packed_frame(self) -> PackedFrame | None:
        """The packed frame that rides along (scenes with glass), or None."""
        if self.packed is None:
            return None
        arrays = dict(self.packed)
        tables = {name: arrays.pop(name, None) for name in ("reflectivity", "glass")}
        for name, table in tables.items():
            if table is None and name == "glass":
                continue
            if not isinstance(table, np.ndarray) or table.dtype != np.float32:
                raise LayerFormatError(f"{PACKED_PREFIX}{name} must be a float32 array")
        for name, plane in arrays.items():
            if not isinstance(plane, np.ndarray) or plane.dtype != np.uint32:
                raise LayerFormatError(f"{PACKED_PREFIX}{name} must be a uint32 array")
        try:
            return PackedFrame(
                self.width, self.height, arrays, tables["reflectivity"],  # type: ignore[arg-type]
                QUANTISATION["lossless"], self.view, self.proj, self.smooth_normals,
                tables["glass"],  # type: ignore[arg-type]
            )  # fmt: skip
        except ValueError as error:
            raise LayerFormatError(f"packed frame: {error}") from None


# zlib level 1 instead of numpy's 6: at 1280x720 1.1 s instead of 1.9 s for a file 2 % larger
# (18.8 against 18.4 MB); np.load reads both, it is the same .npz format.
NPZ_DEFLATE_LEVEL = 1


def save_npz(path: str | Path, layers: LayerSet) -> None:
    """Write ``layers`` to ``path`` (a compressed ``.npz`` numpy reads, no pickles)."""
    arrays = {f.name: getattr(layers, f.name) for f in fields(layers) if f.name != "packed"}
    arrays["smooth_normals"] = np.array(layers.smooth_normals)
    for name, array in (layers.packed or {}).items():
        arrays[PACKED_PREFIX + name] = array
    with zipfile.ZipFile(
        path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=NPZ_DEFLATE_LEVEL
    ) as archive:
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)


def load_npz(path: str | Path) -> LayerSet:
    """Read a ``layers.npz``; raises ``LayerFormatError`` naming what is missing or malformed."""
    try:
        # Opened here so the file is closed even when numpy rejects it half-way.
        with open(path, "rb") as handle:
            if handle.read(4) != NPZ_MAGIC:  # numpy would suggest allow_pickle: unsafe advice
                raise LayerFormatError(
                    f"{path}: not a layers.npz (that is a zip archive of numpy arrays, as "
                    "rwarp render writes; this file is not a zip archive)"
                )
            handle.seek(0)
            with np.load(handle, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
    except LayerFormatError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise LayerFormatError(f"{path}: not a readable layers.npz ({error})") from error
    names = [f.name for f in fields(LayerSet) if f.name != "packed"]
    missing = [name for name in names if name not in arrays]
    if missing:
        raise LayerFormatError(f"{path}: missing layer(s) {', '.join(missing)}")
    kwargs: dict[str, object] = {name: arrays[name] for name in names}
    kwargs["smooth_normals"] = str(arrays["smooth_normals"])
    packed = {
        name.removeprefix(PACKED_PREFIX): array
        for name, array in arrays.items()
        if name.startswith(PACKED_PREFIX)
    }
    kwargs["packed"] = packed or None
    try:
        layers = LayerSet(**kwargs)  # type: ignore[arg-type]
        _check_words(layers.packed_frame())
    except LayerFormatError as error:
        raise LayerFormatError(f"{path}: {error}") from error
    return layers


def _check_words(frame: PackedFrame | None) -> None:
    """Refuse a packed frame whose words or tables a client's frame decoder would refuse
    (reserved bits, ids past the table, NaN distances, glass bits the glass table denies,
    values out of range), by running that decoder on it: one set of checks for the wire and
    for files."""
    if frame is None:
        return
    try:
        FrameDecoder().decode(encode_frame(frame))
    except ProtocolError as error:
        raise LayerFormatError(PACKED_PREFIX + str(error).removeprefix("payload.")) from None


def packed_arrays(frame: PackedFrame) -> dict[str, NDArray[np.generic]]:
    """The entries of ``frame`` for ``LayerSet.packed`` (its planes, its tables)."""
    arrays: dict[str, NDArray[np.generic]] = dict(frame.planes)
    arrays["reflectivity"] = frame.reflectivity
    if frame.glass is not None:
        arrays["glass"] = frame.glass
    return arrays
