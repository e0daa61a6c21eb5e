"""What ``GET /metrics`` exports, in the Prometheus text format (``prometheus-client``).

One registry per server (tests run several servers in one process, and the library's global
registry would mix them). ``docs/serve.md`` lists every metric; names follow the Prometheus
conventions (``_total`` counters, ``_seconds`` and ``_bytes`` units).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

# From 1 ms to 10 s: a 64x36 frame on a GPU to a 1440p frame on a 2-core llvmpipe machine.
STAGE_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
STAGES = ("queue", "render", "encode", "send")
# One session's flow control at a scrape: (session id, throughput Mbit/s, round trip ms,
# window, quality of its newest frame); None where nothing is known yet.
SessionLink = tuple[str, float | None, float | None, int, int | None]
SESSION_GAUGES = (
    ("rwarp_session_link_mbps", "The session's throughput estimate, 10^6 bit/s"),
    ("rwarp_session_rtt_ms", "Its client's smallest recent round trip, ms"),
    ("rwarp_session_window", "Frames it may have in flight unacknowledged"),
    ("rwarp_session_quality", "Lossy quality of its newest frame (100: lossless)"),
)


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
        self.frame_acks = Counter(
            "rwarp_frame_acks",
            "Frame acknowledgements from clients: decoded true or false",
            ["decoded"],
            registry=registry,
        )
        for decoded in ("true", "false"):
            self.frame_acks.labels(decoded)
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

    def watch_sessions(self, read: Callable[[], Iterable[SessionLink]]) -> None:
        """Export the ``rwarp_session_*`` gauges from ``read()`` at each scrape (a closed
        session's series go with it)."""
        self.registry.register(_SessionCollector(read))

    def exposition(self) -> bytes:
        return generate_latest(self.registry)


class _SessionCollector(Collector):
    def __init__(self, read: Callable[[], Iterable[SessionLink]]) -> None:
        self._read = read

    def describe(self) -> Iterator[GaugeMetricFamily]:
        return iter(())  # the series come and go with the sessions

    def collect(self) -> Iterator[GaugeMetricFamily]:
        families = [
            GaugeMetricFamily(name, text, labels=["session"]) for name, text in SESSION_GAUGES
        ]
        nan = float("nan")
        for session_id, mbps, rtt_ms, window, quality in self._read():
            values = (mbps, rtt_ms, float(window), quality)
            for family, value in zip(families, values, strict=True):
                family.add_metric([session_id], nan if value is None else float(value))
        yield from families
