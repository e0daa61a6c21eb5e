"""The package as users install it: a wheel of one top-level package, ``rwarp``.

The wheel is built from this checkout and installed (without dependencies) into a fresh
virtual environment that borrows the test environment's third-party packages through a
path entry, so nothing of the editable install (which maps ``rwarp.common`` onto
``common/``) is in play, and the commands run outside the repository.
"""

from __future__ import annotations

import shutil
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
        if (REPO / name).is_file():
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
    assert tops == {"rwarp", f"rwarp-{importlib_version()}.dist-info"}
    assert "rwarp/server/shaders/raytrace.glsl" in names
    assert "rwarp/client/shaders/reference.glsl" in names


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
