"""Scene files are loaded once per version (mtime, size) and a broken change keeps the last
good version in service; real server on loopback, a mesh scene in a ``--scene-dir``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from rwarp.common.protocol import Frame
from tests.common.codec_cases import decode_frame
from tests.server.app_harness import Client, look_at
from tests.server.test_scene_loader import TETRAHEDRON_FACES, TETRAHEDRON_VERTICES, write_obj
from tests.servers import ServerUnderTest

CAMERA = look_at((0.5, 1.0, 5.0), (0.2, 0.5, 0.5))


def write_tetra_scene(folder: Path, albedo: list[float]) -> None:
    mesh = {"type": "mesh", "path": "tetra.obj", "material": {"albedo": albedo}}
    scene = {"camera": {"eye": [0, 1, 5], "target": [0, 0, 0]}, "objects": [mesh]}
    path = folder / "tetra.json"
    path.write_text(json.dumps(scene))
    stat = path.stat()  # a new version even within the file system's time resolution
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))


def frame_for(server: ServerUnderTest, scene: str) -> Frame:
    with Client(server.ws_url) as client:
        client.hello(scene=scene)
        client.camera(1, CAMERA)
        return client.frame()


def colour(frame: Frame) -> np.ndarray:
    planes = decode_frame(frame.payload).planes
    return np.asarray(planes["diffuse_color"])


def test_scene_files_are_read_once_per_version(tmp_path: Path) -> None:
    write_obj(tmp_path / "tetra.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES)
    write_tetra_scene(tmp_path, [0.8, 0.2, 0.2])
    with ServerUnderTest(scene_dir=tmp_path) as server:
        first = colour(frame_for(server, "tetra"))
        # The mesh is not read again for the same version of the scene file.
        (tmp_path / "tetra.obj").write_text("this is not a mesh")
        np.testing.assert_array_equal(colour(frame_for(server, "tetra")), first)
        assert server.get("/scenes")["broken"] == {}

        # A new version of the file is loaded (the mesh with it, so restore that first).
        write_obj(tmp_path / "tetra.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES)
        write_tetra_scene(tmp_path, [0.1, 0.3, 0.9])
        second = colour(frame_for(server, "tetra"))
        assert not np.array_equal(second, first), "the changed scene file was not loaded"

        # A change that breaks the file is reported, and the last good version is served.
        (tmp_path / "tetra.json").write_text('{"camera": ')
        scenes = server.get("/scenes")
        assert "tetra" in scenes["scenes"]
        assert scenes["broken"]["tetra"].startswith("tetra.json: invalid JSON")
        np.testing.assert_array_equal(colour(frame_for(server, "tetra")), second)
