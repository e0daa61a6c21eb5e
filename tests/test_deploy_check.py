"""``make deploy-check`` (bench/deploy.py) where it cannot run, and the pieces of it that need
no podman: it skips in one line, and it measures failover on the viewer's own log."""

from __future__ import annotations

import subprocess
import sys

from tests.docker_files import REPO


def test_deploy_check_without_podman_says_so_in_one_line_and_passes() -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "bench" / "deploy.py"), "--no-record"],
        capture_output=True,
        text=True,
        env={"PATH": "/nonexistent"},  # no podman on it
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == "deploy check skipped: no podman (Debian: apt-get install podman)\n"


def frame(time_ms: float, state: str, connections: int, decoded: int) -> dict[str, object]:
    receiver = {"state": state, "connections": connections, "frames_decoded": decoded}
    return {"time_ms": time_ms, "receiver": receiver}


def test_failover_is_measured_from_the_event_to_a_frame_of_a_new_connection() -> None:
    sys.path.insert(0, str(REPO))
    from bench.deploy_report import failover_s, noticed_s

    log = {
        "frames": [
            frame(900.0, "connected", 1, 10),
            frame(1000.0, "connected", 1, 11),  # the event at 1000 ms
            frame(1500.0, "connected", 1, 12),  # a frame already on its way: not failover
            frame(2500.0, "disconnected", 1, 12),
            frame(3000.0, "connected", 2, 12),  # connected again, no frame yet
            frame(3600.0, "connected", 2, 13),
        ]
    }
    assert noticed_s(log, 1000.0) == 1.5
    assert failover_s(log, 1000.0) == 2.6
    assert failover_s(log, 3700.0) is None  # nothing after it
    assert failover_s({"frames": [frame(2000.0, "connected", 1, 1)]}, 1000.0) is None
