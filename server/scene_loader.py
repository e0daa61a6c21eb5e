"""Scene files to ``Scene``: reads the JSON, loads meshes and environment images.

Everything that can go wrong with a file (missing, unreadable, corrupt, unsupported) raises
``SceneError`` naming the file; library exceptions never escape. Conventions (mesh transform,
flat shading, image scaling) are documented in ``docs/scenes.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from rwarp.common.camera import normalize
from rwarp.common.extras import MissingExtraError, require
from rwarp.common.scene import Environment, Material, Mesh, Scene, SceneObject
from rwarp.common.scene_json import (
    IMAGE_SUFFIXES,
    MESH_SUFFIXES,
    ImageEnvironmentSpec,
    MeshSpec,
    SceneError,
    SceneSpec,
    SkySpec,
    Vec3,
    parse_scene_text,
)
from rwarp.server.environment import procedural_sky

FloatArray = NDArray[np.float64]
ImageArray = NDArray[np.float32]


def load_scene_file(path: Path | str) -> Scene:
    """Read and build the scene in a JSON file; the scene is named after the file's stem.

    Every error message starts with the scene file's path, e.g.
    ``scenes/demo.json: objects[1]: scenes/bunny.obj: mesh file not found``.
    """
    scene_path = Path(path)
    try:
        text = scene_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"{scene_path}: scene file not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SceneError(f"{scene_path}: cannot read scene file ({error})") from None
    try:
        return build_scene(parse_scene_text(text, scene_path.parent), scene_path.stem)
    except SceneError as error:
        raise SceneError(f"{scene_path}: {error}") from None


def build_scene(spec: SceneSpec, name: str) -> Scene:
    """Load the files a ``SceneSpec`` refers to and assemble the resolved ``Scene``.

    A file error is prefixed with the field that named the file (``objects[2]: ...``), an
    open mesh with transmission with its field (``objects[2].material.transmission: ...``).
    """
    objects: list[SceneObject] = []
    for index, item in enumerate(spec.objects):
        if isinstance(item, MeshSpec):
            with _context(f"objects[{index}]"):
                objects.append(load_mesh(item))
        else:
            objects.append(item)
    with _context("environment"):
        environment = load_environment(spec.environment)
    return Scene(spec.camera, spec.light, environment, tuple(objects), name=name)


class _FieldError(SceneError):
    """A ``SceneError`` about a field inside the one ``_context`` names: joined with a dot
    (``objects[2].material.transmission: ...``)."""


@contextmanager
def _context(field_path: str) -> Iterator[None]:
    try:
        yield
    except SceneError as error:
        joint = "." if isinstance(error, _FieldError) else ": "
        raise SceneError(f"{field_path}{joint}{error}") from None


# --- environments ---------------------------------------------------------------------------


def load_environment(spec: SkySpec | ImageEnvironmentSpec) -> Environment:
    if isinstance(spec, SkySpec):
        return Environment(image=procedural_sky(), source="sky")
    image = load_environment_image(spec.path) * np.float32(spec.intensity)
    return Environment(image=image.astype(np.float32), source=str(spec.path))


def load_environment_image(path: Path) -> ImageArray:
    """An image file as linear float32 (H, W, 3), values as stored (8-bit ones divided by 255).

    ``.hdr`` is Radiance RGBE, ``.exr`` OpenEXR (R, G, B channels, or Y for grey), ``.png``
    and ``.jpg``/``.jpeg`` go through Pillow. No gamma is removed.
    """
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise SceneError(
            f"{path}: unsupported image format {suffix or '(none)'!r} "
            f"(expected {', '.join(IMAGE_SUFFIXES)})"
        )
    if not path.is_file():
        raise SceneError(f"{path}: environment image not found")
    if suffix == ".hdr":
        image = read_radiance_hdr(path)
    elif suffix == ".exr":
        image = _read_exr(path)
    else:
        image = _read_pillow_image(path)
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise SceneError(f"{path}: image is empty")
    if not np.all(np.isfinite(image)):
        raise SceneError(f"{path}: image contains non-finite values")
    return image


def _read_exr(path: Path) -> ImageArray:
    try:
        require("exr", "reading an OpenEXR environment")
    except MissingExtraError as error:
        raise SceneError(f"{path}: {error}") from None
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr_file:
            channels = {name: channel.pixels for name, channel in exr_file.channels().items()}
    except Exception as error:  # the binding raises bare RuntimeErrors for any failure
        raise SceneError(f"{path}: cannot read OpenEXR file ({error})") from None
    if all(name in channels for name in "RGB"):
        planes = [channels[name] for name in "RGB"]
    elif "Y" in channels:
        planes = [channels["Y"]] * 3
    else:
        found = ", ".join(sorted(channels)) or "none"
        raise SceneError(f"{path}: OpenEXR file has no R, G, B or Y channels (found {found})")
    return np.stack([np.asarray(plane, dtype=np.float32) for plane in planes], axis=-1)


def _read_pillow_image(path: Path) -> ImageArray:
    try:
        with Image.open(path) as image:
            image.load()
            if image.mode in ("I;16", "I;16B", "I;16L", "I"):
                grey = np.asarray(image, dtype=np.float32) / np.float32(65535.0)
                return np.repeat(grey[..., None], 3, axis=-1)
            rgb = np.asarray(image.convert("RGB"), dtype=np.float32)
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise SceneError(f"{path}: cannot read image ({error})") from None
    return rgb / np.float32(255.0)


# --- Radiance HDR -------------------------------------------------------------------------


def read_radiance_hdr(path: Path) -> ImageArray:
    """Decode a Radiance RGBE ``.hdr`` file into float32 (H, W, 3), top row first.

    Supports the ``32-bit_rle_rgbe`` format with flat or new-style run-length encoded
    scanlines (chosen per scanline, as the format allows) and the resolution lines
    ``-Y H +X W`` (the usual one), ``+Y`` (rows bottom-up) and ``-X`` (columns right to
    left). A pixel ``(r, g, b, e)`` decodes to ``(r, g, b) * 2^(e - 136)``, or 0 when
    ``e == 0``; ``EXPOSURE`` header lines are ignored (values are used as stored).
    """
    try:
        data = path.read_bytes()
    except OSError as error:
        raise SceneError(f"{path}: cannot read file ({error})") from None
    if not data.startswith(b"#?"):
        raise SceneError(f"{path}: not a Radiance HDR file (no '#?' signature)")
    header_end = data.find(b"\n\n")
    resolution_end = data.find(b"\n", header_end + 2)
    if header_end < 0 or resolution_end < 0:
        raise SceneError(f"{path}: truncated Radiance header")
    _check_header(data[:header_end].decode("latin-1").split("\n"), path)
    resolution = data[header_end + 2 : resolution_end].decode("latin-1")
    flip_rows, flip_columns, height, width = _parse_resolution(resolution, path)
    rgbe = _decode_scanlines(data, resolution_end + 1, width, height, path)
    if flip_rows:
        rgbe = rgbe[::-1]
    if flip_columns:
        rgbe = rgbe[:, ::-1]
    return _rgbe_to_float(rgbe)


def _check_header(lines: list[str], path: Path) -> None:
    for line in lines[1:]:
        if line.startswith("FORMAT=") and line[len("FORMAT=") :].strip() != "32-bit_rle_rgbe":
            raise SceneError(f"{path}: unsupported Radiance pixel format {line.strip()!r}")


def _parse_resolution(line: str, path: Path) -> tuple[bool, bool, int, int]:
    """(flip rows, flip columns, height, width) from a resolution line like ``-Y 512 +X 1024``."""
    tokens = line.split()
    valid = (
        len(tokens) == 4
        and tokens[0] in ("-Y", "+Y")
        and tokens[2] in ("+X", "-X")
        and tokens[1].isdigit()
        and tokens[3].isdigit()
    )
    if not valid:
        raise SceneError(f"{path}: unsupported Radiance resolution line {line!r}")
    height, width = int(tokens[1]), int(tokens[3])
    if height == 0 or width == 0:
        raise SceneError(f"{path}: image is empty ({line!r})")
    return tokens[0] == "+Y", tokens[2] == "-X", height, width


def _decode_scanlines(
    data: bytes, position: int, width: int, height: int, path: Path
) -> NDArray[np.uint8]:
    rgbe = np.empty((height, width, 4), dtype=np.uint8)
    for row in range(height):
        marker = data[position : position + 4]
        run_length_encoded = (
            8 <= width < 0x8000
            and len(marker) == 4
            and marker[0] == 2
            and marker[1] == 2
            and (marker[2] << 8 | marker[3]) == width
        )
        if run_length_encoded:
            position = _decode_rle_scanline(data, position + 4, rgbe[row])
        else:
            end = position + 4 * width
            if end > len(data):
                raise SceneError(f"{path}: pixel data ends early, in scanline {row}")
            rgbe[row] = np.frombuffer(data, np.uint8, 4 * width, position).reshape(width, 4)
            position = end
        if position < 0:
            raise SceneError(f"{path}: corrupt run-length data in scanline {row}")
    return rgbe


def _decode_rle_scanline(data: bytes, position: int, row: NDArray[np.uint8]) -> int:
    """Decode one RLE scanline's four channel runs into ``row`` (W, 4); -1 if corrupt.

    Each channel is a sequence of chunks: a count byte ``c > 128`` followed by one value
    repeated ``c - 128`` times, or ``0 < c <= 128`` followed by ``c`` literal values.
    """
    width = row.shape[0]
    channel_values = bytearray(width)
    for channel in range(4):
        filled = 0
        while filled < width:
            if position >= len(data):
                return -1
            count = data[position]
            if count > 128:
                count -= 128
                chunk = data[position + 1 : position + 2] * count
                position += 2
            else:
                chunk = data[position + 1 : position + 1 + count]
                position += 1 + count
            if count == 0 or len(chunk) != count or filled + count > width:
                return -1
            channel_values[filled : filled + count] = chunk
            filled += count
        row[:, channel] = np.frombuffer(channel_values, dtype=np.uint8)
    return position


def _rgbe_to_float(rgbe: NDArray[np.uint8]) -> ImageArray:
    exponent = rgbe[..., 3:4].astype(np.int32)
    factor = np.where(exponent > 0, np.ldexp(1.0, exponent - 136), 0.0)
    return (rgbe[..., :3].astype(np.float64) * factor).astype(np.float32)


# --- meshes ---------------------------------------------------------------------------------


def rotation_matrix(rotate_deg: Vec3) -> FloatArray:
    """``Rz @ Ry @ Rx``: rotate about the fixed world X axis first, then Y, then Z."""
    rx, ry, rz = (math.radians(angle) for angle in rotate_deg)
    cx, sx, cy, sy, cz, sz = (math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry),
                              math.cos(rz), math.sin(rz))  # fmt: skip
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    about_y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    about_z = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    result: FloatArray = about_z @ about_y @ about_x
    return result


def load_mesh(spec: MeshSpec) -> Mesh:
    """Load a mesh file, place it in the world and give it the normals ``spec.smooth`` asks for.

    Smooth: the vertex normals trimesh computes for the loaded mesh, transformed by the inverse
    transpose ``R diag(1 / scale)`` and renormalised. Flat (``smooth = false``): every triangle
    gets its own three vertices whose normals are the world-space face normal, so interpolating
    them yields the face normal; the resulting ``Mesh`` has ``smooth = False``.
    """
    loaded = _read_trimesh(spec.path)
    rotation = rotation_matrix(spec.rotate_deg)
    scale = np.asarray(spec.scale, dtype=np.float64)
    vertices = (np.asarray(loaded.vertices, dtype=np.float64) * scale) @ rotation.T
    vertices = vertices + np.asarray(spec.translate, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if spec.material.transmission > 0.0:
        open_edges = open_edge_count(vertices, faces)
        if open_edges:  # glass must be a solid: light that enters must leave somewhere
            raise _FieldError(
                f"material.transmission: {spec.path.name} is not a closed mesh (a solid): "
                f"{open_edges} of its edges border one face only or more than two"
            )
    if spec.smooth:
        normals = normalize((np.asarray(loaded.vertex_normals, np.float64) / scale) @ rotation.T)
        normals = _replace_zero_normals(vertices, faces, normals)
        return Mesh(vertices, faces, normals, spec.material, smooth=True, name=spec.path.stem)
    return flat_shaded_mesh(vertices, faces, spec.material, spec.path.stem)


def open_edge_count(vertices: FloatArray, faces: NDArray[np.int64]) -> int:
    """How many edges of the mesh do not join exactly two faces, its vertices merged by
    position first: 0 for a closed surface, whatever seams of texture coordinates or normals
    split its vertices in the file."""
    _, merged = np.unique(vertices, axis=0, return_inverse=True)
    corners = merged.reshape(-1)[faces]
    kept = (
        (corners[:, 0] != corners[:, 1])
        & (corners[:, 1] != corners[:, 2])
        & (corners[:, 2] != corners[:, 0])
    )
    corners = corners[kept]  # faces that merging collapsed have no edges
    edges = np.sort(
        np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1
    )
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.count_nonzero(counts != 2))


def _replace_zero_normals(
    vertices: FloatArray, faces: NDArray[np.int64], normals: FloatArray
) -> FloatArray:
    """Give vertices whose adjacent face normals cancel (folded scans) a usable normal.

    Such a vertex takes the normal of its largest adjacent face. This is rare, so a loop.
    """
    zero = np.linalg.norm(normals, axis=1) < 0.5
    if not np.any(zero):
        return normals
    triangles = vertices[faces]
    crosses = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    areas = np.linalg.norm(crosses, axis=1)
    repaired = normals.copy()
    for vertex in np.flatnonzero(zero):
        adjacent = np.flatnonzero(np.any(faces == vertex, axis=1))
        repaired[vertex] = crosses[adjacent[np.argmax(areas[adjacent])]] / areas[adjacent].max()
    return repaired


def flat_shaded_mesh(
    vertices: FloatArray, faces: NDArray[np.int64], material: Material, name: str
) -> Mesh:
    """A ``Mesh`` with one vertex per face corner, each carrying its face's unit normal."""
    corners = vertices[faces].reshape(-1, 3)
    triangles = corners.reshape(-1, 3, 3)
    face_normals = normalize(
        np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    )
    split_faces = np.arange(corners.shape[0], dtype=np.int64).reshape(-1, 3)
    normals = np.repeat(face_normals, 3, axis=0)
    return Mesh(corners, split_faces, normals, material, smooth=False, name=name)


def _read_trimesh(path: Path) -> trimesh.Trimesh:
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SceneError(
            f"{path}: unsupported mesh format {path.suffix or '(none)'!r} "
            f"(expected {', '.join(MESH_SUFFIXES)})"
        )
    if not path.is_file():
        raise SceneError(f"{path}: mesh file not found")
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as error:  # loaders raise anything from KeyError to struct.error
        raise SceneError(f"{path}: cannot read mesh ({type(error).__name__}: {error})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"{path}: file contains no triangles")
    loaded.update_faces(loaded.nondegenerate_faces())
    loaded.remove_unreferenced_vertices()
    if len(loaded.faces) == 0:
        raise SceneError(f"{path}: file contains only degenerate triangles")
    return loaded
