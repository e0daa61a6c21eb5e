"""Flow control and quality choice for one session, apart from its I/O (sans-I/O: every time
is passed in, in seconds on one monotonic clock).

``StreamControl`` keeps the frames sent and not yet acknowledged (``FrameAck``), and lets a
new render start only while fewer than a *window* of frames are in flight, so frames never
queue in socket buffers or a bottleneck's queue that the server cannot see. From each
acknowledgement it estimates the link:

* the round trip ``rtt`` is the client's smallest recent PING round trip (``FrameAck.rtt_ms``);
* a frame of ``b`` bytes sent at ``s`` whose acknowledgement arrived at ``a`` after the client
  held it ``h`` was ready at the client, in server time plus the up link, at ``r = a - h``.
  Its transfer took ``r - max(s + rtt, r_prev)``: from when its first byte could have
  arrived, or from when the frame before it had finished arriving (it was queued behind
  it). The throughput sample is the bytes of the last ``TRANSFER_GROUP`` frames over the sum
  of their transfers (an acknowledgement held up behind the next frame on a shared queue
  makes one transfer long and the next one short; their sum is right); the estimate is the
  median of the last ``RATE_SAMPLES``. While frames queue behind each other the sample does
  not depend on the round trip at all, so a round trip inflated by the queue cannot feed on
  itself.

The window is the number of frames the link and the renderer keep busy over one cycle (render,
transfer, round trip, the client's hold): ``rate * cycle`` frames rounded to the nearest,
where ``rate`` is the lower of the render rate and the link's frames a second, between 1 and
``MAX_WINDOW``. Rounding up would keep the link busier but hold a frame in the bottleneck's
queue, older for it (measured on the harness's 5 Mbit/s orbit: 0.6 dB less). Before the
first acknowledgement it is 1.

With the ``auto`` codec, ``choose`` picks a step of ``AUTO_LADDER`` (codec, quality cap,
reference density) whose bytes fit ``HEADROOM`` of the estimated throughput (and
``max_mbps``): the best full-density step that fits at the target reference rate; else the
thinnest full-density step if it fits at ``FLOOR_SHARE`` of that rate (fewer references,
each as sharp: measured, a lower density costs more than a lower rate, and a lower rate more
than a thinner codec); else the best lower density at that floor; else the thinnest step.
Bytes per step are predicted from the bits per pixel of the frames sent with each codec and
density (before the first: ``PRIOR_BPP / density``) and the pixels of the reference to make
(an adaptive guard band widens it). Before the first acknowledgement it takes
the first lossy step (thinner than lossless, and not blurred by a lower density). A fixed
codec has one step. ``refine`` (the camera stood still) asks for the best step whatever the
link: one frame, exact for the view, after which the session sends nothing until the camera
moves.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass

from rwarp.common.control_messages import FrameAck
from rwarp.common.session_params import AUTO_CODEC, SessionParams

MAX_WINDOW = 8
RATE_SAMPLES = 8
TRANSFER_GROUP = 4
HOLD_SAMPLES = 8
MIN_TRANSFER_S = 5e-4  # a shorter transfer is below what the clocks resolve
HEADROOM = 0.8  # of the estimated throughput a choice may fill
UPGRADE_HEADROOM = 0.65  # a better step than the current one must fit this much
# Of the target rate, the lowest a full-density step may run at before a lower density is
# taken. bench/link_sweep.py on the 320x180 orbit at 1 Mbit/s, with the streams of
# rwarp.common.video_codes: full density at 4.7 references a second 29.22 dB, 0.75 density
# taken at 5 a second (a share of 1/6) 27.67 dB; before geometry was streamed the floor was
# 5 a second (full density at 6 a second beat half density at 18, at 4.7 lost to it).
FLOOR_SHARE = 1.0 / 12.0
HOLD_S = 2.0  # a step the link did not carry is not taken again for this long (``_held``)
MAX_HOLD_S = 30.0
PROBATION_S = 5.0  # a step left within this long after it was taken failed
RENDER_SMOOTHING = 0.3  # weight of a new render time in its running mean
BPP_SMOOTHING = 0.3


@dataclass(frozen=True)
class Choice:
    """How a reference is made: frame codec, quality and density of the reference's pixels
    per side (1: the session's reference size)."""

    codec: str
    quality: int
    density: float = 1.0


# The auto codec's steps, best first: (codec, highest quality, density).
AUTO_LADDER = (
    ("lossless", 100, 1.0),
    ("lossy", 100, 1.0),
    ("lossy", 100, 0.75),
    ("lossy", 100, 0.5),
)
# Bits per reference pixel before a codec's first frame (the thesis orbit at 384x216).
PRIOR_BPP = {"lossless": 11.0, "lossy": 2.0}


@dataclass(frozen=True)
class LinkEstimate:
    """What the session knows of its link (for frames, metrics and logs)."""

    mbps: float | None  # throughput, 10^6 bit/s; None before the first acknowledgement
    rtt_ms: float | None
    window: int
    in_flight: int


class FeedbackError(ValueError):
    """An acknowledgement that cannot be true (the session closes with 1007)."""


@dataclass(frozen=True)
class _Sent:
    sent_s: float
    nbytes: int
    codec: str


class StreamControl:
    """One session's frames in flight, link estimate and quality choice."""

    def __init__(self, params: SessionParams) -> None:
        self._in_flight: dict[int, _Sent] = {}
        self._next_frame = 0  # frame numbers below it have been sent
        self._rates: deque[float] = deque(maxlen=RATE_SAMPLES)  # bit/s
        self._transfers: deque[tuple[int, float]] = deque(maxlen=TRANSFER_GROUP)  # (bytes, s)
        self._holds: deque[float] = deque(maxlen=HOLD_SAMPLES)  # s
        self._rtt_s: float | None = None
        self._last_ready_s = -math.inf
        self._render_s: float | None = None
        self._bpp: dict[tuple[str, float], float] = {}  # by (codec, density)
        self._paced_until_s = -math.inf
        self._step = 0
        self._pixels: int | None = None  # of the reference chosen for last, at full density
        self._since_s = -math.inf  # when the current step was taken
        self._holds_s: dict[int, float] = {}  # by step: how long it is held after a failure
        self._held_until_s: dict[int, float] = {}
        self.params = params

    def retune(self, params: SessionParams) -> None:
        """The session's parameters changed (codec, quality, target rate, bounds)."""
        self.params = params
        self._step = min(self._step, len(self.ladder()) - 1)

    def ladder(self) -> list[Choice]:
        """The steps the session may use, best first: one for a fixed codec; with ``auto``
        those of ``AUTO_LADDER`` within the session's quality and density."""
        params = self.params
        if params.codec != AUTO_CODEC:
            quality = 100 if params.codec == "lossless" else params.quality
            return [Choice(params.codec, quality, params.density)]
        steps = [
            Choice(
                codec,
                100 if codec == "lossless" else min(cap, params.quality),
                min(density, params.density),
            )
            for codec, cap, density in AUTO_LADDER
        ]
        return list(dict.fromkeys(steps))  # a density bound can make steps the same

    # --- flow control ----------------------------------------------------------------

    @property
    def paced_until_s(self) -> float:
        """When ``max_mbps`` lets the next render start (``-inf``: at once)."""
        return self._paced_until_s

    @property
    def in_flight(self) -> int:
        return len(self._in_flight)

    def may_render(self, now_s: float) -> bool:
        """Whether a new render may start: the frame it makes still fits the window (and
        ``max_mbps``' pacing has passed)."""
        return self.in_flight + 1 <= self.window() and now_s >= self._paced_until_s

    def rendered(self, render_s: float) -> None:
        """A render (and its encoding) took ``render_s``."""
        if self._render_s is None:
            self._render_s = render_s
        else:
            self._render_s += RENDER_SMOOTHING * (render_s - self._render_s)

    def sent(
        self,
        frame_number: int,
        nbytes: int,
        pixels: int,
        codec: str,
        now_s: float,
        density: float = 1.0,
    ) -> None:
        """Frame ``frame_number`` (the next one) goes to the socket now."""
        self._in_flight[frame_number] = _Sent(now_s, nbytes, codec)
        self._next_frame = max(self._next_frame, frame_number + 1)
        bpp = 8.0 * nbytes / max(pixels, 1)
        key = (codec, density)
        if key in self._bpp:
            self._bpp[key] += BPP_SMOOTHING * (bpp - self._bpp[key])
        else:
            self._bpp[key] = bpp
        cap = self.params.max_mbps
        if cap > 0.0:
            self._paced_until_s = now_s + 8.0 * nbytes / (cap * 1e6)

    def acked(self, ack: FrameAck, now_s: float) -> None:
        """Take ``ack`` (arrived now); ``FeedbackError`` if it cannot be true."""
        sent = self._in_flight.get(ack.frame_number)
        if sent is None:
            if ack.frame_number >= self._next_frame:
                newest = "none yet" if self._next_frame == 0 else f"{self._next_frame - 1}"
                raise FeedbackError(
                    f"FrameAck.frame_number {ack.frame_number} was never sent "
                    f"(the newest frame sent: {newest})"
                )
            raise FeedbackError(f"FrameAck.frame_number {ack.frame_number} is acknowledged twice")
        elapsed_s = now_s - sent.sent_s
        hold_s = 1e-3 * ack.hold_ms
        if hold_s > elapsed_s + 1e-3:
            raise FeedbackError(
                f"FrameAck.hold_ms {ack.hold_ms:g} is longer than the frame has been sent "
                f"({1e3 * elapsed_s:.1f} ms)"
            )
        del self._in_flight[ack.frame_number]
        if ack.rtt_ms is not None:
            self._rtt_s = 1e-3 * ack.rtt_ms
        self._holds.append(hold_s)
        ready_s = now_s - hold_s
        start_s = max(sent.sent_s + (self._rtt_s or 0.0), self._last_ready_s)
        self._transfers.append((sent.nbytes, max(ready_s - start_s, 0.0)))
        group_bytes = sum(nbytes for nbytes, _ in self._transfers)
        group_s = max(sum(seconds for _, seconds in self._transfers), MIN_TRANSFER_S)
        self._rates.append(8.0 * group_bytes / group_s)
        self._last_ready_s = ready_s

    def throughput_bps(self) -> float | None:
        """The link's estimated throughput, bit/s (None before an acknowledgement)."""
        return statistics.median(self._rates) if self._rates else None

    def window(self) -> int:
        rate = self.throughput_bps()
        if rate is None:
            return 1
        frame_bits = 8.0 * self._bytes(self.ladder()[self._step])
        render_s = self._render_s or 0.0
        transfer_s = frame_bits / rate
        cycle_s = render_s + transfer_s + (self._rtt_s or 0.0) + self._hold_s()
        frames_per_s = 1.0 / max(render_s, transfer_s, 1e-3)
        return max(1, min(MAX_WINDOW, math.floor(frames_per_s * cycle_s + 0.5)))

    def _hold_s(self) -> float:
        return statistics.median(self._holds) if self._holds else 0.0

    # --- quality -----------------------------------------------------------------------

    def choose(
        self, refine: bool = False, pixels: int | None = None, now_s: float | None = None
    ) -> Choice:
        """The step the next reference is made with (``refine``: the best, for a still view;
        ``pixels``: the reference's at full density, when an adaptive guard band makes it
        other than the session's reference size; ``now_s``: the time, for the hold on a
        step the link did not carry)."""
        self._pixels = pixels
        ladder = self.ladder()
        if refine or len(ladder) == 1:
            return ladder[0]
        rate = self.throughput_bps()
        if rate is None:  # nothing measured yet: a thinner step, but not a blurred one
            self._step = next(
                (i for i, step in enumerate(ladder) if step.codec != "lossless"), len(ladder) - 1
            )
            return ladder[self._step]
        if self.params.max_mbps > 0.0:
            rate = min(rate, 1e6 * self.params.max_mbps)
        render_s = self._render_s or 0.0
        frames_per_s = min(self.params.target_fps, 1.0 / max(render_s, 1e-3))
        step = self._pick(ladder, rate, frames_per_s, HEADROOM)
        if step < self._step:  # better, but only by a clear margin (no flapping)
            step = min(
                self._step, max(step, self._pick(ladder, rate, frames_per_s, UPGRADE_HEADROOM))
            )
        if now_s is not None:
            step = self._held(step, now_s)
        self._step = step
        return ladder[step]

    def _held(self, step: int, now_s: float) -> int:
        """``step``, or where it is better than the current one but held (the link did not
        carry it lately), the best better step that is not; and the holds kept up to date.
        A throughput measured on frames small enough to pass in a bottleneck's burst (a
        token bucket's, a radio's buffer) says little about a frame several times their
        size: stepping up is a probe, and one the link refused waits ``HOLD_S``, doubling
        while it keeps failing within ``PROBATION_S`` (measured on a 5 Mbit/s tbf link:
        8 kB lossy frames estimated it at 12-40 Mbit/s and drew 70 kB lossless ones)."""
        current = self._step
        if self._since_s == -math.inf:  # the first timed choice: no step was taken before
            self._since_s = now_s
        elif step > current:  # stepped down: the link did not carry the current step
            soon = now_s - self._since_s < PROBATION_S
            hold = min(2.0 * self._holds_s.get(current, HOLD_S / 2.0), MAX_HOLD_S)
            self._holds_s[current] = hold if soon else HOLD_S
            self._held_until_s[current] = now_s + self._holds_s[current]
        while step < current and now_s < self._held_until_s.get(step, -math.inf):
            step += 1
        if step != current:
            self._since_s = now_s
        return step

    def _pick(self, ladder: list[Choice], rate: float, frames_per_s: float, headroom: float) -> int:
        """The index of the step ``choose`` takes (module docstring) at ``headroom``."""
        full = ladder[0].density

        def fitting(fps: float, dense: bool) -> int | None:
            budget_bits = headroom * rate / fps
            return next(
                (
                    i
                    for i, choice in enumerate(ladder)
                    if (choice.density == full) == dense
                    and 8.0 * self._bytes(choice) <= budget_bits
                ),
                None,
            )

        floor = frames_per_s * FLOOR_SHARE
        best = fitting(frames_per_s, True)
        if best is not None:
            return best
        thinnest = max(i for i, choice in enumerate(ladder) if choice.density == full)
        if 8.0 * self._bytes(ladder[thinnest]) <= headroom * rate / floor:
            return thinnest
        lower = fitting(floor, False)
        return len(ladder) - 1 if lower is None else lower

    def _bytes(self, choice: Choice) -> float:
        width, height = self.params.reference_size
        pixels = (self._pixels or width * height) * choice.density**2
        bpp = self._bpp.get(
            (choice.codec, choice.density), PRIOR_BPP[choice.codec] / choice.density
        )
        return bpp * pixels / 8.0

    def estimate(self) -> LinkEstimate:
        rate = self.throughput_bps()
        return LinkEstimate(
            None if rate is None else rate / 1e6,
            None if self._rtt_s is None else 1e3 * self._rtt_s,
            self.window(),
            self.in_flight,
        )
