"""A session's decisions, apart from its I/O: what each client message means, which settings
the server can run, and with which close code a session ends.

``SessionState`` never touches a socket, a clock or the render process: ``rwarp.server.session``
feeds it bytes and results and carries out what it answers (send this, render that, close
with this code), as ``websockets`` keeps its protocol apart from its I/O. So every decision
is testable without a connection (``tests/server/test_session_state.py``).
"""

from __future__ import annotations

import hmac
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import Camera, Margin, guard_band, guard_band_size
from rwarp.common.control_messages import ErrorMessage, FrameAck, Ping, Pong, Unchanged
from rwarp.common.pose_prediction import PoseSample, predict_view
from rwarp.common.protocol import (
    MAX_SCENES,
    PROTOCOL_VERSION,
    CameraUpdate,
    Hello,
    Message,
    Welcome,
    parse_client_message,
)
from rwarp.common.protocol_checks import CloseCode, MessageType, ProtocolError
from rwarp.common.session_params import SessionParams, SessionSettings
from rwarp.server.adaptive_guard import adaptive_band
from rwarp.server.render_jobs import FrameRequest, RenderedFrame
from rwarp.server.scene_catalog import BrokenSceneError, UnknownSceneError
from rwarp.server.session_errors import ClientGoneError, SessionEndError, SettingsError
from rwarp.server.stream_control import Choice, FeedbackError, StreamControl

MAX_CLOSE_REASON_BYTES = 123  # RFC 6455: a close frame's payload is at most 125 bytes
PREDICTION_SAMPLES = 24  # the cameras a prediction goes by (common.pose_prediction)


@dataclass(frozen=True)
class SessionLimits:
    """What the server allows a session (from ``ServerSettings``)."""

    token: bytes | None
    max_pixels: int
    max_pings_per_s: float
    scene_timeout_s: float


ViewKey = tuple[object, ...]  # what a reference shows: the pose rendered and the parameters


@dataclass(frozen=True)
class Wanted:
    """A camera to render, its quality not chosen yet (latest wins until a render starts)."""

    update: CameraUpdate
    view: NDArray[np.float64]  # the pose to render (predicted or the update's own)
    band: tuple[Margin, float]
    received_at: float
    key: ViewKey


@dataclass(frozen=True)
class Shown:
    """The newest frame sent: what it shows and whether it was the best the session allows."""

    wanted: Wanted
    frame_number: int
    best: bool


class SessionState:
    """One session's state: its parameters, once running, the last camera it rendered, the
    camera waiting for a render and its flow control (``stream``)."""

    def __init__(self, session_id: str, limits: SessionLimits) -> None:
        self.id = session_id
        self.limits = limits
        self.params: SessionParams | None = None  # None until the HELLO's are running
        self.last_camera: CameraUpdate | None = None
        self.stream: StreamControl | None = None
        self.wanted: Wanted | None = None
        self.rendering: tuple[Wanted, Choice, bool] | None = None  # submitted, not sent yet
        self.shown: Shown | None = None
        # A frame the client could not decode breaks its colour streams (a temporal frame
        # needs the one before): the next render starts them again with an intra frame. The
        # frames sent after it but before the intra frame fail too, and need no second one.
        self.last_choice: Choice | None = None  # of the newest frame sent
        self.key_wanted = False
        self._intra_from = -1  # the newest frame sent as an intra frame on request
        self._poses: deque[PoseSample] = deque(maxlen=PREDICTION_SAMPLES)
        # The pose each of those cameras' reference is rendered at (predicted or its own), for
        # the adaptive guard band's measure of the prediction's misses.
        self._predicted: deque[PoseSample] = deque(maxlen=PREDICTION_SAMPLES)

    def parse(self, data: bytes) -> Message:
        """The client's message, or the ``ErrorMessage`` answering a bad ``SessionSettings``
        value (the session goes on); ``SessionEndError`` for anything else that fails."""
        try:
            return parse_client_message(data)
        except ProtocolError as error:
            settings = error.message_type == MessageType.SETTINGS
            if settings and error.close_code == CloseCode.INVALID_DATA:
                return ErrorMessage(int(CloseCode.INVALID_DATA), str(error))
            raise SessionEndError(error.close_code, str(error)) from None

    def hello(self, data: bytes) -> Hello:
        """The first message, its token checked; ``SessionEndError`` if it is not a good HELLO."""
        message = self.parse(data)
        if not isinstance(message, Hello):
            name = "an invalid SESSION_SETTINGS" if isinstance(message, ErrorMessage) else None
            raise SessionEndError(
                CloseCode.PROTOCOL_ERROR,
                f"the first message must be HELLO, got {name or message.TYPE.name}",
            )
        expected = self.limits.token
        if expected is not None:
            given = (message.token or "").encode()
            if not hmac.compare_digest(given, expected):
                reason = "missing token" if message.token is None else "wrong token"
                raise SessionEndError(CloseCode.POLICY_VIOLATION, reason)
        return message

    def check(self, params: SessionParams) -> SessionParams:
        """``params`` if this server may render them, else ``SettingsError`` (the scene is
        checked apart, by the render process: ``scene_refusal``)."""
        width, height = params.reference_size
        limit = self.limits.max_pixels
        if width * height > limit:
            raise SettingsError(
                CloseCode.INVALID_DATA,
                f"resolution {params.width}x{params.height} with guard band {params.guard_band:g}"
                f" renders {width}x{height} pixels, more than this server's limit of {limit}",
            )
        if self.last_camera is not None:
            try:
                frame_request(self.last_camera, params, 0.0)
            except ValueError as error:
                raise SettingsError(CloseCode.INVALID_DATA, str(error)) from None
        return params

    def settings(self, message: SessionSettings) -> SessionParams:
        """The parameters ``message`` asks for, checked (not yet running: see ``start``)."""
        assert self.params is not None
        return self.check(message.applied_to(self.params))

    def start(self, params: SessionParams, scenes: Iterable[str]) -> Welcome:
        """Run the HELLO's ``params`` (checked, scene prepared); the ``Welcome`` to send."""
        self.params = params
        self.stream = StreamControl(params)
        width, height = params.reference_size
        return Welcome(
            version=PROTOCOL_VERSION,
            session_id=self.id,
            reference_width=width,
            reference_height=height,
            scenes=tuple(scenes)[:MAX_SCENES],
            **params.session_values(),
        )

    def apply(self, params: SessionParams, received_at: float) -> None:
        """Run changed ``params``; the last camera is wanted again with them, if there was one."""
        self.params = params
        assert self.stream is not None
        self.stream.retune(params)
        if self.last_camera is not None:
            answer = self.camera(self.last_camera, received_at)
            assert answer is None  # checked by ``check``; new parameters: a new view

    def camera(self, update: CameraUpdate, received_at: float) -> ErrorMessage | None:
        """Make ``update`` the camera to render next (None), or the error that answers it."""
        assert self.params is not None
        added = not self._poses or update.client_time_ms > self._poses[-1].time_ms
        if added:
            self._poses.append(PoseSample(update.client_time_ms, update.view))
        view = update.view
        newest = self._poses[-1].time_ms == update.client_time_ms
        if update.predict_ms > 0.0 and newest:
            view = predict_view(self._poses, update.predict_ms)
        if added:
            self._predicted.append(PoseSample(update.client_time_ms, view))
        params = self.params
        band: tuple[Margin, float] = params.guard_band, 1.0
        if params.guard_budget > 0.0 and newest:
            margin = adaptive_band(
                self._poses,
                update.lead_ms,
                update.fov_y_deg,
                params.width,
                params.height,
                params.guard_band,
                # An adaptive band stays within this server's limit (a budget is a most).
                min(params.guard_budget, self.limits.max_pixels / np.prod(params.reference_size)),
                PREDICTION_SAMPLES,
                self._predicted if update.predict_ms > 0.0 else (),
            )
            band = margin, 1.0
        try:
            frame_request(update, params, received_at, view, band)
        except ValueError as error:
            return ErrorMessage(int(CloseCode.INVALID_DATA), f"CameraUpdate: {error}")
        self.last_camera = update
        self.wanted = Wanted(update, view, band, received_at, view_key(update, view, params))
        return None

    def next_request(self, now_s: float) -> FrameRequest | Unchanged | None:
        """What the waiting camera comes to now (one render at a time): ``Unchanged`` when the
        newest frame sent shows its view as well as the session allows; else its render, the
        quality chosen (refined for a view that stood still), if the window has room."""
        stream = self.stream
        wanted = self.wanted
        if wanted is None or self.rendering is not None or stream is None:
            return None
        shown = self.shown
        still = shown is not None and shown.wanted.key == wanted.key
        if still and shown is not None and shown.best:
            self.wanted = None
            update = wanted.update
            return Unchanged(shown.frame_number, update.seq, update.client_time_ms)
        if not stream.may_render(now_s):
            return None
        assert self.params is not None
        margin, density = wanted.band
        width, height = guard_band_size(self.params.width, self.params.height, margin)
        choice = stream.choose(refine=still, pixels=width * height, now_s=now_s)
        params = replace(self.params, codec=choice.codec, quality=choice.quality)
        request = frame_request(
            wanted.update,
            params,
            wanted.received_at,
            wanted.view,
            (margin, density * choice.density),
            stream.estimate().mbps,
        )
        request = replace(request, key=self.key_wanted)
        self.wanted, self.rendering = None, (wanted, choice, self.key_wanted)
        self.key_wanted = False
        return request

    def sending(self, frame: RenderedFrame, now_s: float) -> None:
        """The frame of the render in progress goes to the socket now."""
        assert self.rendering is not None and self.stream is not None
        wanted, choice, key = self.rendering
        self.rendering = None
        self.last_choice = choice
        if key:
            self._intra_from = frame.frame_number
        self.stream.rendered(1e-3 * (frame.render_ms + frame.encode_ms))
        self.stream.sent(
            frame.frame_number, len(frame.data), frame.pixels, choice.codec, now_s, choice.density
        )
        best = choice == self.stream.ladder()[0]
        self.shown = Shown(wanted, frame.frame_number, best)

    def acked(self, ack: FrameAck, now_s: float) -> None:
        """Take a frame's acknowledgement; ``SessionEndError`` (1007) if it cannot be true."""
        assert self.stream is not None
        try:
            self.stream.acked(ack, now_s)
        except FeedbackError as error:
            raise SessionEndError(CloseCode.INVALID_DATA, str(error)) from None
        key_coming = self.key_wanted or (self.rendering is not None and self.rendering[2])
        if not ack.decoded and ack.frame_number >= self._intra_from and not key_coming:
            self.key_wanted = True
        shown = self.shown
        if not ack.decoded and shown is not None and shown.frame_number == ack.frame_number:
            # The client does not have the newest view (a damaged frame): it is not shown,
            # and unless a newer camera waits it is rendered again.
            self.shown = None
            if self.wanted is None and self.rendering is None:
                self.wanted = shown.wanted

    def ping(self, message: Ping, wait_s: float, server_time_ms: float) -> Pong:
        """The answer to ``message``; ``wait_s`` > 0 (from the PING budget) ends the session."""
        if wait_s > 0.0:
            raise SessionEndError(
                CloseCode.POLICY_VIOLATION,
                f"more than {self.limits.max_pings_per_s:g} PINGs a second",
            )
        return Pong(message.client_time_ms, server_time_ms)

    def other(self, message: Message) -> None:
        """A running session got ``message``, which is neither a camera, a PING nor settings."""
        raise SessionEndError(
            CloseCode.PROTOCOL_ERROR, f"{message.TYPE.name} is only valid as the first message"
        )

    def scene_refusal(self, name: str, error: Exception) -> SettingsError:
        """How a failure to prepare scene ``name`` is answered; re-raises what is no refusal."""
        if isinstance(error, UnknownSceneError):
            return SettingsError(
                CloseCode.INVALID_DATA, f"unknown scene {name!r} (GET /scenes lists them)"
            )
        if isinstance(error, BrokenSceneError):
            return SettingsError(CloseCode.INVALID_DATA, str(error))
        if isinstance(error, TimeoutError):
            timeout = self.limits.scene_timeout_s
            return SettingsError(
                CloseCode.INTERNAL_ERROR, f"scene {name!r} was not ready within {timeout:g} s"
            )
        if isinstance(error, RuntimeError):  # the render process failed it
            return SettingsError(
                CloseCode.INTERNAL_ERROR, f"scene {name!r} could not be prepared: {error}"
            )
        raise error


def end_of(errors: Iterable[BaseException]) -> tuple[SessionEndError | None, BaseException | None]:
    """How a session whose tasks raised ``errors`` ends: the close to send (None: the client
    left, nothing to send) and the unexpected error to log, if any (it closes with 1011)."""
    errors = list(errors)
    for error in errors:
        if isinstance(error, SessionEndError):
            return error, None
    unexpected = [error for error in errors if not isinstance(error, ClientGoneError)]
    if not unexpected:
        return None, None
    return SessionEndError(CloseCode.INTERNAL_ERROR, "internal server error"), unexpected[0]


def view_key(update: CameraUpdate, view: NDArray[np.float64], params: SessionParams) -> ViewKey:
    """What a reference for ``update`` rendered at ``view`` shows: equal keys, equal frames."""
    return (view.tobytes(), update.fov_y_deg, update.near, update.far, params)


def frame_request(
    update: CameraUpdate,
    params: SessionParams,
    received_at: float,
    view: NDArray[np.float64] | None = None,
    band: tuple[Margin, float] | None = None,
    link_mbps: float | None = None,
) -> FrameRequest:
    """The render request for ``update`` (at ``view`` when given: its predicted pose; with
    ``band``'s (margin, density) when given: an adaptive guard band); ``ValueError`` when the
    guard band cannot widen it."""
    pose = update.view if view is None else view
    margin, density = (params.guard_band, 1.0) if band is None else band
    camera, width, height = guard_band(
        Camera.from_view(pose, update.fov_y_deg, update.near, update.far),
        params.width,
        params.height,
        margin,
        density,
    )
    return FrameRequest(
        scene=params.scene,
        camera=camera,
        width=width,
        height=height,
        smooth_normals=params.smooth_normals,
        codec=params.codec,
        quality=params.quality,
        seq=update.seq,
        client_time_ms=update.client_time_ms,
        received_at=received_at,
        link_mbps=link_mbps,
    )


def close_reason(text: str) -> str:
    """``text`` cut to what fits a close frame, at a character boundary."""
    return text.encode()[:MAX_CLOSE_REASON_BYTES].decode(errors="ignore")
