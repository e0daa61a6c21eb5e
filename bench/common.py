"""Helpers shared by the benchmark scripts: machine description and BENCHMARKS.md output."""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import subprocess
from pathlib import Path
from typing import Any

import moderngl

BENCHMARKS_FILE = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"


def machine_description(ctx: moderngl.Context) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    renderer = ctx.info["GL_RENDERER"]
    threads = os.environ.get("LP_NUM_THREADS", "default")
    return (
        f"{cpu}, {os.cpu_count()} cores, GL: {renderer} ({ctx.info['GL_VERSION']}), "
        f"LP_NUM_THREADS={threads}, Python {platform.python_version()}"
    )


def git_revision() -> str:
    try:
        result = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        return result.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def median_ms(samples_s: list[float]) -> float:
    return 1e3 * statistics.median(samples_s)


def append_section(title: str, command: str, machine: str, body: str) -> None:
    """Append one dated section to BENCHMARKS.md (creating the file with a header)."""
    if not BENCHMARKS_FILE.exists():
        BENCHMARKS_FILE.write_text(
            "# Benchmarks\n\nEvery section is appended by a script in `bench/`; rerun the "
            "command shown to reproduce it. Machines are noisy (about ±20 %).\n"
        )
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    section = (
        f"\n## {title} — {stamp}\n\n"
        f"- command: `{command}`\n- machine: {machine}\n- revision: {git_revision()}\n\n"
        f"{body.rstrip()}\n"
    )
    with BENCHMARKS_FILE.open("a") as handle:
        handle.write(section)


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def save_chart(figure: Any, path: Path) -> None:
    """Lay out ``figure``, write it to ``path`` (its folder made if missing) and close it."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    path.parent.mkdir(exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
