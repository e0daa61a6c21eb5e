"""One reference frame as the server's GPU packs it: planes of 32-bit words, one per pixel.

The raytracer writes these words directly (``server/shaders/packing.glsl``), the codec
entropy-codes them (``rwarp.common.frame_codec``), and the client's warp reads them back from
textures (``client/shaders/reference.glsl``) -- no pass in between re-reads float layers. The
word formats are documented byte for byte in docs/protocol.md ("Words"):

* ``id_flags``: ``object_id + 1`` in bits 0..23 (0: background), bit 30 set where the
  surface reflects (its reflectivity is above 0), bit 31 where, besides, the reflection
  ray escaped; in frames with glass bits 26..29 flag transmissive, escaped-through, held and
  unfolded paths (docs/protocol.md "Words"), else zero; bits 24..25 zero. (Bit 30 repeats
  what the table says, so that the warp's inner loops need no second look-up.)
* ``depth``: the distance ``t = |diffuse_position - eye|`` at surface pixels (0 on
  background): float32 bits rounded to ``depth_mantissa`` mantissa bits and shifted down by
  the ``23 - depth_mantissa`` bits dropped, or, lossy, the int32 code
  ``round(ln(t) / depth_step)``;
* ``normal``: the octahedral codes of the shading normal, ``u | v << 16`` (``normal_bits``
  each; 0 on background);
* ``reflection_normal`` (only when smoothing changed a code): the codes of the normal the
  reflection was traced with minus ``normal``'s, per 16-bit field, modulo 2**16;
* ``diffuse_color``, ``reflected_color``: ``r | g << 8 | b << 16 | e << 24`` with
  ``colour = code / (2**color_bits - 1) * 2**e`` (``e = 0`` whenever all channels are at
  most 1); the reflected colour is 0 where the surface does not reflect;
* ``reflected_distance``: ``s = |reflected_position - diffuse_position|`` where the
  reflection hit something (0 elsewhere), as ``depth`` with ``distance_mantissa`` or
  ``distance_step``;
* the glass planes (only in frames of scenes with glass, docs/layers.md "Refraction"; 0
  where the primary hit is not transmissive): ``refracted_color`` (a colour word: the light
  that comes through), ``exit_distance`` (the length of the path inside up to where light
  first leaves, as ``reflected_distance``; 0 on thin sheets), ``exit_direction``
  (octahedral codes of the direction the light leaves in) and ``refracted_distance`` (from
  the exit to where that ray ends, 0 where it escaped). Their id flags: bit 29
  transmissive, bit 28 the ray through escaped, bit 27 the path is *held* (it never leaves,
  or only after two or more total reflections inside: the warp keeps its light on the
  surface), bit 26 it is *unfolded* (it reflected totally once inside before it left: exit,
  leaving direction and end are mirrored about that face, so that the exit lies on the
  first inside segment).

``reflectivity`` is the table of ``k`` per object id: reflectivity is a material property;
``glass`` (scenes with glass only) the table of transmission, ior and thin (1 for a sheet).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import eye_from_view

ID_BITS = 24
ID_MASK = (1 << ID_BITS) - 1
REFLECTIVE_BIT = 1 << 30
ESCAPED_BIT = 1 << 31
TRANSMISSIVE_BIT = 1 << 29  # glass frames only
THROUGH_ESCAPED_BIT = 1 << 28
HELD_BIT = 1 << 27
UNFOLDED_BIT = 1 << 26
GLASS_BITS = TRANSMISSIVE_BIT | THROUGH_ESCAPED_BIT | HELD_BIT | UNFOLDED_BIT
RESERVED_MASK = ~(ID_MASK | REFLECTIVE_BIT | ESCAPED_BIT | GLASS_BITS) & 0xFFFFFFFF
MAX_OBJECTS = ID_MASK - 1  # ids 0 .. MAX_OBJECTS - 1 fit beside the background's 0
MAX_EXPONENT = 64  # colour words: e in 0..MAX_EXPONENT (values up to 2**64)
CORE_PLANES = ("id_flags", "depth", "normal", "diffuse_color")
REFLECTION_PLANES = ("reflected_color", "reflected_distance")
PLANE_NAMES = (*CORE_PLANES, "reflection_normal", *REFLECTION_PLANES)
GLASS_PLANES = ("refracted_color", "exit_distance", "exit_direction", "refracted_distance")
# The planes a frame may hold, in the order the raytracer writes them (glass last, and only
# for scenes with glass, so that the others keep their places and sizes).
ALL_PLANE_NAMES = (*PLANE_NAMES, *GLASS_PLANES)
GLASS_COLUMNS = ("transmission", "ior", "thin")  # the glass table, one row per object


def word_defines() -> dict[str, str]:
    """The word constants above as the GLSL that writes and reads the words ``#define``s
    them (``server/shaders/packing.glsl``, ``client/shaders/reference.glsl``), so that they
    are written only here."""
    words = {
        "ID_MASK": ID_MASK,
        "REFLECTIVE_BIT": REFLECTIVE_BIT,
        "ESCAPED_BIT": ESCAPED_BIT,
        "TRANSMISSIVE_BIT": TRANSMISSIVE_BIT,
        "THROUGH_ESCAPED_BIT": THROUGH_ESCAPED_BIT,
        "HELD_BIT": HELD_BIT,
        "UNFOLDED_BIT": UNFOLDED_BIT,
    }
    return {
        **{name: f"{value:#010x}u" for name, value in words.items()},
        "MAX_EXPONENT": str(MAX_EXPONENT),
    }


@dataclass(frozen=True)
class Quantisation:
    """How a codec turns values into words (the same numbers the blob headers carry)."""

    normal_bits: int = 16
    depth_step: float | None = None  # None: float32 bits; else codes of ln(t) / step
    distance_step: float | None = None
    color_bits: int = 8
    jpeg_colors: bool = False  # lossy: colour words travel as JPEG (8-bit codes only)
    # Mantissa bits kept of float32 distances (23: exact). 20 keeps positions within the
    # documented 1e-6 relative bound; 16 keeps the reflected distance's error (7.6e-6 of it)
    # far below what 16-bit normals already cause (2.2e-4 of it). Measured: 40 % and 50 %
    # fewer bytes than exact floats (bench/codec.py).
    depth_mantissa: int = 20
    distance_mantissa: int = 16


QUANTISATION = {
    "lossless": Quantisation(),
    # Steps and bits from the sweeps of bench/codec.py and the harness (BENCHMARKS.md, "Thin
    # links"): coarser than this, the warp to a moved camera loses more than 0.15 dB.
    "lossy": Quantisation(8, 4e-3, 3.2e-2, 8, True, depth_mantissa=23, distance_mantissa=23),
}


@dataclass
class PackedFrame:
    """The planes of one reference frame (width x height = the reference resolution)."""

    width: int
    height: int
    planes: dict[str, NDArray[np.uint32]]  # (H, W) each, names from PLANE_NAMES
    reflectivity: NDArray[np.float32]  # k of object id i at index i
    quantisation: Quantisation = field(default_factory=Quantisation)
    # The reference camera (as in a Frame's header) and how reflection normals were made;
    # the warp needs them, the codec does not.
    view: NDArray[np.float64] | None = None
    proj: NDArray[np.float64] | None = None
    smooth_normals: str = "off"
    # Scenes with glass: (objects, 3) float32, GLASS_COLUMNS per object id; the frame then
    # holds the glass planes.
    glass: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        missing = [name for name in CORE_PLANES if name not in self.planes]
        if missing:
            raise ValueError(f"a packed frame needs the plane {missing[0]}")
        for name, plane in self.planes.items():
            if name not in ALL_PLANE_NAMES:
                raise ValueError(f"{name} is not a plane name")
            if plane.shape != (self.height, self.width) or plane.dtype != np.uint32:
                raise ValueError(
                    f"plane {name} must be uint32 of shape {(self.height, self.width)}"
                )
        if self.reflectivity.ndim != 1 or not 1 <= len(self.reflectivity) <= MAX_OBJECTS:
            raise ValueError(f"reflectivity must be a table of 1..{MAX_OBJECTS} values")
        if self.glass is not None:
            if self.glass.shape != (len(self.reflectivity), len(GLASS_COLUMNS)):
                raise ValueError(f"glass must have {len(GLASS_COLUMNS)} columns per object")
            absent = [name for name in GLASS_PLANES if name not in self.planes]
            if absent:
                raise ValueError(f"a frame with glass needs the plane {absent[0]}")

    @property
    def reflects(self) -> bool:
        """Whether any object reflects (then the reflection planes are part of the frame):
        glass does, by Fresnel's share, whatever its reflectivity."""
        return bool(np.any(self.reflectivity > 0.0)) or self.glass is not None

    @property
    def smoothed(self) -> bool:
        """Whether the reflection normals differ from the shading normals anywhere."""
        return "reflection_normal" in self.planes

    def nbytes(self) -> int:
        return sum(plane.nbytes for plane in self.planes.values())

    def camera(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(view, proj, eye)``, the eye read off ``view``; ``ValueError`` for a frame that
        does not carry its camera."""
        if self.view is None or self.proj is None:
            raise ValueError("the frame must carry the camera it was rendered at")
        return self.view, self.proj, eye_from_view(self.view)
