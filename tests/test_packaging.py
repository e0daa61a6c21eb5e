"""The package as users install it: a wheel of one top-level package, ``rwarp``.

The wheel is built from this checkout and installed (without dependencies) into a fresh
virtual environment that borrows the test environment's third-party packages through a
path entry, so nothing of the editable install is in play, and the commands run outside
the repository. ``rwarp/common`` and the other floors are committed links to the folders at
the top of the repository; the wheel holds their files, not links.
"""

from __future__ import annotations

import shutil
import stat
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The python of a fresh venv holding only the built wheel (and the deps by path)."""
    root = tmp_path_factory.mktemp("packaging")
    # Built from a copy of the checkout's files: setuptools leaves a build/ folder behind
    # whose stale files a later build of the checkout itself would pack.
    source = root / "source"
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split("\n")
    for name in filter(None, listed):
        if (REPO / name).is_symlink():  # the floors' links in rwarp/, as git checks them out
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).symlink_to((REPO / name).readlink())
        elif (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    wheels = root / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(source)],
        check=True,
        capture_output=True,
    )
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    (wheel,) = wheels.glob("rwarp-*.whl")
    subprocess.run(
        [python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
        check=True,
        capture_output=True,
    )
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # A plain path entry: the .pth files there (the editable finder) are not run.
    (Path(site) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def run(python: Path, code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [python, "-c", textwrap.dedent(code)], cwd=cwd, capture_output=True, text=True
    )


def test_rwarp_imports_and_the_old_top_level_names_do_not(installed: Path, tmp_path: Path) -> None:
    result = run(
        installed,
        """
        import importlib, rwarp
        print(rwarp.__version__)
        for name in ("common", "server", "client", "harness"):
            try:
                importlib.import_module(name)
            except ModuleNotFoundError:
                continue
            raise SystemExit(f"{name} is importable")
        """,
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == importlib_version()
    wheel = next((installed.parents[2] / "wheels").glob("rwarp-*.whl"))
    with zipfile.ZipFile(wheel) as archive:
        tops = {name.split("/")[0] for name in archive.namelist()}
        names = archive.namelist()
        infos = archive.infolist()
    assert tops == {"rwarp", f"rwarp-{importlib_version()}.dist-info"}
    assert "rwarp/server/shaders/raytrace.glsl" in names
    assert "rwarp/client/shaders/reference.glsl" in names
    assert "rwarp/common/shaders/fresnel.glsl" in names  # included by both sides' programs
    # Every module of every floor, as a file: the links of rwarp/ are followed, not packed.
    for floor in ("common", "server", "client", "harness"):
        for module in (REPO / floor).glob("*.py"):
            assert f"rwarp/{floor}/{module.name}" in names
    assert not [info.filename for info in infos if stat.S_ISLNK(info.external_attr >> 16)]


def test_the_command_prints_its_version(installed: Path, tmp_path: Path) -> None:
    rwarp = installed.parent / "rwarp"
    result = subprocess.run([rwarp, "--version"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"rwarp {importlib_version()}"


def test_the_client_imports_nothing_of_the_server(installed: Path, tmp_path: Path) -> None:
    result = run(
        installed,
        """
        import pkgutil, sys, rwarp.client
        for module in pkgutil.walk_packages(rwarp.client.__path__, "rwarp.client."):
            __import__(module.name)
        bad = sorted(n for n in sys.modules if n.startswith(("rwarp.server", "rwarp.harness")))
        print(" ".join(bad))
        """,
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ""


def importlib_version() -> str:
    from importlib.metadata import version

    return version("rwarp")


# Makes the extras' modules unimportable, as in a core install.
CORE_ONLY = """
import importlib.abc, sys
BLOCKED = {"glfw", "matplotlib", "scipy", "tqdm", "flip_evaluator", "OpenEXR", "Imath"}
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Blocked())
"""


def core_only(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", CORE_ONLY + textwrap.dedent(code)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_core_imports_without_the_extras(tmp_path: Path) -> None:
    result = core_only(
        """
        import pkgutil, rwarp, rwarp.cli
        for part in ("common", "server", "client"):
            package = __import__(f"rwarp.{part}", fromlist=["x"])
            for module in pkgutil.walk_packages(package.__path__, f"rwarp.{part}."):
                __import__(module.name)
        rwarp.cli.build_parser().parse_args(["serve", "--help"])
        """,
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert "rwarp serve" in result.stdout


def test_commands_that_need_an_extra_say_which(tmp_path: Path) -> None:
    scene = tmp_path / "lit.json"
    (tmp_path / "sky.exr").write_bytes(b"not read")
    scene.write_text(
        '{"camera": {"eye": [0, 1, 5], "target": [0, 0, 0]},'
        ' "environment": {"type": "image", "path": "sky.exr"},'
        ' "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1}]}'
    )
    cases = {
        "harness": (["harness", "--out", str(tmp_path / "h")], "pip install 'rwarp[harness]'"),
        "viewer": (["view", "--frames", "1"], "pip install 'rwarp[viewer]'"),
        "exr": (["render", "--scene", str(scene), "--out", str(tmp_path / "r")], "rwarp[exr]"),
    }
    for extra, (argv, hint) in cases.items():
        result = core_only(f"import rwarp.cli, sys; sys.exit(rwarp.cli.main({argv!r}))", tmp_path)
        assert result.returncode == 2, (extra, result.stderr)
        assert result.stderr.count("\n") == 1 and hint in result.stderr, (extra, result.stderr)
