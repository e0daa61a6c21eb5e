"""A latency sweep: the same harness run once per one-way latency, then the sweep report.

``rwarp harness --latency-ms 10,50,150 --out OUT`` writes ``OUT/latency_10ms/``,
``OUT/latency_50ms/``, ... (each a complete run dir) and, unless ``--no-report``,
``OUT/report.html`` with ``OUT/charts/`` from ``report.write_sweep_report``. Only
``NetworkProfile.latency_ms`` changes between the runs: same settings, seed, jitter,
spike; one GL context and one loopback server serve all of them.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.run import run_harness
from rwarp.harness.settings import HarnessSettings


def compact_ms(latency_ms: float) -> str:
    """``10.0`` -> ``10``, ``12.5`` -> ``12.5``: the shortest exact form, no exponent."""
    return str(np.format_float_positional(latency_ms, trim="-"))


def latency_dir_name(latency_ms: float) -> str:
    """``10.0`` -> ``latency_10ms``, ``12.5`` -> ``latency_12.5ms``."""
    return f"latency_{compact_ms(latency_ms)}ms"


def run_latency_sweep(
    settings: HarnessSettings,
    network: NetworkProfile,
    latencies_ms: Sequence[float],
    out: Path,
    report: bool = True,
) -> Path | None:
    """Run the harness at each latency into ``out/latency_<N>ms/``; returns the sweep report
    (``out/report.html``), or None with ``report=False`` (no per-run reports either)."""
    from rwarp.common.cli import make_out_dir, user_gl_context
    from rwarp.harness.server import LocalServer, scene_source

    if not latencies_ms:
        raise ValueError("run_latency_sweep: no latencies given")
    names = [latency_dir_name(latency) for latency in latencies_ms]
    if len(set(names)) != len(names):
        raise ValueError(f"run_latency_sweep: latencies repeat: {list(latencies_ms)}")
    make_out_dir(out)
    context = user_gl_context()
    scene_dir = scene_source(settings.scene).scene_dir
    local = LocalServer(scene_dir).__enter__() if settings.server is None else None
    shared = settings if local is None else replace(settings, server=local.url)
    run_dirs = [out / name for name in names]
    try:
        for number, (latency, run_dir) in enumerate(zip(latencies_ms, run_dirs, strict=True), 1):
            print(
                f"sweep: latency {compact_ms(latency)} ms ({number}/{len(run_dirs)})",
                file=sys.stderr,
                flush=True,
            )
            run_harness(shared, replace(network, latency_ms=latency), run_dir, context)
            if report:
                from rwarp.harness.report import write_report

                write_report(run_dir)
    finally:
        if local is not None:
            local.__exit__(None, None, None)
        context.release()
    if not report:
        return None
    from rwarp.harness.report import write_sweep_report

    return write_sweep_report(run_dirs, out)
