"""Soak and abuse tests of ``rwarp serve`` from outside: one measurement per finding.

Usage: python bench/soak.py [--quick] [--only NAME[,NAME]] [--out DIR]

Each test starts (or reuses) a real ``rwarp serve`` subprocess on a free loopback port with
``RWARP_TOKEN`` set, attacks or loads it with real clients (the tests:
``bench/soak_*_cases.py`` and ``bench/soak_fuzz.py``; their tools: the other
``bench/soak_*.py``) and reports its load, the measured figures, the target and whether it
was met. Nothing of the server is imported: it is run as ``python -m rwarp serve``,
watched through HTTP and ``/proc`` (memory of the server and, separately, of its render
child; file descriptors; process states), and its stdout and stderr are captured to count
tracebacks and look for the token.

The full run takes about 20 minutes (the soak alone: 8 clients for 10 minutes); ``--quick``
shortens every test (the soak to 60 s: about 3 minutes in all on 2 cores, 4 against a
server that fails the targets) to check that the script and the server still work.

Results: ``out/soak/`` (``out/soak-quick/`` with ``--quick``) gets ``results.json``,
``results.md`` (the table, also printed), ``logs/`` (every server's output), ``metrics/``
(``GET /metrics`` of every server that has it, fetched before it is stopped) and
``soak_rss.png``; a full run also writes the chart to ``bench/charts/soak_rss.png``. A
missed target is a result, not an error: the exit status is 0 unless the command line is
wrong. Every socket and server is closed on the way out, Ctrl+C included. ``docs/reliability.md``
describes each test.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import json
import os
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import soak_connection_cases as connection
from bench import soak_input_cases as bad_input
from bench import soak_render_cases as render
from bench.common import append_section, machine_description, markdown_table, save_chart
from bench.soak_context import FULL, QUICK, Case, Context, Outcome, Plan
from bench.soak_fuzz import fuzz
from bench.soak_server import REPO, ServerPool

CHART = Path(__file__).resolve().parent / "charts" / "soak_rss.png"
SERVER_PATHS = ("common", "server", "pyproject.toml")  # what `rwarp serve` runs
CASES: list[Case] = [  # in the order they run: one server serves the first ones in turn
    bad_input.far_camera,
    bad_input.docs_vs_behaviour,
    connection.squatters,
    connection.camera_flood,
    connection.ping_flood_reading,
    connection.non_reading,
    connection.half_headers,
    connection.ping_flood,
    render.render_memory,
    bad_input.scene_cache,
    bad_input.token_in_logs,
    fuzz,
    render.hang,
    render.kill,
    render.soak,
]


async def run_guarded(case: Case, ctx: Context) -> Outcome:
    try:
        async with asyncio.timeout(case.limit_s(ctx.plan)):
            return await case.run(ctx)
    finally:
        ctx.close_all()


def run_case(case: Case, number: str, ctx: Context) -> dict[str, Any]:
    print(f"[{number}] {case.name}: start ({case.load(ctx.plan)})", flush=True)
    start = time.monotonic()
    try:
        outcome = asyncio.run(run_guarded(case, ctx))
        status = "pass" if outcome.passed else "FAIL"
    except Exception as error:  # a test that breaks is reported, the others still run
        text = "ran past its time limit" if isinstance(error, TimeoutError) else repr(error)
        outcome = Outcome(f"error: {text}"[:300], False, {"traceback": traceback.format_exc()})
        status = "error"
    seconds = time.monotonic() - start
    print(f"[{number}] {case.name}: {status} after {seconds:.0f} s: {outcome.figure}", flush=True)
    logs = sorted({str(server.log_path.relative_to(ctx.out_dir)) for server in ctx.servers})
    return {
        "name": case.name, "load": case.load(ctx.plan), "figure": outcome.figure,
        "target": case.target, "status": status, "seconds": round(seconds, 1),
        "server_logs": logs, "details": outcome.details,
    }  # fmt: skip


def draw_rss(result: dict[str, Any], paths: list[Path]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = result["details"]["rss_samples"]
    for path in paths:
        figure, axes = plt.subplots(figsize=(8, 3.6))
        times = [sample["t"] for sample in samples]
        for key, label in (("server_mb", "server process"), ("render_mb", "render process")):
            axes.plot(times, [sample[key] for sample in samples], marker=".", label=label)
        axes.axvline(result["details"]["warmup_s"], color="grey", linestyle=":", label="warm-up")
        axes.set_xlabel("seconds")
        axes.set_ylabel("RSS, MB")
        axes.set_ylim(bottom=0)
        axes.legend(loc="lower right")
        axes.set_title(f"rwarp serve, {result['load']}", fontsize=9)
        save_chart(figure, path)


def git(*args: str) -> str:
    try:
        done = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)
        return done.stdout.strip()
    except OSError:
        return ""


def describe_machine() -> str:
    try:
        from rwarp.common.gl import create_context

        context = create_context()
        try:
            return machine_description(context)
        finally:
            context.release()
    except Exception as error:  # no GL here: the CPU is still worth naming
        return f"{os.cpu_count()} cores (no GL context: {type(error).__name__})"


def write_report(out_dir: Path, header: dict[str, Any], results: list[dict[str, Any]]) -> str:
    (out_dir / "results.json").write_text(
        json.dumps({**header, "results": results}, indent=2, default=str) + "\n"
    )

    def cell(text: str) -> str:
        return " ".join(str(text).split()).replace("|", "\\|")

    rows = [[cell(r[k]) for k in ("name", "load", "figure", "target", "status")] for r in results]
    table = markdown_table(["test", "load", "figure", "target", "result"], rows)
    changed = " with uncommitted changes in common/, server/" if header["uncommitted"] else ""
    revision = header["revision"] + changed
    text = (
        f"# rwarp serve soak ({'quick' if header['quick'] else 'full'} run"
        f"{', interrupted' if header['interrupted'] else ''})\n\n"
        f"- date: {header['date']}\n- machine: {header['machine']}\n"
        f"- server: revision {revision}\n- command: `{header['command']}`\n"
        f"- took: {header['seconds']:.0f} s\n\n{table}\n"
    )
    (out_dir / "results.md").write_text(text)
    return text


def main() -> int:
    names = [case.name for case in CASES]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short durations (about 3 min)")
    parser.add_argument("--only", metavar="NAME[,NAME]", help=f"run these of {','.join(names)}")
    parser.add_argument("--out", type=Path, help="results folder (default out/soak[-quick])")
    args = parser.parse_args()
    chosen = args.only.split(",") if args.only else names
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        parser.error(f"unknown test(s) {', '.join(unknown)}; known: {', '.join(names)}")
    plan: Plan = QUICK if args.quick else FULL
    out_dir = (args.out or REPO / "out" / ("soak-quick" if plan.quick else "soak")).resolve()
    for folder, pattern in ((out_dir / "logs", "*.log"), (out_dir / "metrics", "*.prom")):
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob(pattern):  # an earlier run's
            old.unlink()
    for number in (signal.SIGINT, signal.SIGTERM):  # both clean up as Ctrl+C does
        signal.signal(number, signal.default_int_handler)
    header: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": describe_machine(), "revision": git("rev-parse", "--short", "HEAD"),
        "uncommitted": bool(git("status", "--porcelain", "--untracked-files=no", *SERVER_PATHS)),
        "quick": plan.quick,
        "command": " ".join(["python", "bench/soak.py", *sys.argv[1:]]), "interrupted": False,
    }  # fmt: skip
    pool = ServerPool(out_dir)
    results: list[dict[str, Any]] = []
    cases = [case for case in CASES if case.name in chosen]
    start = time.monotonic()
    try:
        for index, case in enumerate(cases, 1):
            pool.case_name = case.name
            ctx = Context(plan, out_dir, pool.get)
            results.append(run_case(case, f"{index}/{len(cases)}", ctx))
    except KeyboardInterrupt:
        header["interrupted"] = True
        print("interrupted: stopping the server and writing what was measured", flush=True)
        if len(results) < len(cases):
            case = cases[len(results)]
            row = {"name": case.name, "load": case.load(plan), "figure": "interrupted"}
            results.append(row | {"target": case.target, "status": "interrupted"})
    finally:
        pool.close()
    header |= {"seconds": time.monotonic() - start, "metrics": pool.metrics}
    for result in results:
        if result["name"] == "soak" and result["status"] != "error":
            draw_rss(result, [out_dir / "soak_rss.png"] + ([] if plan.quick else [CHART]))
    text = write_report(out_dir, header, results)
    if not (plan.quick or args.only or header["interrupted"]):
        append_section(
            "Server reliability (soak)",
            header["command"],
            header["machine"],
            text[text.index("| test |") :] + f"\nTook {header['seconds']:.0f} s; details in "
            "`docs/reliability.md` (what each test does) and `out/soak/results.json`.",
        )
    print("\n" + text, flush=True)
    print(f"results: {out_dir}/results.json, results.md, logs/, metrics/", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
