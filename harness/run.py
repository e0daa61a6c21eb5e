"""``rwarp harness``, deterministic mode: the real server and client on a simulated clock.

The event simulation (``rwarp.harness.events``) decides which references the server renders
and when each reaches the client; a real ``rwarp serve`` on loopback renders exactly those,
in order, over the websocket, and the client's receiver decodes them. Every display frame then
shows the newest arrived reference, warped with each method to the display camera, scored
against a raytrace at that camera. Output: ``frames.csv``, ``summary.json``, ``images/``
(``docs/harness.md``).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.client.camera_path import CameraPath
from rwarp.client.display import FrameLead
from rwarp.client.receiver import ReceivedFrame
from rwarp.client.warp import WarpPipeline, WarpResult, WarpSettings
from rwarp.common.cli import make_out_dir, user_gl_context
from rwarp.harness.errors import HarnessError
from rwarp.harness.events import Reference, simulate, start_choice
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.outputs import ServerLog, color8, heat, save, write_outputs
from rwarp.harness.paths import harness_path
from rwarp.harness.scoring import ApparentAge, score_frame
from rwarp.harness.server import LocalServer, ReferenceSource, hello_for, scene_source
from rwarp.harness.settings import UNSMOOTHED, HarnessSettings, Mode
from rwarp.server.session_state import PREDICTION_SAMPLES
from rwarp.server.stream_control import Choice


def run_harness(
    settings: HarnessSettings,
    network: NetworkProfile,
    out: Path,
    ctx: moderngl.Context | None = None,
) -> dict[str, Any]:
    """Run the harness and write its outputs to ``out``; returns the summary."""
    from rwarp.common.scene_json import SceneError
    from rwarp.server.builtin_scenes import load_scene
    from rwarp.server.raytracer import Raytracer

    make_out_dir(out / "images", shown=out)
    for old in (out / "images").glob("frame_*.png"):  # a new run's images only
        old.unlink()
    scene_dir = scene_source(settings.scene).scene_dir  # checks the name before any work
    try:
        scene = load_scene(settings.scene)  # the harness's own copy, for the ground truth
    except SceneError as error:
        raise HarnessError("scene", f": {error}") from None
    settings = settings.at_scene_camera(scene.camera)
    try:
        start = settings.start_camera()
    except ValueError as error:
        raise HarnessError(None, f"start camera (--eye, --target, --fov): {error}") from None
    try:
        path = harness_path(settings.path, start)
    except (OSError, ValueError) as error:
        raise HarnessError("path", f" {settings.path}: {error}") from None
    if settings.realtime and any(method.smoothing != "off" for method in settings.methods):
        raise HarnessError(
            "realtime", ": smoothed methods (full+thesis, full+aware) need the default mode"
        )
    if settings.realtime and len({settings.mode_of(method) for method in settings.methods}) > 1:
        raise HarnessError("realtime", " runs one stream: +predict methods need --predict there")
    own_ctx = ctx is None
    context = user_gl_context() if ctx is None else ctx
    modes = sorted({settings.mode_of(method) for method in settings.methods}, key=_mode_order)
    pipelines = {mode: WarpPipeline(context) for mode in modes}
    tracer = Raytracer(scene, context)
    started = time.perf_counter()
    try:
        with _server(settings.server, scene_dir) as url:
            hello = hello_for(settings.session, settings.server is not None)
            if settings.realtime:
                rows, log = _realtime_and_score(
                    settings, network, path, url, pipelines, tracer, out
                )
            else:
                with contextlib.ExitStack() as stack:
                    sources = {
                        mode: stack.enter_context(
                            ReferenceSource(
                                url,
                                replace(hello, smooth_normals=mode[0]),
                                given=settings.server is not None,
                            )
                        )
                        for mode in modes
                    }
                    rows, log = _simulate_and_score(
                        settings, network, path, sources, pipelines, tracer, out
                    )
    finally:
        for pipeline in pipelines.values():
            pipeline.release()
        tracer.release()
        if own_ctx:
            context.release()
    summary = write_outputs(settings.json(), network, rows, log, out)
    print(
        f"harness: {settings.frames} frames x {len(settings.methods)} methods in "
        f"{time.perf_counter() - started:.1f} s -> {out}",
        file=sys.stderr,
    )
    return summary


class _server:  # noqa: N801 - used as a context manager
    def __init__(self, url: str | None, scene_dir: Path | None) -> None:
        self.url = url
        self.scene_dir = scene_dir
        self.local: LocalServer | None = None

    def __enter__(self) -> str:
        if self.url is not None:
            return self.url
        self.local = LocalServer(self.scene_dir).__enter__()
        return self.local.url

    def __exit__(self, *exc_info: object) -> None:
        if self.local is not None:
            self.local.__exit__(*exc_info)


def _mode_order(mode: Mode) -> tuple[int, bool]:
    return ("off", "thesis", "aware").index(mode[0]), mode[1]


def _simulate_and_score(
    settings: HarnessSettings,
    network: NetworkProfile,
    path: CameraPath,
    sources: dict[Mode, ReferenceSource],
    pipelines: dict[Mode, WarpPipeline],
    tracer: Any,
    out: Path,
) -> tuple[list[dict[str, Any]], ServerLog]:
    hz = settings.display_hz
    log = ServerLog()
    fetched: dict[int, dict[Mode, ReceivedFrame]] = {}
    modes = list(sources)

    def camera_time_ms(frame: int) -> float:
        return 1e3 * frame / hz

    for source in sources.values():  # warm-up renders, left out of the measured times
        source.fetch(path.at(0.0), 0.0, choice=start_choice(settings.session))

    ages = FrameLead()  # of the display frames scored

    def render(frame: int, choice: Choice) -> tuple[float, int, int]:
        received: dict[Mode, ReceivedFrame] = {}
        lead = ages.ms
        camera = path.at(frame / hz)
        for mode, source in sources.items():
            ahead = lead if mode[1] else 0.0
            received[mode] = source.fetch(camera, camera_time_ms(frame), ahead, lead, choice)
        first = received[modes[0]]
        log.add(first)
        fetched[len(log.nbytes) - 1] = received
        measured = 1e-3 * (first.header.render_ms + first.header.encode_ms)
        server_s = measured if settings.render_ms is None else 1e-3 * settings.render_ms
        return server_s, first.nbytes, first.frame.width * first.frame.height

    # A predicted pose depends on the cameras before it: two frames render the same view
    # only when the camera stood still over both predictions' samples.
    history = PREDICTION_SAMPLES if any(predicted for _, predicted in modes) else 0

    def same_view(a: int, b: int) -> bool:
        first = path.at(max(0, min(a, b) - history) / hz).view()
        return all(
            np.array_equal(first, path.at(k / hz).view())
            for k in range(max(0, min(a, b) - history), max(a, b) + 1)
        )

    scorer = _Scorer(settings, path, pipelines, tracer, out)
    shown = _Shown()
    frames, next_frame = settings.frames, 0
    bar = iter(_progress(range(frames), frames))
    for reference in simulate(network, frames, hz, render, settings.session, same_view):
        layers = fetched.pop(reference.index)
        log.schedule.append(reference)
        if reference.link_mbps is not None:
            log.link_mbps.append(reference.link_mbps)
        if reference.arrival_s is None:
            continue  # lost on the way down
        # Every later reference arrives after this one: the frames before it are decided.
        while next_frame < frames and next_frame / hz < reference.arrival_s:
            current = shown.at(next_frame / hz)
            ages.add(1e3 * (next_frame - current[0].camera_frame) / hz)
            scorer.frame(next_frame, *current)
            next(bar, None)
            next_frame += 1
        shown.add(reference, layers)
    while next_frame < frames:
        scorer.frame(next_frame, *shown.at(next_frame / hz))
        next(bar, None)
        next_frame += 1
    next(bar, None)
    return scorer.rows, log


def _realtime_and_score(
    settings: HarnessSettings,
    network: NetworkProfile,
    path: CameraPath,
    url: str,
    pipelines: dict[Mode, WarpPipeline],
    tracer: Any,
    out: Path,
) -> tuple[list[dict[str, Any]], ServerLog]:
    from rwarp.harness.realtime import realtime_schedule

    hello = hello_for(settings.session, settings.server is not None)
    scorer = _Scorer(settings, path, pipelines, tracer, out)
    log, seen = ServerLog(), set[int]()
    (mode,) = {settings.mode_of(method) for method in settings.methods}
    schedule = realtime_schedule(
        url, hello, network, path, settings.frames, settings.display_hz, predict=mode[1]
    )
    bar = iter(_progress(range(settings.frames), settings.frames))
    for number, reference, frame in schedule:
        if frame.number not in seen:
            seen.add(frame.number)
            log.add(frame)
        scorer.frame(number, reference, {mode: frame})
        next(bar, None)
    next(bar, None)
    return scorer.rows, log


class _Shown:
    """The references that have arrived or are on the way, in arrival order."""

    def __init__(self) -> None:
        self.queue: deque[tuple[Reference, dict[Mode, ReceivedFrame]]] = deque()
        self.current: tuple[Reference, dict[Mode, ReceivedFrame]] | None = None

    def add(self, reference: Reference, layers: dict[Mode, ReceivedFrame]) -> None:
        self.queue.append((reference, layers))

    def at(self, time_s: float) -> tuple[Reference, dict[Mode, ReceivedFrame]]:
        """The newest reference arrived by ``time_s``."""
        while self.queue and (self.queue[0][0].arrival_s or 0.0) <= time_s:
            self.current = self.queue.popleft()
        assert self.current is not None, "reference 0 is there from the start"
        return self.current


class _Scorer:
    """Warps each display frame with every method and scores it against the raytrace."""

    def __init__(
        self,
        settings: HarnessSettings,
        path: CameraPath,
        pipelines: dict[Mode, WarpPipeline],
        tracer: Any,
        out: Path,
    ) -> None:
        self.settings, self.path, self.pipelines, self.tracer = settings, path, pipelines, tracer
        self.images = out / "images"
        self.rows: list[dict[str, Any]] = []
        self.errors: dict[str, NDArray[np.float64]] = {}
        self.uploaded: dict[Mode, ReceivedFrame] = {}
        self.host = tracer.allocate_host_frame(settings.session.width, settings.session.height)
        # Per object id: whether it is glass (its pixels are the refractive ones scored apart).
        self.glass = None if tracer.glass is None else tracer.glass[:, 0] > 0.0
        self.apparent = ApparentAge(
            settings.display_hz, settings.session.width, settings.session.height
        )

    def frame(self, number: int, reference: Reference, layers: dict[Mode, ReceivedFrame]) -> None:
        settings = self.settings
        time_s = number / settings.display_hz
        camera = self.path.at(time_s)
        width, height = settings.session.width, settings.session.height
        truth = self.tracer.render(camera, width, height, "off", self.host)
        self.apparent.add_truth(number, truth.final)
        for mode, pipeline in self.pipelines.items():
            if self.uploaded.get(mode) is not layers[mode]:
                pipeline.upload(layers[mode].frame, layers[mode].arrays)
                self.uploaded[mode] = layers[mode]
        base = self.pipelines.get(UNSMOOTHED) or next(iter(self.pipelines.values()))
        source_reflects = base.warp(camera, width, height, WarpSettings("full", steps=0)).reflective
        transmissive = None if self.glass is None else self.glass[np.maximum(truth.object_id, 0)]
        if transmissive is not None:
            transmissive &= truth.object_id >= 0
        keep = number in settings.keep_frames
        if keep:
            save(self.images / f"frame_{number:05d}_truth.png", color8(truth.final))
        # Each frame starts the methods one further along, so that no method always runs
        # first (measured: the same settings timed 10 ms apart by their place in the order).
        # Rows still follow settings.methods.
        shift = number % len(settings.methods)
        rows: dict[str, dict[str, Any]] = {}
        for method in (*settings.methods[shift:], *settings.methods[:shift]):
            start = time.perf_counter()
            result: WarpResult = self.pipelines[settings.mode_of(method)].warp(
                camera, width, height, method.settings
            )
            warp_ms = 1e3 * (time.perf_counter() - start)
            scores, error = score_frame(
                result,
                truth,
                source_reflects,
                self.errors.get(method.name),
                settings.flip,
                transmissive,
            )
            self.errors[method.name] = error
            age_ms = 1e3 * (time_s - reference.camera_frame / settings.display_hz)
            rows[method.name] = {
                "frame": number,
                "time_s": round(time_s, 6),
                "method": method.name,
                "reference_seq": reference.camera_frame,
                "frame_age_ms": round(age_ms, 3),
                "apparent_age_ms": round(
                    self.apparent.age_ms(number, result.color, ~result.undefined), 3
                ),
                **scores,
                "warp_ms": warp_ms,
            }
            if keep:
                stem = self.images / f"frame_{number:05d}_{method.name}"
                save(stem.with_name(stem.name + ".png"), color8(result.color))
                save(stem.with_name(f"frame_{number:05d}_error_{method.name}.png"), heat(error))
        self.rows.extend(rows[method.name] for method in settings.methods)


def _progress(items: Iterable[int], total: int) -> Iterator[int]:
    try:
        from rwarp.common.progress import progress
    except ImportError:
        return _counter(items, total)
    return iter(progress(items, total, "harness"))


def _counter(items: Iterable[int], total: int) -> Iterator[int]:
    for index, item in enumerate(items):
        if index % 10 == 0 or index == total - 1:
            print(f"\rharness: frame {index + 1}/{total}", end="", file=sys.stderr, flush=True)
        yield item
    print(file=sys.stderr)
