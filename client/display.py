"""One display frame of the client, shared by the desktop viewer and the headless runner.

``DisplayLoop.step(camera)`` sends the camera to the server, uploads the newest received
frame if it is new (once per received frame), and warps whatever frame it has to the camera.
It never waits on the network: before the first frame arrives it warps nothing, after a
connection loss it keeps warping the last frame.
"""

from __future__ import annotations

import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from rwarp.client.camera_path import camera_json as pose_json
from rwarp.client.receiver import ReceivedFrame, Receiver
from rwarp.client.stats import RateMeter, ReceiverStats, now_ms
from rwarp.client.warp import DEFAULT_SETTINGS, WarpPipeline, WarpResult, WarpSettings
from rwarp.common.camera import Camera
from rwarp.common.pose_prediction import PREDICT_BY_DEFAULT
from rwarp.common.protocol import MAX_PREDICT_MS, PROTOCOL_VERSION, CameraUpdate, Hello
from rwarp.common.session_params import SessionParams

DEFAULT_SERVER = "ws://127.0.0.1:8765/ws"
# Long enough for a server being started beside the client, short enough for a typo.
DEFAULT_CONNECT_TIMEOUT_S = 10.0
PREDICTION_WINDOW = 30  # display frames


@dataclass(frozen=True)
class ClientOptions:
    """What the viewer and the headless runner share: the session to ask for, the warp."""

    start: Camera
    server: str = DEFAULT_SERVER
    token: str | None = None
    session: SessionParams = field(default_factory=SessionParams.tool_defaults)
    warp: WarpSettings = DEFAULT_SETTINGS
    predict: bool = PREDICT_BY_DEFAULT  # ask the server to render for the time of display
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S  # start-up only: see Receiver

    def hello(self) -> Hello:
        return Hello(version=PROTOCOL_VERSION, token=self.token, **self.session.session_values())

    def receiver(self, notify: Callable[[str], None] | None = None) -> Receiver:
        """A receiver for this session; ``notify`` gets its start-up notices."""
        return Receiver(
            self.server, self.hello(), connect_timeout_s=self.connect_timeout_s, notify=notify
        )

    def display_loop(self, pipeline: WarpPipeline, receiver: Receiver) -> DisplayLoop:
        """The display loop of this session's size, warp and prediction."""
        session = self.session
        return DisplayLoop(
            pipeline, receiver, session.width, session.height, self.warp, self.predict
        )

    def summary(self) -> dict[str, Any]:
        return {
            "server": self.server,
            **self.session.session_values(),
            "connect_timeout_s": self.connect_timeout_s,
            "start": pose_json(self.start),
            "warp": asdict(self.warp),
            "predict": self.predict,
        }


@dataclass
class DisplayFrame:
    """What one display step showed, and how it went."""

    number: int  # display frames since the start, from 1
    seq: int  # the camera update sent for this frame
    time_ms: float  # client clock at the start of the step
    camera: Camera
    shown: ReceivedFrame | None  # the received frame warped (None before the first)
    age_ms: float | None  # now - the shown frame's camera time
    upload_ms: float  # 0 unless a new frame was uploaded
    warp_ms: float  # the warp call, readback included when asked for
    result: WarpResult | None  # only when the step read the warp back
    receiver: ReceiverStats
    display_fps: float
    warp_stats: dict[str, float] = field(default_factory=dict)

    def log_entry(self) -> dict[str, Any]:
        """A JSON-ready record (the headless log's per-frame entry)."""
        entry: dict[str, Any] = {
            "frame": self.number,
            "time_ms": round(self.time_ms, 3),
            "seq": self.seq,
            "camera": camera_json(self.camera),
            "upload_ms": round(self.upload_ms, 3),
            "warp_ms": round(self.warp_ms, 3),
            "display_fps": round(self.display_fps, 2),
            "receiver": receiver_json(self.receiver),
            "shown": None,
        }
        if self.shown is not None:
            header = self.shown.header
            entry["shown"] = {
                "seq": header.seq,
                "frame_number": header.frame_number,
                "received_number": self.shown.number,
                "age_ms": None if self.age_ms is None else round(self.age_ms, 3),
                "arrived_after_ms": round(self.shown.received_ms - header.client_time_ms, 3),
                "view": [[float(v) for v in row] for row in header.view],
                "smooth_normals": header.smooth_normals,
                "bytes": self.shown.nbytes,
                "codec": header.payload.codec,
                "quality": header.quality,
                "size": [header.payload.width, header.payload.height],
                "base_frame": header.base_frame,
                "link_mbps": None if header.link_mbps is None else round(header.link_mbps, 3),
                "decode_ms": round(self.shown.decode_ms, 3),
                "server_ms": {
                    "queue": header.queue_ms,
                    "render": header.render_ms,
                    "encode": header.encode_ms,
                },
            }
        if self.warp_stats:
            entry["warp"] = {key: round(value, 6) for key, value in self.warp_stats.items()}
        return entry


def camera_json(camera: Camera) -> dict[str, Any]:
    """The camera as a path keyframe writes it, plus its view matrix."""
    return {**pose_json(camera), "view": [[float(v) for v in row] for row in camera.view()]}


def receiver_json(stats: ReceiverStats) -> dict[str, Any]:
    def rounded(value: float | None) -> float | None:
        return None if value is None else round(value, 3)

    return {
        "state": str(stats.state),
        "rtt_ms": rounded(stats.rtt_ms),
        "min_rtt_ms": rounded(stats.min_rtt_ms),
        "mbit_per_s": round(stats.mbit_per_s, 3),
        "frames_per_s": round(stats.frames_per_s, 2),
        "decode_ms": rounded(stats.decode_ms),
        "frames_received": stats.frames_received,
        "frames_decoded": stats.frames_decoded,
        "frames_undecoded": stats.frames_undecoded,
        "bytes_received": stats.bytes_received,
        "cameras_sent": stats.cameras_sent,
        "cameras_dropped": stats.cameras_dropped,
        "connections": stats.connections,
        "error": stats.error,
    }


def camera_update(
    seq: int, camera: Camera, predict_ms: float = 0.0, lead_ms: float = 0.0
) -> CameraUpdate:
    """The camera update for ``camera``, stamped with the client clock now."""
    return CameraUpdate(
        seq=seq,
        client_time_ms=now_ms(),
        view=camera.view(),
        fov_y_deg=float(camera.fov_y_deg),
        near=float(camera.near),
        far=float(camera.far),
        predict_ms=min(max(predict_ms, 0.0), MAX_PREDICT_MS),
        lead_ms=min(max(lead_ms, 0.0), MAX_PREDICT_MS),
    )


class FrameLead:
    """How far ahead of the camera a frame was rendered for the client is when it shows it:
    the median over the last ``PREDICTION_WINDOW`` display frames (0 until one is shown) is
    the lead a prediction has to cover and the ``lead_ms`` every camera update carries."""

    def __init__(self) -> None:
        self._ages: deque[float] = deque(maxlen=PREDICTION_WINDOW)

    def add(self, age_ms: float) -> None:
        self._ages.append(age_ms)

    @property
    def ms(self) -> float:
        return statistics.median(self._ages) if self._ages else 0.0

    def update(self, seq: int, camera: Camera, predict: bool) -> CameraUpdate:
        """The camera update for ``camera``: lead sent, prediction asked for if ``predict``."""
        lead = self.ms
        return camera_update(seq, camera, lead if predict else 0.0, lead)


class DisplayLoop:
    """Camera out, newest frame in, warp: one ``step`` per display frame."""

    def __init__(
        self,
        pipeline: WarpPipeline,
        receiver: Receiver,
        width: int,
        height: int,
        settings: WarpSettings = DEFAULT_SETTINGS,
        predict: bool = PREDICT_BY_DEFAULT,
    ) -> None:
        self.pipeline = pipeline
        self.receiver = receiver
        self.width, self.height = width, height
        self.settings = settings
        self.predict = predict
        # Of the last frames shown, how much older their cameras were than the camera they
        # were warped to: the median is how far ahead the server is asked to predict.
        self.lead = FrameLead()
        self.shown: ReceivedFrame | None = None
        self._number = 0
        self._seq = 0
        self._fps = RateMeter(1e3)

    @property
    def frames(self) -> int:
        """Display frames stepped so far."""
        return self._number

    def retune(self, **changes: Any) -> None:
        """Change warp settings (method, steps, ...) from the next step on."""
        self.settings = replace(self.settings, **changes)

    def send_camera(self, camera: Camera) -> int:
        """Send ``camera`` as the next camera update; returns its sequence number."""
        self._seq += 1
        self.receiver.send_camera(self.lead.update(self._seq, camera, self.predict))
        return self._seq

    def step(self, camera: Camera, read: bool = True) -> DisplayFrame:
        """Send ``camera``, take the newest frame and warp it; ``read``: read the result back."""
        start_ms = now_ms()
        self._number += 1
        self.send_camera(camera)
        upload_ms = 0.0
        latest = self.receiver.latest()
        if latest is not None and latest is not self.shown:
            self.pipeline.upload(latest.frame, latest.arrays)
            upload_ms = self.pipeline.upload_ms
            self.shown = latest
        result: WarpResult | None = None
        warp_start = time.perf_counter()
        if self.shown is not None:
            if read:
                result = self.pipeline.warp(camera, self.width, self.height, self.settings)
            else:
                self.pipeline.warp_on_gpu(camera, self.width, self.height, self.settings)
        warp_ms = 1e3 * (time.perf_counter() - warp_start)
        end_ms = now_ms()
        self._fps.add(end_ms)
        age = None
        if self.shown is not None:
            # The newest camera the frame is exact for: its own, or a later one the server
            # answered as unchanged (a still camera).
            camera_ms = self.receiver.camera_time_ms(self.shown)
            age = end_ms - camera_ms
            # How far the camera warped to is ahead of the one the frame was rendered for
            # (both captured at a step's start): the pose lead a prediction has to cover.
            self.lead.add(start_ms - camera_ms)
        return DisplayFrame(
            number=self._number,
            seq=self._seq,
            time_ms=start_ms,
            camera=camera,
            shown=self.shown,
            age_ms=age,
            upload_ms=upload_ms,
            warp_ms=warp_ms,
            result=result,
            receiver=self.receiver.stats(),
            display_fps=self._fps.rates(end_ms)[0],
            warp_stats=result.stats() if result is not None else {},
        )
