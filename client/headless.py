"""``rwarp view --headless``: the client run offscreen (EGL) along a camera path.

The same receiver and display loop as the window, without a window: it connects, waits for
the first frame (start-up only; the loop itself never waits on the network), then shows
``frames`` display frames at ``fps`` with the camera of ``path`` at ``i / fps`` seconds,
paced to the wall clock unless ``paced`` is off. Every frame is written as
``frame_NNNNN.png`` (``round(clip(c, 0, 1) * 255)`` of linear RGB, like ``rwarp warp``) and
described in ``log.json`` (format in ``docs/view.md``). Start-up notices go to stderr; a
server that refuses the session, or none within the connect timeout, ends the run with a
``UserError`` naming the server and the cause.
"""

from __future__ import annotations

import concurrent.futures
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rwarp.client.camera_path import CameraPath
from rwarp.client.display import ClientOptions, DisplayFrame, receiver_json
from rwarp.client.receiver import Receiver
from rwarp.client.stats import ConnectionState, ReceiverStats
from rwarp.common.cli import UserError, make_out_dir, user_gl_context
from rwarp.common.json_files import write_json
from rwarp.common.progress import progress

LOG_FORMAT = "rwarp-headless-log"
LOG_VERSION = 1


def run_headless(
    options: ClientOptions,
    path: CameraPath,
    frames: int,
    out: Path,
    fps: float = 30.0,
    paced: bool = True,
    first_frame_timeout_s: float = 60.0,
) -> dict[str, Any]:
    """Run the client offscreen; returns the log's summary (also written to out/log.json)."""
    from PIL import Image

    from rwarp.client.warp import WarpPipeline
    from rwarp.common.visualize import color_to_8bit

    make_out_dir(out)
    ctx = user_gl_context()
    pipeline = WarpPipeline(ctx)
    receiver = options.receiver(notify=print_notice)
    receiver.start()
    shown: list[DisplayFrame] = []
    # PNG compression runs beside the loop (Pillow lets go of the GIL while it deflates).
    writer = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="png")
    saved: list[concurrent.futures.Future[None]] = []
    loop = options.display_loop(pipeline, receiver)
    try:
        first_seq = loop.send_camera(path.at(0.0))  # the server renders for a camera only
        wait_for_first_frame(receiver, first_frame_timeout_s)
        start = time.perf_counter()
        for index in progress(range(frames), label="view"):
            if paced:
                _sleep_until(start + index / fps)
            frame = loop.step(path.at(index / fps))
            assert frame.result is not None  # a frame was received before the loop
            picture = Image.fromarray(color_to_8bit(frame.result.color))
            saved.append(writer.submit(picture.save, out / f"frame_{frame.number:05d}.png"))
            frame.result = None  # the arrays are not needed any more
            shown.append(frame)
        wall_s = time.perf_counter() - start
        for future in saved:
            future.result()
    finally:
        writer.shutdown(cancel_futures=True)
        receiver.stop()
        pipeline.release()
        ctx.release()
    summary = summarize(shown, wall_s)
    log = {
        "format": LOG_FORMAT,
        "version": LOG_VERSION,
        "options": {**options.summary(), "frames": frames, "fps": fps, "paced": paced},
        "welcome": _welcome_json(receiver),
        "start_seq": first_seq,  # the camera update sent before the loop: path.at(0)
        "summary": summary,
        "receiver": receiver_json(receiver.stats()),
        "frames": [{**f.log_entry(), "path_time_s": i / fps} for i, f in enumerate(shown)],
    }
    write_json(out / "log.json", log)
    session = options.session
    print(
        f"headless: {frames} frames at {session.width}x{session.height} in {wall_s:.2f} s "
        f"({summary['display_fps']:.1f} fps), median frame age {summary['age_ms_median']} ms, "
        f"median RTT {summary['rtt_ms_median']} ms -> {out}",
        file=sys.stderr,
    )
    return summary


def print_notice(line: str) -> None:
    """A start-up notice of the receiver (called on its thread) as a line on stderr."""
    print(f"rwarp view: {line}", file=sys.stderr, flush=True)


def gave_up_reason(stats: ReceiverStats, url: str) -> str | None:
    """Why the receiver has stopped trying, in one line; ``None`` while it goes on."""
    if stats.state == ConnectionState.REFUSED:
        return f"the server at {url} refused the session: {stats.error or 'no reason given'}"
    if stats.state == ConnectionState.FAILED:
        return stats.error  # names the address and the cause (client.session_rules)
    return None


def wait_for_first_frame(receiver: Receiver, timeout_s: float) -> None:
    """Block until the receiver has a frame; ``UserError`` naming the state if none comes
    (at once when the receiver gives up)."""
    if receiver.wait_for("frame", timeout_s):
        return
    stats = receiver.stats()
    gave_up = gave_up_reason(stats, receiver.url)
    if gave_up is not None:
        raise UserError(gave_up)
    reason = f": {stats.error}" if stats.error else ""
    raise UserError(f"no frame from {receiver.url} within {timeout_s:g} s ({stats.state}{reason})")


def summarize(frames: list[DisplayFrame], wall_s: float) -> dict[str, Any]:
    """Display fps, frame age, RTT and the step's parts over a run."""

    def median(values: list[float]) -> float | None:
        return round(statistics.median(values), 3) if values else None

    def p95(values: list[float]) -> float | None:
        if len(values) < 2:
            return median(values)
        return round(statistics.quantiles(values, n=20)[-1], 3)

    ages = [f.age_ms for f in frames if f.age_ms is not None]
    rtts = [f.receiver.rtt_ms for f in frames if f.receiver.rtt_ms is not None]
    warps = [f.warp_ms for f in frames]
    uploads = [f.upload_ms for f in frames if f.upload_ms > 0.0]
    received = {f.shown.number for f in frames if f.shown is not None}
    return {
        "frames": len(frames),
        "wall_s": round(wall_s, 3),
        "display_fps": round(len(frames) / wall_s, 2) if wall_s > 0 else None,
        "warp_ms_median": median(warps),
        "warp_fps": round(1e3 / statistics.median(warps), 1) if warps else None,
        "upload_ms_median": median(uploads),
        "age_ms_median": median(ages),
        "age_ms_p95": p95(ages),
        "rtt_ms_median": median(rtts),
        "mbit_per_s_mean": round(statistics.fmean(f.receiver.mbit_per_s for f in frames), 3)
        if frames
        else None,
        "received_frames_shown": len(received),
    }


def _welcome_json(receiver: Receiver) -> dict[str, Any] | None:
    welcome = receiver.stats().welcome
    return None if welcome is None else {**asdict(welcome), "scenes": list(welcome.scenes)}


def _sleep_until(deadline: float) -> None:
    delay = deadline - time.perf_counter()
    if delay > 0:
        time.sleep(delay)
