"""The scenes a server offers, by name: the built-ins and the ``*.json`` files of its scene dir.

Clients only ever send a name. It is looked up in the listing the server made itself, so
no text from the network is joined to a path: ``../etc/passwd`` or ``/tmp/x.json`` is simply
not a name in the list. Files whose stem is not a valid scene name (``[A-Za-z0-9_-]{1,64}``)
are left out, and a built-in name wins over a file of the same stem. The folder is listed
again on every call, so files added while the server runs are offered at once.

A file is known by its version, ``(mtime_ns, size)``: ``check`` loads each new or changed
version once (at start-up, then when ``GET /scenes`` or a ``HELLO`` looks), remembers whether
it loads and logs a broken one once, as one line. The render process keeps what it loaded by
the same version, so a scene is read again only when its file changed. A file that loaded
once and then changed into one that does not is still offered: the render process keeps
serving the version it loaded before (``/scenes`` lists the file as broken all the same).
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

from rwarp.common.scene import Scene
from rwarp.common.scene_json import SceneError
from rwarp.server.builtin_scenes import BUILTIN_SCENES, builtin_scene
from rwarp.server.scene_loader import load_scene_file

logger = logging.getLogger("rwarp.server")

SCENE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
BUILTIN_VERSION = (0, 0)

SceneVersion = tuple[int, int]


class UnknownSceneError(LookupError):
    """A name that is not in the catalog."""


class BrokenSceneError(LookupError):
    """A scene file of the catalog that does not load (its one-line error)."""


@dataclass(frozen=True)
class Listing:
    """What ``check`` found: the names a client may ask for, and the files that do not load."""

    names: tuple[str, ...]
    broken: dict[str, str]  # name -> one-line error


class SceneCatalog:
    def __init__(self, scene_dir: Path | None = None) -> None:
        self.scene_dir = scene_dir
        # name -> (version checked, its error or None, whether some version loaded)
        self._checked: dict[str, tuple[SceneVersion, str | None, bool]] = {}
        self._lock = threading.Lock()  # one check at a time: a file is loaded once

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

    def version(self, name: str) -> SceneVersion | None:
        """The version of scene ``name`` now, or None when there is no such scene."""
        if name in BUILTIN_SCENES:
            return BUILTIN_VERSION
        path = self.files().get(name)
        return None if path is None else _file_version(path)

    def check(self) -> Listing:
        """Load every new or changed scene file once; the usable names and the broken files.

        Reads files (meshes, environment images): call it off the event loop.
        """
        with self._lock:
            files = self.files()
            for name in set(self._checked) - set(files):
                del self._checked[name]
            for name, path in files.items():
                version = _file_version(path)
                if version is None:
                    continue
                known = self._checked.get(name)
                if known is None or known[0] != version:
                    error = _load_error(path)
                    loaded = error is None or (known is not None and known[2])
                    self._checked[name] = (version, error, loaded)
                    if error is not None:
                        keeps = "; the version loaded before stays in service" if loaded else ""
                        logger.warning("scene %s does not load: %s%s", name, error, keeps)
            broken = {name: error for name, (_, error, _) in self._checked.items() if error}
            offered = tuple(name for name in files if self._checked.get(name, (0, 0, False))[2])
            return Listing((*BUILTIN_SCENES, *offered), broken)

    def names(self) -> tuple[str, ...]:
        """Built-in names first, then the names of the scene files that load, sorted."""
        return self.check().names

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


def _file_version(path: Path) -> SceneVersion | None:
    try:
        stat = path.stat()
    except OSError:  # removed since the listing
        return None
    return (stat.st_mtime_ns, stat.st_size)


def _load_error(path: Path) -> str | None:
    try:
        load_scene_file(path)
    except SceneError as error:
        return str(error)
    except Exception as error:  # a loader bug must not stop the listing
        return f"{path}: {type(error).__name__}: {error}"
    return None
