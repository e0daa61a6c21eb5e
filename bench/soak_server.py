"""The ``rwarp serve`` subprocesses of ``bench/soak.py``, and how they are watched from outside.

A server is run as ``python -m rwarp serve`` on a free loopback port with
``RWARP_TOKEN`` set (nothing of it is imported) and watched through HTTP (``/health``,
``/metrics``) and ``/proc``: the memory, file descriptors, CPU time and state of the server
process and of its render child. Its stdout and stderr go to a log file.
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TOKEN = "soak-Secret-7Q2x9"  # the servers' token; token_in_logs looks for it in their logs
READY_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class ServerSpec:
    """The options a case needs its ``rwarp serve`` started with (beside port and token)."""

    log_level: str = "info"
    scene_dir: str | None = None
    max_pixels: int | None = None

    def args(self) -> list[str]:
        args = ["--log-level", self.log_level]
        if self.scene_dir is not None:
            args += ["--scene-dir", self.scene_dir]
        if self.max_pixels is not None:
            args += ["--max-pixels", str(self.max_pixels)]
        return args


def proc_field(pid: int | None, key: str) -> str | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text() if pid else ""
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(key + ":"):
            return line.split(":", 1)[1].strip()
    return None


def rss_mb(pid: int | None) -> float | None:
    value = proc_field(pid, "VmRSS")
    return int(value.split()[0]) / 1024 if value else None


def proc_state(pid: int) -> str | None:
    """``R``, ``S``, ``T`` (stopped), ``Z`` (zombie)...; None once the process is gone."""
    value = proc_field(pid, "State")
    return value[0] if value else None


def child_pids(pid: int) -> list[int]:
    found: set[int] = set()
    for path in Path(f"/proc/{pid}/task").glob("*/children"):
        with suppress(OSError):
            found.update(int(word) for word in path.read_text().split())
    return sorted(found)


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time the process has used so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fd_count(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


_HTTP = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def http_get(port: int, path: str, timeout: float = 3.0) -> tuple[int | None, bytes]:
    """(status, body), a 503's body included; (None, why) when the server did not answer."""
    try:
        with _HTTP.open(f"http://127.0.0.1:{port}{path}", timeout=timeout) as reply:
            return reply.status, reply.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()
    except (OSError, http.client.HTTPException) as error:
        return None, str(error).encode()


def http_json(port: int, path: str, timeout: float = 3.0) -> tuple[int | None, Any]:
    status, body = http_get(port, path, timeout)
    try:
        return status, json.loads(body)
    except ValueError:
        return status, body.decode(errors="replace")


class ServerProcess:
    """One ``rwarp serve`` subprocess, its output captured to ``log_path``."""

    def __init__(self, spec: ServerSpec, log_path: Path) -> None:
        self.spec, self.log_path = spec, log_path
        self.dirty = False  # set by a case that damaged it: the next case gets a new one
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port: int = probe.getsockname()[1]
        env = {k: v for k, v in os.environ.items() if not k.startswith("RWARP_")}
        env |= {"RWARP_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
        command = [sys.executable, "-m", "rwarp", "serve", "--port", str(self.port)]
        self._log = log_path.open("wb")
        self.process = subprocess.Popen(
            [*command, *spec.args()], cwd=REPO, env=env, stdin=subprocess.DEVNULL,
            stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
        self.pid = self.process.pid
        self._children: set[int] = set()
        self._held: set[int] = set()
        self.protocol_version = 2
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                tail = self.log_path.read_text(errors="replace").strip().splitlines()[-3:]
                raise RuntimeError(f"rwarp serve exited with {self.process.returncode}: {tail}")
            status, body = http_json(self.port, "/health", timeout=2.0)
            if status == 200 and isinstance(body, dict):
                self.protocol_version = int(body.get("protocol_version", 2))
                return
            time.sleep(0.2)
        raise RuntimeError(f"rwarp serve did not answer /health within {READY_TIMEOUT_S:g} s")

    def alive(self) -> bool:
        return self.process.poll() is None

    def render_pid(self) -> int | None:
        """The render process: the newest live child started by multiprocessing's spawn."""
        found = []
        for pid in child_pids(self.pid):
            try:
                command = Path(f"/proc/{pid}/cmdline").read_bytes()
                start = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
            except (OSError, IndexError, ValueError):
                continue
            self._children.add(pid)
            if b"spawn_main" in command and proc_state(pid) != "Z":
                found.append((start, pid))
        return max(found)[1] if found else None

    def hold(self, pid: int) -> None:
        """Note a child a case stopped: ``stop`` continues it."""
        self._held.add(pid)

    def reusable(self) -> bool:
        """Alive, undamaged, answering, and without sessions (within 5 s)."""
        deadline = time.monotonic() + 5.0
        while not self.dirty and self.alive() and time.monotonic() < deadline:
            status, body = http_json(self.port, "/health")
            if status == 200 and isinstance(body, dict) and body.get("sessions") == 0:
                return True
            time.sleep(0.2)
        return False

    def stop(self) -> None:
        """SIGTERM (SIGKILL after 20 s); then kill any render child it left behind."""
        self.render_pid()  # note the children while the server still has them
        for pid in self._held:
            if proc_state(pid) == "T":
                os.kill(pid, signal.SIGCONT)
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        for pid in self._children:
            try:
                if (
                    proc_state(pid) not in (None, "Z")
                    and b"multiprocessing" in Path(f"/proc/{pid}/cmdline").read_bytes()
                ):
                    os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        self._log.close()


class ServerPool:
    """Starts the servers the tests ask for, reusing the last one for a test that asks for
    the same options (not ``fresh``) while it is clean; stops each, keeping its /metrics."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.case_name = ""
        self.current: ServerProcess | None = None
        self.started = 0
        self.metrics: list[str] = []

    def get(self, spec: ServerSpec, fresh: bool) -> ServerProcess:
        current = self.current
        if current is not None and not fresh and current.spec == spec and current.reusable():
            return current
        self.close()
        self.started += 1
        log_path = self.out_dir / "logs" / f"server-{self.started:02d}-{self.case_name}.log"
        self.current = ServerProcess(spec, log_path)
        return self.current

    def close(self) -> None:
        server, self.current = self.current, None
        if server is None:
            return
        try:
            status, body = http_get(server.port, "/metrics", timeout=5.0)
            if status == 200 and server.alive():
                path = self.out_dir / "metrics" / f"{server.log_path.stem}.prom"
                path.write_bytes(body)
                self.metrics.append(str(path.relative_to(self.out_dir)))
        finally:
            server.stop()
