"""Static checks of the container files in ``docker/`` (CI has no Docker engine).

Every Dockerfile passes hadolint; each image's command and each compose service's command is
a real ``rwarp`` invocation that the CLI's own parser accepts; the compose file names only
files that exist, its health checks probe ``/health`` on the port the server listens on,
its clients connect to services that exist, and nginx balances over exactly the render
services; the build context (``.dockerignore``) holds what ``pip install .`` needs and
nothing private. The health probes also run for real against a stub HTTP server.
"""

from __future__ import annotations

import fnmatch
import json
import re
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

from tests.docker_files import (
    DOCKER,
    DOCKERFILES,
    HADOLINT_CONFIG,
    REPO,
    _Health,
    apt_packages,
    check_probe_runs,
    check_serve_settings,
    env_values,
    hadolint,
    healthcheck_command,
    image_command,
    parse_dockerfile,
    parse_rwarp,
    probe_default_port,
    serve_port,
)


def test_docker_folder_has_the_expected_dockerfiles() -> None:
    names = {path.name for path in DOCKERFILES}
    assert {"server.Dockerfile", "server-gpu.Dockerfile"} <= names


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_hadolint_finds_nothing(dockerfile: Path) -> None:
    result = subprocess.run(
        [hadolint(), "--config", str(HADOLINT_CONFIG), "--format", "json", str(dockerfile)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    findings = json.loads(result.stdout or "[]")
    # Any finding fails (info and style included); rules are ignored only in the config.
    bad = list(findings)
    assert not bad, "\n".join(
        f"{dockerfile.name}:{f['line']} {f['code']} {f['message']}" for f in bad
    )
    assert result.returncode == 0, result.stderr


def test_every_ignored_hadolint_rule_has_a_reason() -> None:
    lines = HADOLINT_CONFIG.read_text().splitlines()
    config = yaml.safe_load(HADOLINT_CONFIG.read_text())
    for rule in config.get("ignored", []):
        index = next(i for i, line in enumerate(lines) if line.strip() == f"- {rule}")
        assert index > 0 and lines[index - 1].strip().startswith("#"), f"{rule}: no reason"


# --- the images -------------------------------------------------------------------------


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_command_is_a_real_rwarp_command(dockerfile: Path) -> None:
    command = image_command(dockerfile)
    args = parse_rwarp(command, dockerfile.name)
    if args.command == "serve":
        check_serve_settings(args)
        assert args.host == "0.0.0.0", "a server in a container must listen beyond loopback"
        final = parse_dockerfile(dockerfile)[-1]
        exposed = {int(p.split("/")[0]) for e in final.all("EXPOSE") for p in e.args.split()}
        assert serve_port(args, env_values(final)) in exposed


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_runs_as_a_numeric_non_root_user(dockerfile: Path) -> None:
    user = parse_dockerfile(dockerfile)[-1].last("USER")
    assert user is not None, f"{dockerfile.name}: runs as root"
    uid, _, gid = user.args.partition(":")
    assert uid.isdigit() and int(uid) > 0, "numeric, so Kubernetes runAsNonRoot can check it"
    assert not gid or (gid.isdigit() and int(gid) > 0)


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_user_and_group_numbers_exist(dockerfile: Path) -> None:
    """``USER uid:gid`` names a user and a group the image makes with those numbers
    (``useradd --user-group`` alone gave the group the next free system gid, 999)."""
    final = parse_dockerfile(dockerfile)[-1]
    user = final.last("USER")
    assert user is not None
    uid, _, gid = user.args.partition(":")
    runs = " ".join(r.args for r in final.all("RUN"))
    group = re.search(r"groupadd\b[^&;]*--gid (\d+) (\w+)", runs)
    assert group is not None and group.group(1) == (gid or uid), "the group has USER's gid"
    added = re.search(r"useradd\b[^&;]*", runs)
    assert added is not None and f"--uid {uid}" in added.group(0)
    assert f"--gid {group.group(1)}" in added.group(0) and "--user-group" not in added.group(0)


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_bakes_in_no_token(dockerfile: Path) -> None:
    for stage in parse_dockerfile(dockerfile):
        assert "RWARP_TOKEN" not in env_values(stage)
        for arg in stage.all("ARG"):
            assert "TOKEN" not in arg.args.upper()


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_installs_the_package_like_make(dockerfile: Path) -> None:
    """A venv and ``pip install .`` of the copied repository (the Makefile does -e .[dev])."""
    runs = " ".join(r.args for stage in parse_dockerfile(dockerfile) for r in stage.all("RUN"))
    assert re.search(r"python3 -m venv (\S+)", runs)
    assert re.search(r"pip install (--\S+ )*\.(\s|$)", runs)
    copies = [c.args for stage in parse_dockerfile(dockerfile) for c in stage.all("COPY")]
    assert ". ." in copies


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_image_healthcheck_probes_health_on_the_served_port(
    dockerfile: Path, health_stub: tuple[int, type[_Health]]
) -> None:
    command = healthcheck_command(dockerfile)
    assert command[:2] == ["python3", "-c"] and "/health" in command[2]
    args = parse_rwarp(image_command(dockerfile), dockerfile.name)
    final = parse_dockerfile(dockerfile)[-1]
    assert probe_default_port(command[2]) == serve_port(args, env_values(final))
    check_probe_runs(command, health_stub)


def test_cpu_image_has_the_makefile_system_packages() -> None:
    makefile = (REPO / "Makefile").read_text()
    match = re.search(r"^SYSTEM_PACKAGES\s*:=\s*(.+)$", makefile, re.MULTILINE)
    assert match is not None
    # libgl1 is the desktop viewer's (GLX); the server takes GL from libopengl0.
    wanted = set(match.group(1).split()) - {"libgl1"}
    final = parse_dockerfile(DOCKER / "server.Dockerfile")[-1]
    assert "libopengl0" in wanted and wanted <= apt_packages(final)


def test_gpu_image_gives_egl_the_nvidia_driver() -> None:
    path = DOCKER / "server-gpu.Dockerfile"
    final = parse_dockerfile(path)[-1]
    env = env_values(final)
    assert "graphics" in env["NVIDIA_DRIVER_CAPABILITIES"].split(","), "EGL needs graphics"
    assert env.get("NVIDIA_VISIBLE_DEVICES")
    packages = apt_packages(final)
    assert {"libegl1", "libopengl0"} <= packages
    # libgl1 pulls in Mesa's GLX and dri drivers; libegl-mesa0 is Mesa's EGL.
    assert not packages & {"libgl1", "libegl-mesa0", "libgl1-mesa-dri", "libglx-mesa0"}
    assert "--no-install-recommends" in " ".join(r.args for r in final.all("RUN"))
    vendor_file = env["__EGL_VENDOR_LIBRARY_FILENAMES"]
    runs = " ".join(r.args for r in final.all("RUN"))
    assert f"> {vendor_file}" in runs, "the image writes the vendor file it points glvnd at"
    assert "libEGL_nvidia.so.0" in runs


# --- the build context ------------------------------------------------------------------


def _match(pattern: list[str], parts: list[str]) -> bool:
    if not pattern:
        return not parts
    if pattern[0] == "**":
        return any(_match(pattern[1:], parts[i:]) for i in range(len(parts) + 1))
    return (
        bool(parts) and fnmatch.fnmatchcase(parts[0], pattern[0]) and _match(pattern[1:], parts[1:])
    )


def dockerignored(relative: str, patterns: list[str]) -> bool:
    """Docker's rule: the last pattern matching the path or one of its parents decides."""
    parts = relative.split("/")
    ignored = False
    for pattern in patterns:
        negated = pattern.startswith("!")
        pieces = pattern.removeprefix("!").strip("/").split("/")
        if any(_match(pieces, parts[:n]) for n in range(1, len(parts) + 1)):
            ignored = not negated
    return ignored


def dockerignore_patterns() -> list[str]:
    lines = (REPO / ".dockerignore").read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


def test_dockerignore_matcher_follows_docker_rules() -> None:
    patterns = ["*", "!server", "**/__pycache__", "!server/keep/__pycache__"]
    assert dockerignored("Makefile", patterns)
    assert not dockerignored("server/cli.py", patterns)
    assert dockerignored("server/__pycache__/cli.pyc", patterns)
    assert not dockerignored("server/keep/__pycache__/x", patterns)


def test_build_context_holds_what_pip_install_needs_and_nothing_private() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = dockerignore_patterns()
    needed = ["pyproject.toml", pyproject["project"]["readme"]]
    for package in pyproject["tool"]["setuptools"]["packages"]:
        folder = REPO / package.replace(".", "/")
        assert folder.is_dir(), package
        if folder.name != "shaders":  # the GLSL folders are data, packed by package-data
            assert (folder / "__init__.py").is_file(), package
        if folder.is_symlink():  # rwarp/common -> ../common: the link and what it names
            needed.append(str(folder.relative_to(REPO)))
        needed += [str(p.resolve().relative_to(REPO)) for p in folder.glob("*.py")]
    for package, globs in pyproject["tool"]["setuptools"].get("package-data", {}).items():
        folder = REPO / package.replace(".", "/")
        for pattern in globs:
            needed += [str(p.resolve().relative_to(REPO)) for p in folder.glob(pattern)]
    missing = [path for path in needed if dockerignored(path, patterns)]
    assert not missing, f".dockerignore leaves out files the package needs: {missing[:5]}"
    for private in (".venv/bin/python", ".git/config", "out/demo/x.png", ".env", "tests/x.py"):
        assert dockerignored(private, patterns), f"{private} would enter the build context"
