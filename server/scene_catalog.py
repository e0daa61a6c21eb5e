"""The scenes a server offers, by name: the built-ins and the ``*.json`` files of its scene dir.

Clients only ever send a name. It is looked up in the listing the server made itself, so
no text from the network is joined to a path: ``../etc/passwd`` or ``/tmp/x.json`` is simply
not a name in the list. Files whose stem is not a valid scene name (``[A-Za-z0-9_-]{1,64}``)
are left out, and a built-in name wins over a file of the same stem. The folder is listed
again on every call, so files added while the server runs are offered at once.
"""

from __future__ import annotations

import re
from pathlib import Path

from common.scene import Scene
from server.builtin_scenes import BUILTIN_SCENES, builtin_scene
from server.scene_loader import load_scene_file

SCENE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


class UnknownSceneError(LookupError):
    """A name that is not in the catalog."""


class SceneCatalog:
    def __init__(self, scene_dir: Path | None = None) -> None:
        self.scene_dir = scene_dir

    def files(self) -> dict[str, Path]:
        """Scene files by name; names shadowed by a built-in scene are left out."""
        if self.scene_dir is None:
            return {}
        found: dict[str, Path] = {}
        for path in sorted(self.scene_dir.glob("*.json")):
            name = path.stem
            if SCENE_NAME.fullmatch(name) and name not in BUILTIN_SCENES and path.is_file():
                found[name] = path
        return found

    def names(self) -> tuple[str, ...]:
        """Built-in names first, then the scene files' names in sorted order."""
        return (*BUILTIN_SCENES, *self.files())

    def load(self, name: str) -> Scene:
        """Build the scene called ``name``; raises ``UnknownSceneError`` or ``SceneError``.

        Reads files (meshes, environment images): call it off the event loop.
        """
        if name in BUILTIN_SCENES:
            return builtin_scene(name)
        path = self.files().get(name)
        if path is None:
            raise UnknownSceneError(f"unknown scene {name!r}")
        return load_scene_file(path)
