"""What ``GET /metrics`` exports, in the Prometheus text format (``prometheus-client``).

One registry per server (tests run several servers in one process, and the library's global
registry would mix them). ``docs/serve.md`` lists every metric; names follow the Prometheus
conventions (``_total`` counters, ``_seconds`` and ``_bytes`` units).
"""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

# From 1 ms to 10 s: a 64x36 frame on a GPU to a 1440p frame on a 2-core llvmpipe machine.
STAGE_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
STAGES = ("queue", "render", "encode", "send")


class ServerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        registry = self.registry
        self.sessions = Gauge("rwarp_sessions", "Open sessions (welcomed)", registry=registry)
        self.pending = Gauge(
            "rwarp_preauth_connections",
            "Websocket connections that have not sent a valid HELLO yet",
            registry=registry,
        )
        self.frames_rendered = Counter(
            "rwarp_frames_rendered", "Frames the render process finished", registry=registry
        )
        self.frames_sent = Counter(
            "rwarp_frames_sent", "Frames written to a session's socket", registry=registry
        )
        self.bytes_sent = Counter(
            "rwarp_frame_bytes_sent", "Bytes of the frames written to sockets", registry=registry
        )
        self.stage_seconds = Histogram(
            "rwarp_stage_seconds",
            "Time per frame and stage: queue (camera received to render start), render "
            "(raytrace and readback), encode (entropy coding), send (socket write)",
            ["stage"],
            buckets=STAGE_BUCKETS_S,
            registry=registry,
        )
        self.refusals = Counter(
            "rwarp_closes",
            "Connections the server closed or refused, by close code",
            ["code"],
            registry=registry,
        )
        self.cameras = Counter(
            "rwarp_camera_updates",
            "Camera updates received: used (validated and rendered) or superseded (a newer "
            "one arrived before this one was looked at)",
            ["outcome"],
            registry=registry,
        )
        self.restarts = Counter(
            "rwarp_render_process_restarts",
            "Times the render process was restarted after it died or hung",
            registry=registry,
        )
        self.render_up = Gauge(
            "rwarp_render_process_up",
            "1 while the render process answers its heartbeat, else 0",
            registry=registry,
        )
        for outcome in ("used", "superseded"):
            self.cameras.labels(outcome)
        for stage in STAGES:  # export every series from the start, not on first use
            self.stage_seconds.labels(stage)

    def observe_frame(self, queue_ms: float, render_ms: float, encode_ms: float) -> None:
        for stage, ms in (("queue", queue_ms), ("render", render_ms), ("encode", encode_ms)):
            self.stage_seconds.labels(stage).observe(ms / 1e3)
        self.frames_rendered.inc()

    def observe_send(self, nbytes: int, seconds: float) -> None:
        self.frames_sent.inc()
        self.bytes_sent.inc(nbytes)
        self.stage_seconds.labels("send").observe(seconds)

    def closed(self, code: int) -> None:
        self.refusals.labels(str(code)).inc()

    def watch(self, up: Callable[[], bool]) -> None:
        """Read ``rwarp_render_process_up`` from ``up()`` at each scrape."""
        self.render_up.set_function(lambda: 1.0 if up() else 0.0)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)
