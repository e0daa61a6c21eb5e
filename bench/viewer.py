"""What a user sees end to end: the real ``rwarp serve`` and ``rwarp view --headless`` on one
machine, as two processes, at three display sizes.

Usage: python bench/viewer.py [--sizes 320x180,960x540,1280x720] [--frames 60] [--codec lossless]
       [--view-options "--references 2 --guard-budget 1.5"] [--no-record]

Each size runs the viewer's defaults (scene ``thesis``, guard band 0.2, full warp, 30 Hz
orbit paced to the wall clock) against a server started for the run, and reads the viewer's
log.json: display frames per second, received frames per second, frame age (now minus the
client time of the camera the shown frame was rendered for) as median and 95th percentile,
and the median decode (client), render and encode (server) and warp (client) times. Targets
of the frame-path issue are checked: at 960x540 the median frame age at most twice render +
warp plus 200 ms (nothing queues), at 320x180 at least 15 display fps and a median frame age
of at most 200 ms. A chart goes to bench/charts/viewer.png.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart
from rwarp.common.gl import create_context
from rwarp.server.threaded_server import wait_healthy
from tests.servers import free_port

CHART = Path(__file__).resolve().parent / "charts" / "viewer.png"
READY_TIMEOUT_S = 120.0


def rwarp() -> list[str]:
    """The ``rwarp`` command of this checkout (its entry point run by this interpreter)."""
    return [sys.executable, "-m", "rwarp"]


def start_server(port: int) -> subprocess.Popen[bytes]:
    command = [*rwarp(), "serve", "--port", str(port), "--log-level", "warning"]
    server = subprocess.Popen(command, cwd=Path(__file__).resolve().parents[1])
    try:
        wait_healthy(f"http://127.0.0.1:{port}", lambda: server.poll() is None, READY_TIMEOUT_S)
    except RuntimeError:
        server.kill()
        raise
    return server


def run_viewer(
    port: int, width: int, height: int, frames: int, codec: str, extra: list[str]
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as out:
        command = [
            *rwarp(), "view", "--headless", "--server", f"ws://127.0.0.1:{port}/ws",
            "--width", str(width), "--height", str(height), "--frames", str(frames),
            "--path", "orbit", "--codec", codec, "--out", out, *extra,
        ]  # fmt: skip
        subprocess.run(command, check=True, cwd=Path(__file__).resolve().parents[1])
        log: dict[str, Any] = json.loads((Path(out) / "log.json").read_text())
        return log


def numbers(log: dict[str, Any]) -> dict[str, float]:
    summary = log["summary"]
    shown = [f["shown"] for f in log["frames"] if f["shown"] is not None]
    # Each received frame once (a frame stays shown until the next one is decoded).
    distinct = {entry["received_number"]: entry for entry in shown}.values()

    def median(values: list[float]) -> float:
        return statistics.median(values) if values else float("nan")

    received = log["receiver"]["frames_decoded"]
    return {
        "display_fps": summary["display_fps"],
        "received_fps": received / summary["wall_s"],
        "age_median": summary["age_ms_median"],
        "age_p95": summary["age_ms_p95"],
        "decode": median([e["decode_ms"] for e in distinct]),
        "render": median([e["server_ms"]["render"] for e in distinct]),
        "encode": median([e["server_ms"]["encode"] for e in distinct]),
        "warp": summary["warp_ms_median"],
        "upload": summary["upload_ms_median"] or 0.0,
        "kB": median([e["bytes"] / 1e3 for e in distinct]),
    }


def verdict(width: int, n: dict[str, float]) -> str:
    if width == 960:
        bound = 2.0 * (n["render"] + n["warp"]) + 200.0
        ok = n["age_median"] <= bound
        return f"age ≤ {bound:.0f} ms: {'met' if ok else 'MISSED'}"
    if width == 320:
        ok = n["display_fps"] >= 15.0 and n["age_median"] <= 200.0
        return f"≥ 15 fps, age ≤ 200 ms: {'met' if ok else 'MISSED'}"
    return ""


def chart_path(view_options: str) -> Path:
    """viewer.png, or viewer_<options>.png for a run with more view options."""
    suffix = "".join(c if c.isalnum() else "_" for c in view_options.strip("- ")).strip("_")
    return CHART if not suffix else CHART.with_name(f"viewer_{suffix}.png")


def chart(rows: list[tuple[str, dict[str, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [label for label, _ in rows]
    figure, (fps_axes, age_axes) = plt.subplots(1, 2, figsize=(10, 3.6))
    x = range(len(rows))
    fps_axes.bar([i - 0.2 for i in x], [n["display_fps"] for _, n in rows], 0.4, label="display")
    fps_axes.bar([i + 0.2 for i in x], [n["received_fps"] for _, n in rows], 0.4, label="received")
    fps_axes.set_xticks(list(x), labels)
    fps_axes.set_ylabel("frames per second")
    fps_axes.legend()
    age_axes.bar([i - 0.2 for i in x], [n["age_median"] for _, n in rows], 0.4, label="median")
    age_axes.bar([i + 0.2 for i in x], [n["age_p95"] for _, n in rows], 0.4, label="95th pct")
    age_axes.set_xticks(list(x), labels)
    age_axes.set_ylabel("frame age, ms")
    age_axes.legend()
    figure.suptitle("rwarp serve + rwarp view --headless on one machine (thesis, orbit)")
    save_chart(figure, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="320x180,960x540,1280x720")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--codec", default="lossless", choices=["lossless", "lossy"])
    parser.add_argument(
        "--view-options", default="", help="more rwarp view options, e.g. '--references 2'"
    )
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    extra = args.view_options.split()
    sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",")]
    port = free_port()
    server = start_server(port)
    results: list[tuple[str, dict[str, float]]] = []
    rows = []
    try:
        for width, height in sizes:
            n = numbers(run_viewer(port, width, height, args.frames, args.codec, extra))
            results.append((f"{width}x{height}", n))
            rows.append(
                [
                    f"{width}x{height}",
                    f"{n['display_fps']:.1f}",
                    f"{n['received_fps']:.1f}",
                    f"{n['age_median']:.0f}",
                    f"{n['age_p95']:.0f}",
                    *(f"{n[key]:.1f}" for key in ("decode", "upload", "render", "encode", "warp")),
                    f"{n['kB']:.0f}",
                    verdict(width, n),
                ]
            )
            print(" | ".join(rows[-1]), flush=True)
    finally:
        server.terminate()
        server.wait(30)
    chart(results, chart_path(args.view_options))
    columns = ["display", "display fps", "received fps", "age median ms", "age p95 ms"]
    columns += ["decode ms", "upload ms", "render ms", "encode ms", "warp ms", "kB/frame"]
    columns += ["target"]
    body = (
        f"`rwarp serve` and `rwarp view --headless --frames {args.frames} --path orbit` "
        f"(thesis, guard band 0.2, full warp, pose prediction on, 30 Hz paced, {args.codec} "
        "codec) as two "
        f"processes on this machine, sharing its {os.cpu_count()} cores"
        + (f", with `{args.view_options}`" if extra else "")
        + ". Frame age = display "
        "time minus the client time of the camera the shown frame was rendered for; decode "
        "and upload on the client, render and encode on the server (medians over the frames "
        "received); warp = the client's warp call with readback (the headless viewer writes "
        "every frame as a PNG).\n\n"
        + markdown_table(columns, rows)
        + f"\n\n![{chart_path(args.view_options).name}]"
        + f"(bench/charts/{chart_path(args.view_options).name})\n"
    )
    if not args.no_record:
        ctx = create_context()
        title = "Viewer end to end" + (f" ({args.view_options})" if extra else "")
        command = "python bench/viewer.py" + "".join(
            f" --{name} {getattr(args, name)}"
            for name in ("sizes", "frames", "codec")
            if getattr(args, name) != parser.get_default(name)
        )
        command += f' --view-options "{args.view_options}"' if extra else ""
        append_section(title, command, machine_description(ctx), body)


if __name__ == "__main__":
    main()
