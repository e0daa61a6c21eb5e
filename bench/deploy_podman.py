"""podman as ``bench/deploy.py`` drives it: the base image, builds, containers, waits.

Every call is a real ``podman`` command; what failed is raised with podman's own words.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASE_IMAGE = "docker.io/library/debian:bookworm-slim"  # what the Dockerfiles name
DEFAULT_MIRROR = "http://deb.debian.org/debian"
HOST_BUNDLE = "/run/rwarp-host-ca.crt"  # where the build steps see this host's CA bundle
# The balancer: Debian's nginx on the same base (there is no registry to pull nginx from).
BALANCER_CONTAINERFILE = """\
FROM debian:bookworm-slim
RUN apt-get update \\
    && apt-get install -y --no-install-recommends nginx \\
    && rm -rf /var/lib/apt/lists/*
CMD ["nginx", "-g", "daemon off;"]
"""


class PodmanError(RuntimeError):
    pass


def podman(*args: str, timeout_s: float = 600.0, check: bool = True) -> str:
    """Run ``podman ARGS``: its stdout (stripped); ``PodmanError`` with its stderr."""
    done = subprocess.run(
        ["podman", *args], capture_output=True, text=True, timeout=timeout_s, check=False
    )
    if check and done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise PodmanError(f"podman {' '.join(args[:3])}: " + " | ".join(tail))
    return done.stdout.strip()


def skip_reason() -> str | None:
    """Why this machine cannot run the check (``None``: it can)."""
    if shutil.which("podman") is None:
        return "no podman (Debian: apt-get install podman)"
    if os.geteuid() != 0:
        return "not root (rootful podman, debootstrap and published ports need it)"
    return None


def apt_mirror() -> str:
    """The host's first Debian mirror (deb822 or one-line sources), else deb.debian.org."""
    for path in sorted(Path("/etc/apt/sources.list.d").glob("*.sources")):
        match = re.search(r"^URIs:\s*(\S+/debian)\s*$", path.read_text(), re.MULTILINE)
        if match:
            return match.group(1)
    sources = Path("/etc/apt/sources.list")
    if sources.is_file():
        match = re.search(r"^deb\s+(?:\[[^]]*\]\s+)?(\S+/debian)\s", sources.read_text(), re.M)
        if match:
            return match.group(1)
    return DEFAULT_MIRROR


def ensure_base_image() -> tuple[str, float]:
    """``BASE_IMAGE`` present, made with debootstrap (minbase) and ``podman import`` when it
    is not: (how, seconds)."""
    if _exists(BASE_IMAGE):
        return "present", 0.0
    if shutil.which("debootstrap") is None:
        raise PodmanError("no base image and no debootstrap (apt-get install debootstrap)")
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rwarp-base-") as root:
        subprocess.run(
            ["debootstrap", "--variant=minbase", "bookworm", root, apt_mirror()],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        tar = subprocess.Popen(["tar", "-C", root, "-c", "."], stdout=subprocess.PIPE)
        subprocess.run(["podman", "import", "-", BASE_IMAGE], stdin=tar.stdout, check=True)
        tar.wait()
    return "debootstrap + podman import", time.monotonic() - start


def _exists(image: str) -> bool:
    return subprocess.run(["podman", "image", "exists", image], check=False).returncode == 0


def host_trust_mounts(folder: Path) -> list[str]:
    """``-v`` options that lend the build steps this host's CA bundle, and a pip.conf in
    ``folder`` that makes pip trust it (where HTTPS goes through an intercepting proxy, pip in
    the image trusts nothing else). Not over the image's own bundle, which its
    ca-certificates package writes; build volumes are not written into the image."""
    bundle = Path(os.environ.get("PIP_CERT", "/etc/ssl/certs/ca-certificates.crt"))
    if not bundle.is_file():
        return []
    conf = folder / "pip.conf"
    conf.write_text(f"[global]\ncert = {HOST_BUNDLE}\n")
    return ["-v", f"{bundle}:{HOST_BUNDLE}:ro", "-v", f"{conf}:/etc/pip.conf:ro"]


def build(
    tag: str, dockerfile: Path | None, cached: bool = False, context: Path = ROOT
) -> tuple[float, float]:
    """``podman build --format docker`` (the OCI format drops HEALTHCHECK): (seconds, MB).
    ``dockerfile`` None: the balancer's Containerfile; ``cached``: reuse layers built before
    (else every step runs, as on a fresh machine)."""
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        options = ["build", "--format", "docker", *host_trust_mounts(Path(scratch)), "-t", tag]
        options += [] if cached else ["--no-cache"]
        if dockerfile is None:
            empty = Path(scratch) / "context"
            empty.mkdir()
            (empty / "Containerfile").write_text(BALANCER_CONTAINERFILE)
            podman(*options, str(empty), timeout_s=1800)
        else:
            podman(*options, "-f", str(dockerfile), str(context), timeout_s=1800)
    seconds = time.monotonic() - start
    size = json.loads(podman("image", "inspect", tag))[0]["Size"]
    return seconds, size / 1e6


def run_limits() -> list[str]:
    """``--ulimit`` options for ``podman run``: rootful podman raises open files to 1048576,
    which a host without CAP_SYS_RESOURCE refuses (runc: "error setting rlimit type 7:
    operation not permitted"); the same limits, capped at this process's own."""
    import resource

    options = []
    for name, limit, default in (
        ("nofile", resource.RLIMIT_NOFILE, 1048576),
        ("nproc", resource.RLIMIT_NPROC, 32768),
    ):
        hard = resource.getrlimit(limit)[1]
        value = default if hard == resource.RLIM_INFINITY else min(default, hard)
        options += ["--ulimit", f"{name}={value}:{value}"]
    return options


def remove(*names: str) -> None:
    for name in names:
        podman("rm", "--force", "--time", "0", name, check=False)


def wait_http(url: str, timeout_s: float, ok: str = '"ok"') -> float:
    """Seconds until ``url`` answers with ``ok`` in its body; ``PodmanError`` at the end."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        try:
            with urllib.request.urlopen(url, timeout=1.0) as reply:
                if ok in reply.read().decode():
                    return time.monotonic() - start
        except OSError:
            pass
        time.sleep(0.05)
    raise PodmanError(f"{url} did not answer within {timeout_s:g} s")


def health_inside(name: str, timeout_s: float = 60.0) -> float:
    """Seconds until the container's own HEALTHCHECK passes (``podman healthcheck run``)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        done = subprocess.run(["podman", "healthcheck", "run", name], capture_output=True)
        if done.returncode == 0:
            return time.monotonic() - start
        time.sleep(0.2)
    raise PodmanError(f"{name}: its healthcheck did not pass within {timeout_s:g} s")


def container_ip(name: str, network: str) -> str:
    info = json.loads(podman("inspect", name))[0]
    return str(info["NetworkSettings"]["Networks"][network]["IPAddress"])


def note(text: str) -> None:
    print(f"deploy: {text}", file=sys.stderr, flush=True)
