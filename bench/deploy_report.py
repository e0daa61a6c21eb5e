"""What ``bench/deploy.py`` reads off its viewers' logs (``log.json``, docs/view.md) and the
Markdown it prints and appends to BENCHMARKS.md."""

from __future__ import annotations

import statistics
from typing import Any

from bench.common import markdown_table

VIEW_SIZE = ("160", "90")  # the viewers' display size (bench/deploy.py)


def view_numbers(log: dict[str, Any]) -> tuple[float, float]:
    ages = [f["shown"]["age_ms"] for f in log["frames"] if f["shown"] and f["shown"]["age_ms"]]
    return log["summary"]["display_fps"], statistics.median(ages)


def failover_s(log: dict[str, Any], event_ms: float) -> float | None:
    """From ``event_ms`` (the client's clock: both are CLOCK_MONOTONIC on this machine) to
    the first display frame with a frame decoded on a later connection than the one open at
    the event (a frame that was on its way on the old one does not count)."""
    before = [f for f in log["frames"] if f["time_ms"] <= event_ms]
    if not before:
        return None
    connections = before[-1]["receiver"]["connections"]
    decoded = before[-1]["receiver"]["frames_decoded"]
    for frame in log["frames"]:
        receiver = frame["receiver"]
        if frame["time_ms"] <= event_ms:
            continue
        if receiver["connections"] == connections:
            decoded = receiver["frames_decoded"]  # still the old connection's frames
        elif receiver["frames_decoded"] > decoded:
            return float((frame["time_ms"] - event_ms) / 1e3)
    return None


def noticed_s(log: dict[str, Any], event_ms: float) -> float | None:
    """From ``event_ms`` to the first display frame whose receiver was no longer connected."""
    for frame in log["frames"]:
        if frame["time_ms"] > event_ms and frame["receiver"]["state"] != "connected":
            return float((frame["time_ms"] - event_ms) / 1e3)
    return None


def report(results: dict[str, Any]) -> str:
    rows = [
        [label, f"{s:.1f} s" if s is not None else "-", f"{mb:.0f} MB" if mb else ""]
        for label, (s, mb) in results["builds"].items()
    ]
    lines = [markdown_table(["step", "time", "image size"], rows), ""]
    lines.append(
        f"CPU image: `/health` {results['health_s']:.1f} s after `podman run`; "
        f"`{results['id']}`; healthcheck kept ({results['healthcheck']}), passing "
        f"{results['healthcheck_passes_s']:.1f} s after `/health`. `rwarp view --headless` "
        f"{VIEW_SIZE[0]}x{VIEW_SIZE[1]}: {results['view_fps']:.1f} fps, median frame age "
        f"{results['view_age_ms']:.0f} ms. `rwarp harness --server` (thesis orbit, 1 s, "
        f"160x90): full {results['harness_full_db']:.2f} dB. `podman stop` with a session "
        f"open: {results['sigterm_s']:.1f} s, exit code {results['exit_code']}."
    )
    code, line = results["gpu_no_device"]
    mesa = ", ".join(f"{name} {mb:.1f} MB" for name, mb in results["gpu_mesa"].items())
    lines.append(
        f"\nGPU image: Mesa packages {mesa or 'none'}. Without a GPU: exit {code}, `{line[:200]}`."
    )
    lines.append(
        f"\nTwo servers behind nginx: keys {results['keys']}, sessions while both "
        f"viewers ran {results['sessions']}.\n"
    )

    def seconds(value: float | None) -> str:
        return "never" if value is None else f"{value:.1f} s"

    failovers = [
        [label, target, seconds(noticed), seconds(s)]
        for label, (target, noticed, s) in results["failover"].items()
    ]
    headers = ["server", "which", "viewer disconnected after", "failover (event to next frame)"]
    lines.append(markdown_table(headers, failovers))
    return "\n".join(lines)
