"""The product on real shaped links: ``rwarp serve`` + ``rwarp view --headless`` in a network
namespace whose loopback the kernel shapes with a token bucket (real TCP end to end).

Usage: python bench/link.py [--rates 2,5,10,25,100 --sizes 320x180,960x540 --seconds 15
                             --long-seconds 60 --view-options "--codec lossy" --no-record]

For each rate and display size: a fresh namespace (``ip netns``), its loopback given a real
link's MTU (1500 bytes) and shaped by ``tc qdisc add dev lo root tbf rate R burst 64kbit
latency 200ms``, a server and a headless
viewer inside it (defaults: thesis, orbit at 30 fps, paced; the viewer's default codec is
``auto``). From the viewer's log.json: median and 95th-percentile frame age by thirds of the
run (a stream that queues grows from third to third), display and received frames a second,
the codec the server chose (share of the shown frames), its throughput estimate and the bytes
received. Then one long run (``--long-seconds``) at 5 Mbit/s and 320x180. Needs root (network
namespaces, tc); without it the script says so in one line and exits 0. A chart of frame age
against rate goes to bench/charts/link.png, the long run's age over time to link_long.png (a
run with other arguments: link_<view options>_<hash of the arguments>.png, and its section
names them).

Targets (issue 19): at 5 Mbit/s, 320x180, median frame age ≤ 350 ms and the last third ≤ the
first + 100 ms; at 100 Mbit/s, the age as on an unshaped loopback (about 131 ms before flow
control, BENCHMARKS.md "Viewer end to end").
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import append_section, machine_description, markdown_table, save_chart

ROOT = Path(__file__).resolve().parents[1]
CHARTS = ROOT / "bench" / "charts"
PORT = 8765  # each namespace has a loopback of its own
READY_TIMEOUT_S = 120.0
FPS = 30
THIN = (5.0, "320x180")
THIN_AGE_MS, THIN_GROWTH_MS = 350.0, 100.0
STILL_S = 3.0


def missing_privileges() -> str | None:
    """Why this machine cannot shape links here, or None."""
    if os.geteuid() != 0:
        return "needs root (ip netns, tc)"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"needs the {tool!r} command (Debian: iproute2)"
    return None


class ShapedNamespace:
    """A network namespace whose loopback carries ``mbps`` through a token bucket."""

    def __init__(self, mbps: float) -> None:
        self.name = f"rwarp-link-{os.getpid()}"
        self.mbps = mbps

    def __enter__(self) -> ShapedNamespace:
        subprocess.run(["ip", "netns", "add", self.name], check=True)
        # A real link's MTU: loopback's 64 KiB segments are larger than the bucket's 8 KiB
        # burst, and tbf drops a packet that can never fit (the stream would stall).
        self.run(["ip", "link", "set", "lo", "mtu", "1500", "up"])
        rate = f"{self.mbps:g}mbit"
        self.run(["tc", "qdisc", "add", "dev", "lo", "root", "tbf", "rate", rate, "burst",
                  "64kbit", "latency", "200ms"])  # fmt: skip
        return self

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["ip", "netns", "del", self.name], check=False)

    def command(self, command: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *command]

    def run(self, command: list[str]) -> None:
        subprocess.run(self.command(command), check=True)


def rwarp() -> list[str]:
    return [sys.executable, "-m", "rwarp"]


def start_server(space: ShapedNamespace) -> subprocess.Popen[bytes]:
    command = space.command([*rwarp(), "serve", "--port", str(PORT), "--log-level", "warning"])
    server = subprocess.Popen(command, cwd=ROOT)
    probe = space.command([sys.executable, "-c", HEALTH_PROBE])
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"rwarp serve exited with {server.returncode}")
        if subprocess.run(probe, capture_output=True).returncode == 0:
            return server
        time.sleep(0.5)
    server.kill()
    raise RuntimeError("rwarp serve did not become ready")


HEALTH_PROBE = (
    "import json, urllib.request, sys\n"
    f"r = urllib.request.urlopen('http://127.0.0.1:{PORT}/health', timeout=2)\n"
    "sys.exit(0 if json.loads(r.read()).get('status') == 'ok' else 1)\n"
)


def still_path(folder: Path) -> Path:
    """A camera path file that never moves (the viewer's default start camera)."""
    from rwarp.client.camera_path import Keyframe, RecordedPath, save_path
    from rwarp.common.camera import Camera

    start = Camera.look_at((0.0, 5.0, 9.0), (0.0, 1.0, -1.0), (0.0, 1.0, 0.0), 60.0)
    file = folder / "still.json"
    save_path(file, RecordedPath((Keyframe(0.0, start),)))
    return file


def run_once(
    mbps: float, size: str, seconds: float, options: list[str], path: str = "orbit"
) -> dict[str, Any]:
    width, height = size.split("x")
    with ShapedNamespace(mbps) as space, tempfile.TemporaryDirectory() as out:
        server = start_server(space)
        try:
            command = space.command([
                *rwarp(), "view", "--headless", "--server", f"ws://127.0.0.1:{PORT}/ws",
                "--width", width, "--height", height, "--frames", str(round(seconds * FPS)),
                "--fps", str(FPS), "--path", path, "--out", out, *options,
            ])  # fmt: skip
            print("+", f"{mbps:g} Mbit/s", " ".join(command[6:]), file=sys.stderr, flush=True)
            subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            log: dict[str, Any] = json.loads((Path(out) / "log.json").read_text())
            if os.environ.get("RWARP_LINK_KEEP") and path == "orbit":
                shutil.copy(Path(out) / "log.json", os.environ["RWARP_LINK_KEEP"])
        finally:
            server.terminate()
            server.wait(30)
    return log


def numbers(log: dict[str, Any]) -> dict[str, Any]:
    frames = log["frames"]
    ages = [f["shown"]["age_ms"] for f in frames if f["shown"] and f["shown"]["age_ms"]]
    third = max(1, len(ages) // 3)
    thirds = [ages[:third], ages[third : 2 * third], ages[2 * third :]]
    shown = {f["shown"]["frame_number"]: f["shown"] for f in frames if f["shown"]}.values()
    chosen = collections.Counter(
        f"{s['codec']} q{s['quality']} {s['size'][0]}x{s['size'][1]}" for s in shown
    )
    estimates = [s["link_mbps"] for s in shown if s["link_mbps"] is not None]
    summary, receiver = log["summary"], log["receiver"]
    return {
        "median": statistics.median(ages),
        "p95": _p95(ages),
        "thirds": [statistics.median(part) for part in thirds],
        "thirds_p95": [_p95(part) for part in thirds],
        "display_fps": summary["display_fps"],
        "received_fps": receiver["frames_decoded"] / summary["wall_s"],
        "chosen": chosen.most_common(),
        "link_mbps": statistics.median(estimates) if estimates else float("nan"),
        "MB": receiver["bytes_received"] / 1e6,
        "undecoded": receiver["frames_undecoded"],
        "ages": ages,
    }


def _p95(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]


def verdict(mbps: float, size: str, n: dict[str, Any]) -> str:
    if (mbps, size) != THIN:
        return "-"
    first, _, last = n["thirds"]
    met = n["median"] <= THIN_AGE_MS and last <= first + THIN_GROWTH_MS
    return "met" if met else "MISSED"


def row(label: str, mbps: float, size: str, n: dict[str, Any]) -> list[str]:
    thirds = " → ".join(f"{value:.0f}" for value in n["thirds"])
    thirds_p95 = " → ".join(f"{value:.0f}" for value in n["thirds_p95"])
    total = sum(count for _, count in n["chosen"])
    chosen = ", ".join(f"{name} {100 * count / total:.0f} %" for name, count in n["chosen"])
    return [
        label, f"{mbps:g}", size, f"{n['median']:.0f}", f"{n['p95']:.0f}", thirds, thirds_p95,
        f"{n['display_fps']:.1f}", f"{n['received_fps']:.1f}", chosen,
        f"{n['link_mbps']:.2f}", f"{n['MB']:.1f}", str(n["undecoded"]), verdict(mbps, size, n),
    ]  # fmt: skip


HEADERS = [
    "run", "Mbit/s", "size", "median age ms", "p95 age ms", "median by thirds",
    "p95 by thirds", "display fps", "received fps", "server chose (shown frames)",
    "link estimate Mbit/s", "MB received", "undecoded", "target",
]  # fmt: skip


def charts(
    results: dict[tuple[float, str], dict[str, Any]], long: dict[str, Any] | None, stem: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 5))
    for size in sorted({size for _, size in results}):
        rates = sorted(rate for rate, s in results if s == size)
        for key, style in (("median", "-o"), ("p95", ":^")):
            values = [results[(rate, size)][key] for rate in rates]
            axes.plot(rates, values, style, label=f"{size} {key}")
    axes.set_xscale("log")
    axes.set_xlabel("shaped link, Mbit/s (tc tbf, log)")
    axes.set_ylabel("frame age, ms")
    axes.set_title(f"rwarp serve + rwarp view --headless, orbit ({stem})")
    axes.legend()
    axes.grid(True, which="both", alpha=0.3)
    save_chart(figure, CHARTS / f"{stem}.png")
    if long is not None:
        figure, axes = plt.subplots(figsize=(8, 4))
        ages = long["ages"]
        axes.plot([k / FPS for k in range(len(ages))], ages, linewidth=0.8)
        axes.set_xlabel("display time, s")
        axes.set_ylabel("frame age, ms")
        axes.set_title(f"{THIN[0]:g} Mbit/s, {THIN[1]}: frame age over the long run")
        axes.grid(True, alpha=0.3)
        save_chart(figure, CHARTS / f"{stem}_long.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="2,5,10,25,100")
    parser.add_argument("--sizes", default="320x180,960x540")
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--long-seconds", type=float, default=60.0, help="0: no long run")
    parser.add_argument("--view-options", default="", help="more rwarp view options")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args()
    problem = missing_privileges()
    if problem is not None:
        print(f"bench/link.py: skipped, it {problem}", file=sys.stderr)
        return
    options = args.view_options.split()
    results: dict[tuple[float, str], dict[str, Any]] = {}
    rows = []
    for size in args.sizes.split(","):
        for mbps in (float(rate) for rate in args.rates.split(",")):
            results[(mbps, size)] = numbers(run_once(mbps, size, args.seconds, options))
            rows.append(row(f"{args.seconds:g} s", mbps, size, results[(mbps, size)]))
            print(" | ".join(rows[-1]), flush=True)
    long = None
    if args.long_seconds > 0:
        long = numbers(run_once(THIN[0], THIN[1], args.long_seconds, options))
        rows.append(row(f"{args.long_seconds:g} s", THIN[0], THIN[1], long))
        print(" | ".join(rows[-1]), flush=True)
    with tempfile.TemporaryDirectory() as folder:  # a still camera: what it costs
        still = run_once(100.0, THIN[1], STILL_S, options, str(still_path(Path(folder))))
    receiver = still["receiver"]
    still_text = (
        f"Still camera (100 Mbit/s, {THIN[1]}, the same view {FPS} times a second for "
        f"{STILL_S:g} s after the first frame): {receiver['frames_received']} frames, "
        f"{receiver['bytes_received'] / 1e3:.1f} kB received in all (target: at most 2 "
        "frames after the first).\n\n"
    )
    print(still_text, flush=True)
    # A run with other arguments than the defaults records them and charts apart, so that it
    # neither hides how to reproduce it nor replaces the default sweep's charts.
    given = [arg for arg in sys.argv[1:] if arg != "--no-record"]
    command = " ".join(["sudo python bench/link.py", *(shlex.quote(arg) for arg in given)])
    named = re.sub(r"[^a-z0-9]+", "_", args.view_options).strip("_")
    digest = hashlib.sha1(" ".join(given).encode()).hexdigest()[:6]
    stem = "_".join(["link", *([named] if named else []), digest]) if given else "link"
    if not args.no_record:  # --no-record: print only, the charts too stay as they are
        charts(results, long, stem)
    options_text = f" `{args.view_options}`" if args.view_options else ""
    body = (
        "`rwarp serve` and `rwarp view --headless --path orbit --fps 30`"
        + options_text
        + " inside a network namespace whose loopback (MTU 1500) is shaped by `tc qdisc add dev "
        "lo root tbf rate R burst 64kbit latency 200ms` (real TCP through a real bottleneck; "
        "server and viewer share the machine's cores). Frame age: display time minus the client "
        "time of the camera the shown frame answers. Targets: 5 Mbit/s, 320x180: median ≤ "
        f"{THIN_AGE_MS:g} ms, last third ≤ first third + {THIN_GROWTH_MS:g} ms.\n\n"
        + markdown_table(HEADERS, rows)
        + "\n\n"
        + still_text
        + f"\n\n![{stem}.png](bench/charts/{stem}.png)\n"
        + (f"\n![{stem}_long.png](bench/charts/{stem}_long.png)\n" if long is not None else "")
    )
    if not args.no_record:
        from rwarp.common.gl import create_context

        machine = machine_description(create_context())
        append_section("Real shaped links", command, machine, body)


if __name__ == "__main__":
    main()
