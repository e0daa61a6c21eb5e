"""The deployment tried for real with podman (``make deploy-check``; root, podman, no registry).

    sudo python bench/deploy.py [--no-build | --cached] [--no-record]

Makes the base image with debootstrap when none is present, builds both images (``--format
docker``: podman's OCI format drops HEALTHCHECK) and a balancer image (Debian's nginx), then:

* the CPU image: the time from ``podman run`` to ``/health``, its user and group, its
  healthcheck; a real ``rwarp view --headless`` (frames/s, median frame age) and ``rwarp
  harness --server`` against it; SIGTERM with a session open;
* the GPU image: its size, that no Mesa is in it, and that it fails in one line without a GPU;
* two servers behind nginx (``docker/nginx.conf`` written for 2 by
  ``docker/nginx_upstreams.py``) on a podman network: two session keys reach two servers,
  and a viewer's failover (from the event to its next frame) when its server is paused
  (hung), stopped, killed and cut off its network (unreachable).

Times and sizes go to BENCHMARKS.md. Without root or podman it says so in one line and exits
0. Not part of ``make test``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description
from bench.deploy_podman import (
    ROOT,
    PodmanError,
    build,
    container_ip,
    ensure_base_image,
    health_inside,
    note,
    podman,
    remove,
    run_limits,
    skip_reason,
    wait_http,
)
from bench.deploy_report import VIEW_SIZE, failover_s, noticed_s, report, view_numbers

CPU, GPU, BALANCER = "rwarp-server", "rwarp-server-gpu", "rwarp-check-balancer"
SINGLE, NETWORK, GPU_CHECK = "rwarp-check-server", "rwarp-check", "rwarp-check-gpu"
RENDERS = ("render-1", "render-2")
SINGLE_PORT, BALANCER_PORT = 18765, 18080
TOKEN = "deploy-check-" + secrets.token_hex(6)
FAILOVER_EVENT_AFTER_S = 6.0  # into the viewer's run: it has frames by then
FAILOVER_RUN_S = 18.0
MESA = r"mesa|^libgl1$|^libglx|dri|^libllvm|gallium"  # Debian packages of Mesa and its drivers
# The same hardening compose gives its render services.
HARDENED = ["--cap-drop", "ALL", "--security-opt", "no-new-privileges", "--init", *run_limits()]


def rwarp(*args: str) -> list[str]:
    return [sys.executable, "-m", "rwarp", *args]


VIEWERS: list[subprocess.Popen[bytes]] = []  # every viewer started, killed if still running


def view(url: str, out: Path, seconds: float) -> subprocess.Popen[bytes]:
    command = rwarp(
        "view",
        "--headless",
        "--server",
        url,
        "--token",
        TOKEN,
        "--width",
        VIEW_SIZE[0],
        "--height",
        VIEW_SIZE[1],
        "--fps",
        "30",
        "--frames",
        str(round(30 * seconds)),
        "--path",
        "orbit",
        "--out",
        str(out),
    )
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    VIEWERS.append(process)
    return process


def finish(process: subprocess.Popen[bytes], out: Path) -> dict[str, Any]:
    _, err = process.communicate(timeout=300)
    if process.returncode != 0:
        last = (err.decode().strip().splitlines() or ["no output"])[-1]
        raise PodmanError(f"rwarp view failed: {last}")
    return dict(json.loads((out / "log.json").read_text()))


def single_server(results: dict[str, Any], folder: Path) -> None:
    remove(SINGLE)
    started = time.monotonic()
    podman(
        "run",
        "-d",
        "--name",
        SINGLE,
        *HARDENED,
        "-e",
        f"RWARP_TOKEN={TOKEN}",
        "-p",
        f"127.0.0.1:{SINGLE_PORT}:8765",
        CPU,
    )
    wait_http(f"http://127.0.0.1:{SINGLE_PORT}/health", 120.0)
    results["health_s"] = time.monotonic() - started
    results["id"] = podman("exec", SINGLE, "id")
    results["healthcheck"] = podman(
        "image", "inspect", "--format", "{{json .Config.Healthcheck}}", CPU
    ) not in ("", "null")
    results["healthcheck_passes_s"] = health_inside(SINGLE)
    url = f"ws://127.0.0.1:{SINGLE_PORT}/ws"
    note("a headless viewer against the CPU image")
    fps, age = view_numbers(finish(view(url, folder / "view", 10.0), folder / "view"))
    results["view_fps"], results["view_age_ms"] = fps, age
    note("the harness against it")
    harness_out = folder / "harness"
    done = subprocess.run(
        rwarp(
            "harness",
            "--server",
            url,
            "--scene",
            "thesis",
            "--path",
            "orbit",
            "--seconds",
            "1",
            "--width",
            "160",
            "--height",
            "90",
            "--no-report",
            "--out",
            str(harness_out),
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "RWARP_TOKEN": TOKEN},
    )
    if done.returncode != 0:
        raise PodmanError(f"rwarp harness failed: {done.stderr.strip()}")
    methods = json.loads((harness_out / "summary.json").read_text())["methods"]
    results["harness_full_db"] = methods["full"]["psnr"]
    note("SIGTERM with a session open")
    viewer = view(url, folder / "term", 30.0)
    time.sleep(FAILOVER_EVENT_AFTER_S)
    stop_start = time.monotonic()
    podman("stop", "--time", "15", SINGLE)
    results["sigterm_s"] = time.monotonic() - stop_start
    results["exit_code"] = podman("inspect", "--format", "{{.State.ExitCode}}", SINGLE)
    viewer.kill()
    viewer.wait()
    remove(SINGLE)


def gpu_image(results: dict[str, Any]) -> None:
    packages = podman(
        "run",
        "--rm",
        "--name",
        GPU_CHECK,
        *run_limits(),
        "--entrypoint",
        "dpkg-query",
        GPU,
        "-W",
        "-f",
        "${Package} ${Installed-Size}\\n",
    )
    mesa = [line.split() for line in packages.splitlines() if re.search(MESA, line.split()[0])]
    results["gpu_mesa"] = {name: int(kib) / 1024 for name, kib in mesa}
    failed = subprocess.run(  # the image's own command: rwarp serve
        [
            "podman",
            "run",
            "--rm",
            "--name",
            GPU_CHECK,
            *run_limits(),
            "-e",
            f"RWARP_TOKEN={TOKEN}",
            GPU,
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    results["gpu_no_device"] = (failed.returncode, (failed.stderr.strip().splitlines() or [""])[-1])


def scaled(results: dict[str, Any], folder: Path) -> None:
    sys.path.insert(0, str(ROOT / "docker"))
    from nginx_upstreams import upstreams_for  # docker/ is not a package

    remove(BALANCER, *RENDERS)
    podman("network", "rm", "--force", NETWORK, check=False)
    podman("network", "create", NETWORK)
    for name in RENDERS:
        podman(
            "run",
            "-d",
            "--name",
            name,
            "--network",
            NETWORK,
            *HARDENED,
            "-e",
            f"RWARP_TOKEN={TOKEN}",
            CPU,
        )
    for name in RENDERS:
        health_inside(name, 120.0)
    conf = folder / "nginx.conf"
    conf.write_text(upstreams_for((ROOT / "docker" / "nginx.conf").read_text(), len(RENDERS)))
    start_balancer(conf)
    keys = keys_by_server()
    results["keys"] = {name: keys.get(name) for name in RENDERS}
    if any(key is None for key in results["keys"].values()):
        raise PodmanError(f"no key reached each server: {keys}")
    note("two session keys on two servers")
    viewers = [(view(balanced(keys[n]), folder / n, 6.0), folder / n) for n in RENDERS]
    time.sleep(4.0)
    results["sessions"] = {n: server_health(n)["sessions"] for n in RENDERS}
    for process, out in viewers:
        finish(process, out)
    # (what happened to the server, the podman command, the one that undoes it)
    cases = [
        ("paused", ["pause"], ["unpause"]),
        ("stopped", ["stop"], ["start"]),
        ("killed", ["kill"], ["start"]),
        ("unreachable", ["network", "disconnect", NETWORK], ["network", "connect", NETWORK]),
    ]
    results["failover"] = {}
    for index, (label, action, undo) in enumerate(cases):
        target = RENDERS[index % 2]
        note(f"failover: {target} {label}")
        out = folder / f"failover-{label}"
        viewer = view(balanced(keys[target]), out, FAILOVER_RUN_S)
        time.sleep(FAILOVER_EVENT_AFTER_S)
        event_ms = time.monotonic() * 1e3
        podman(*action, target)
        log = finish(viewer, out)
        results["failover"][label] = (target, noticed_s(log, event_ms), failover_s(log, event_ms))
        podman(*undo, target)
        health_inside(target, 120.0)
        podman("restart", BALANCER)  # nginx resolves the names when it starts
        wait_http(f"http://127.0.0.1:{BALANCER_PORT}/health", 60.0)
    remove(BALANCER, *RENDERS)
    podman("network", "rm", "--force", NETWORK, check=False)


def start_balancer(conf: Path) -> None:
    podman(
        "run",
        "-d",
        "--name",
        BALANCER,
        "--network",
        NETWORK,
        *run_limits(),
        "-v",
        f"{conf}:/etc/nginx/nginx.conf:ro",
        "-p",
        f"127.0.0.1:{BALANCER_PORT}:8080",
        BALANCER,
    )
    wait_http(f"http://127.0.0.1:{BALANCER_PORT}/health", 60.0)


def balanced(key: str) -> str:
    return f"ws://127.0.0.1:{BALANCER_PORT}/ws?session={key}"


def keys_by_server() -> dict[str, str]:
    """A session key for each render server: asked through the balancer, told by its log."""
    for k in range(64):
        wait_http(f"http://127.0.0.1:{BALANCER_PORT}/health?session=user-{k}", 10.0)
    by_ip = {container_ip(name, NETWORK): name for name in RENDERS}
    keys: dict[str, str] = {}
    done = subprocess.run(["podman", "logs", BALANCER], capture_output=True, text=True)
    logged = done.stdout + done.stderr  # nginx logs to both
    for ip, key in re.findall(r"upstream=([\d.]+):\d+ key=(user-\d+)", logged):
        keys.setdefault(by_ip.get(ip, ip), key)
    return keys


def server_health(name: str) -> dict[str, Any]:
    code = (
        "import json, urllib.request; "
        "print(urllib.request.urlopen('http://127.0.0.1:8765/health', timeout=4).read().decode())"
    )
    return dict(json.loads(podman("exec", name, "python3", "-c", code)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-build", action="store_true", help="use the images built before")
    parser.add_argument("--cached", action="store_true", help="builds reuse cached layers")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    reason = skip_reason()
    if reason is not None:
        print(f"deploy check skipped: {reason}")
        return 0
    results: dict[str, Any] = {"builds": {}}
    with tempfile.TemporaryDirectory(prefix="rwarp-deploy-") as tmp:
        folder = Path(tmp)
        try:
            how, seconds = ensure_base_image()
            results["builds"][f"base image ({how})"] = (seconds, 0.0)
            if not args.no_build:
                for tag, dockerfile in ((CPU, "server.Dockerfile"), (GPU, "server-gpu.Dockerfile")):
                    note(f"building {tag}")
                    results["builds"][tag] = build(tag, ROOT / "docker" / dockerfile, args.cached)
                note("building the balancer (Debian's nginx)")
                results["builds"][BALANCER] = build(BALANCER, None, args.cached)
            gpu_image(results)
            single_server(results, folder)
            scaled(results, folder)
        except Exception as error:  # one line, whatever failed (the containers go below)
            print(f"deploy check failed: {type(error).__name__}: {error}", file=sys.stderr)
            return 1
        finally:
            for viewer in VIEWERS:
                if viewer.poll() is None:
                    viewer.kill()
                    viewer.wait()
            remove(SINGLE, GPU_CHECK, BALANCER, *RENDERS)
            podman("network", "rm", "--force", NETWORK, check=False)
    body = report(results)
    print(body)
    if not args.no_record:
        from rwarp.common.gl import create_context

        append_section(
            "Deployment with podman",
            "sudo python bench/deploy.py",
            machine_description(create_context())
            + ", podman "
            + podman("version", "--format", "{{.Client.Version}}"),
            body,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
