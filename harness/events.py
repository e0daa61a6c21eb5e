"""The harness's event simulation: which cameras reach the server, which references it renders
with which quality, and when each arrives at the client, on a simulated clock
(``docs/harness.md``).

The server side runs the product's own flow control and quality choice
(``rwarp.server.stream_control.StreamControl``) on simulated feedback, so a run behaves as
``rwarp serve`` does on that link:

* display frame ``k`` is at ``t_k = k / display_hz``; the client sends its camera
  (``CAMERA_BYTES``) up the link, and a PING every ``PING_INTERVAL_S``, whose PONG comes back
  down behind the frames (the round trip the client reports is the smallest of its last
  ``RTT_SAMPLES``);
* the server renders one reference at a time, at the newest camera that has reached it, once
  its window has room for the frame; it takes ``server_s`` (render + encode) and goes down the
  link (``netsim.delivery_time``), where it may be damaged (``--loss``): it still holds the
  link and is acknowledged, but as not decoded, and is never shown;
* the client acknowledges each frame on arrival (``ACK_BYTES`` up the link, a hold of 0: the
  simulated client decodes in no time);
* a camera that shows the same view as the last reference rendered gets no new reference
  when that one was the best the session allows, and one refined reference otherwise.

Reference 0 is the start-up frame: rendered at the camera of frame 0 and there at ``t = 0``,
as the headless client waits for its first frame before the loop. Its acknowledgement reaches
the server at ``t = 0`` too (it was sent as long before as its transfer and the
acknowledgement's took, on an idle link, with the round trip of one PING), so the session
starts with the link estimate the product's has when its display loop starts.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from rwarp.common.control_messages import FrameAck
from rwarp.common.session_params import SessionParams
from rwarp.harness.netsim import Link, NetworkProfile, frame_lost
from rwarp.server.stream_control import Choice, StreamControl

CAMERA_BYTES = 160  # a serialized CameraUpdate: header and a 4x4 view matrix
ACK_BYTES = 50  # a serialized FrameAck
PING_BYTES = PONG_BYTES = 40
PING_INTERVAL_S = 0.5  # as client.receiver's
RTT_SAMPLES = 16


@dataclass(frozen=True)
class Reference:
    """One reference the server rendered in the simulation."""

    index: int  # in render order, from 0 (the start-up frame)
    camera_frame: int  # the display frame whose camera it was rendered at (reference_seq)
    start_s: float  # render start on the simulated clock
    sent_s: float
    arrival_s: float | None  # None: lost on the way
    nbytes: int
    choice: Choice | None = None  # None: the start-up frame
    link_mbps: float | None = None  # the server's estimate when it chose


# Render the reference for display frame k's camera with a choice (codec, quality, density):
# returns (server seconds, bytes sent, pixels rendered).
RenderFn = Callable[[int, Choice], tuple[float, int, int]]
SameView = Callable[[int, int], bool]  # whether two display frames show the same view


class _Simulation:
    def __init__(
        self,
        profile: NetworkProfile,
        frames: int,
        display_hz: float,
        render: RenderFn,
        params: SessionParams,
        same_view: SameView | None,
    ) -> None:
        self.profile, self.frames, self.hz, self.render = profile, frames, display_hz, render
        self.end_s = (frames - 1) / display_hz
        self.same_view = same_view or (lambda a, b: a == b)
        self.control = StreamControl(params)
        self.up, self.down = Link(profile, "up"), Link(profile, "down")
        self.loss = profile.rng("loss")
        self.events: list[tuple[float, int, str, Any]] = []
        self.order = itertools.count()
        self.rtts: deque[float] = deque(maxlen=RTT_SAMPLES)
        self.newest = 0  # the newest camera at the server
        self.last = 0  # the camera of the newest reference (or the newest still camera)
        self.best = False  # whether that reference was the best step
        self.rendering = False
        self.pace_pending = False
        self.count = 1

    def push(self, time_s: float, kind: str, data: Any = None) -> None:
        heapq.heappush(self.events, (time_s, next(self.order), kind, data))

    def run(self, first: Reference) -> Iterator[Reference]:
        yield first
        for k in range(1, self.frames):
            self.push(k / self.hz, "camera", k)
        self.push(0.0, "ping")
        while self.events:
            time_s, _, kind, data = heapq.heappop(self.events)
            reference = getattr(self, "_" + kind)(time_s, data)
            if reference is not None:
                yield reference

    def _camera(self, time_s: float, frame: int) -> None:
        self.push(self.up.send(time_s, CAMERA_BYTES), "camera_arrival", frame)

    def _camera_arrival(self, time_s: float, frame: int) -> None:
        self.newest = max(self.newest, frame)
        self._start(time_s)

    def _ping(self, time_s: float, _: None) -> None:
        self.push(self.up.send(time_s, PING_BYTES), "ping_arrival", time_s)
        if time_s + PING_INTERVAL_S <= self.end_s:
            self.push(time_s + PING_INTERVAL_S, "ping")

    def _ping_arrival(self, time_s: float, sent_s: float) -> None:
        self.push(self.down.send(time_s, PONG_BYTES), "pong", sent_s)

    def _pong(self, time_s: float, sent_s: float) -> None:
        self.rtts.append(time_s - sent_s)

    def _pace(self, time_s: float, _: None) -> None:
        self.pace_pending = False
        self._start(time_s)

    def _start(self, time_s: float) -> None:
        """Start a render if a new view waits and the window has room."""
        if self.rendering or time_s > self.end_s or self.newest == self.last:
            return
        refine = self.same_view(self.newest, self.last)
        if refine and self.best:
            self.last = self.newest  # answered Unchanged: nothing to render
            return
        control = self.control
        if not control.may_render(time_s):
            if control.paced_until_s > time_s and not self.pace_pending:
                self.pace_pending = True
                self.push(control.paced_until_s, "pace")
            return
        frame = self.newest
        choice = control.choose(refine, now_s=time_s)
        estimate = control.estimate().mbps
        server_s, nbytes, pixels = self.render(frame, choice)
        self.rendering, self.last = True, frame
        self.best = choice == control.ladder()[0]
        self.push(time_s + server_s, "render_done", (frame, time_s, choice, estimate, nbytes))
        control.rendered(server_s)
        self._pixels = pixels

    def _render_done(self, time_s: float, data: tuple[Any, ...]) -> Reference:
        frame, start_s, choice, estimate, nbytes = data
        index, self.count = self.count, self.count + 1
        self.control.sent(index, nbytes, self._pixels, choice.codec, time_s, choice.density)
        arrival = self.down.send(time_s, nbytes)
        lost = frame_lost(self.profile, self.loss)
        self.push(arrival, "frame_arrival", (index, lost))
        self.rendering = False
        self._start(time_s)
        shown = None if lost else arrival
        return Reference(index, frame, start_s, time_s, shown, nbytes, choice, estimate)

    def _frame_arrival(self, time_s: float, data: tuple[int, bool]) -> None:
        index, lost = data
        rtt = 1e3 * min(self.rtts) if self.rtts else None
        self.push(self.up.send(time_s, ACK_BYTES), "ack", (index, not lost, rtt))

    def _ack(self, time_s: float, data: tuple[int, bool, float | None]) -> None:
        index, decoded, rtt = data
        self.control.acked(FrameAck(index, decoded, 0.0, rtt), time_s)
        self._start(time_s)


def simulate(
    profile: NetworkProfile,
    frames: int,
    display_hz: float,
    render: RenderFn,
    params: SessionParams,
    same_view: SameView | None = None,
) -> Iterator[Reference]:
    """Run the server and the links until the last display frame, yielding each reference in
    render order (the start-up one first) right after ``render`` made it. ``params`` is the
    session the client asked for (codec, quality, target rate, bounds); ``same_view(a, b)``
    tells whether display frames ``a`` and ``b`` show the same view (default: only a frame
    and itself)."""
    simulation = _Simulation(profile, frames, display_hz, render, params, same_view)
    control = simulation.control
    first_choice = control.choose()  # start_choice's, on this control
    server_s, nbytes, pixels = render(0, first_choice)
    # the start-up exchange on idle links of its own (the run's links start idle at 0)
    down, up = Link(profile, "down", -math.inf), Link(profile, "up", -math.inf)
    took_s = up.send(down.send(0.0, nbytes), ACK_BYTES)
    ping_up, pong_down = Link(profile, "up", -math.inf), Link(profile, "down", -math.inf)
    rtt_s = pong_down.send(ping_up.send(0.0, PING_BYTES), PONG_BYTES)
    simulation.rtts.append(rtt_s)
    control.rendered(server_s)
    control.sent(0, nbytes, pixels, first_choice.codec, -took_s, first_choice.density)
    control.acked(FrameAck(0, True, 0.0, 1e3 * rtt_s), 0.0)
    first = Reference(0, 0, -took_s - server_s, -took_s, 0.0, nbytes, first_choice)
    yield from simulation.run(first)


def start_choice(params: SessionParams) -> Choice:
    """How a session of ``params`` makes its first reference (nothing measured yet). The
    harness's warm-up render uses it too, so that the first reference is what a session's
    first frame is: the same frame (the server answers the same view with ``Unchanged``),
    not one coded against a warm-up made otherwise (lossy streams would make it tiny and
    the flow control's first estimates with it)."""
    return StreamControl(params).choose()


def camera_arrivals(profile: NetworkProfile, frames: int, display_hz: float) -> list[float]:
    """When each display frame's camera update reaches the server, were cameras the only
    messages on the up link (acknowledgements and PINGs are small beside them)."""
    link = Link(profile, "up", -math.inf)
    return [link.send(k / display_hz, CAMERA_BYTES) for k in range(frames)]


def shown_reference(references: list[Reference], time_s: float) -> Reference:
    """The newest reference that has arrived by ``time_s`` (reference 0 is there at 0)."""
    best = references[0]
    for reference in references:
        arrived = reference.arrival_s is not None and reference.arrival_s <= time_s
        if arrived and reference.camera_frame >= best.camera_frame:
            best = reference
    return best
