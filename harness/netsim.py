"""Simulated network between the rwarp client and server (``docs/network-simulation.md``).

``NetworkProfile`` is one run's network: one-way latency, jitter, a bandwidth cap per
direction, loss of server -> client frames, an optional latency spike and a seed.
``delivery_time`` is the model, a pure function used both by the deterministic harness
(simulated clock) and by ``rwarp.harness.proxy.DelayProxy`` (wall clock), a websocket relay
in front of a real ``rwarp serve``: each direction is one FIFO link whose state is the time it
is free again.
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass
from typing import Any, Literal

Direction = Literal["up", "down"]  # up: client -> server, down: server -> client
JITTER_TRUNCATION = 3.0  # jitter is a normal truncated at +-3 standard deviations


def _number(name: str, value: object, low: float, *, low_open: bool = False) -> float:
    """``value`` as a float, finite and at least ``low`` (above it when ``low_open``)."""
    number = math.nan
    if isinstance(value, int | float) and not isinstance(value, bool):
        number = float(value)
    if not math.isfinite(number) or number < low or (low_open and number == low):
        bound = f"> {low:g}" if low_open else f">= {low:g}"
        raise ValueError(f"NetworkProfile.{name} must be a finite number {bound}, got {value!r}")
    return number


@dataclass(frozen=True)
class NetworkProfile:
    """One run's simulated network; invalid values raise a one-line ``ValueError``.

    ``spike`` is ``(start_s, duration_s, latency_ms)``: messages *sent* in
    ``[start_s, start_s + duration_s)`` have one-way latency ``latency_ms`` instead of
    ``latency_ms`` of the profile (times on the caller's clock: the simulation's, or seconds
    since the connection opened for ``DelayProxy``).
    """

    latency_ms: float = 50.0  # one-way
    jitter_ms: float = 0.0  # standard deviation, truncated at +-3 sigma; never reorders
    bandwidth_mbps: float | None = None  # cap per direction; None: unlimited
    loss: float = 0.0  # probability that a server -> client FRAME is lost (arrives undecodable)
    seed: int = 0
    spike: tuple[float, float, float] | None = None  # (start_s, duration_s, latency_ms)

    def __post_init__(self) -> None:
        set_field = object.__setattr__
        set_field(self, "latency_ms", _number("latency_ms", self.latency_ms, 0.0))
        set_field(self, "jitter_ms", _number("jitter_ms", self.jitter_ms, 0.0))
        if self.bandwidth_mbps is not None:
            bandwidth = _number("bandwidth_mbps", self.bandwidth_mbps, 0.0, low_open=True)
            set_field(self, "bandwidth_mbps", bandwidth)
        loss = _number("loss", self.loss, 0.0)
        if loss >= 1.0:
            raise ValueError(f"NetworkProfile.loss must be in [0, 1), got {self.loss!r}")
        set_field(self, "loss", loss)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"NetworkProfile.seed must be an integer, got {self.seed!r}")
        if self.spike is not None:
            set_field(self, "spike", self._checked_spike(self.spike))

    @staticmethod
    def _checked_spike(spike: object) -> tuple[float, float, float]:
        if not isinstance(spike, tuple | list) or len(spike) != 3:
            raise ValueError(
                f"NetworkProfile.spike must be (start_s, duration_s, latency_ms), got {spike!r}"
            )
        start = _number("spike start_s", spike[0], 0.0)
        duration = _number("spike duration_s", spike[1], 0.0, low_open=True)
        latency = _number("spike latency_ms", spike[2], 0.0)
        return (start, duration, latency)

    def latency_at(self, send_time_s: float) -> float:
        """One-way latency in ms, before jitter, of a message sent at ``send_time_s``."""
        if self.spike is not None:
            start, duration, latency = self.spike
            if start <= send_time_s < start + duration:
                return latency
        return self.latency_ms

    def min_delay_ms(self) -> float:
        """The smallest one-way delay (without transmission) any message can have."""
        lowest = self.latency_ms if self.spike is None else min(self.latency_ms, self.spike[2])
        return max(0.0, lowest - JITTER_TRUNCATION * self.jitter_ms)

    def transmission_s(self, size_bytes: int) -> float:
        """Time the link is busy sending ``size_bytes`` (0 without a bandwidth cap)."""
        if self.bandwidth_mbps is None:
            return 0.0
        return size_bytes * 8.0 / (self.bandwidth_mbps * 1e6)

    def rng(self, direction: Direction | Literal["loss"]) -> random.Random:
        """The random stream of one direction's jitter (or of the loss decisions)."""
        return random.Random(f"rwarp-netsim:{self.seed}:{direction}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready settings (for ``summary.json``)."""
        values = asdict(self)
        values["spike"] = list(self.spike) if self.spike is not None else None
        return values


def jitter_sample_ms(profile: NetworkProfile, rng: random.Random) -> float:
    """A normal deviate of std-dev ``jitter_ms`` truncated to +-3 sigma (0 without jitter)."""
    sigma = profile.jitter_ms
    if sigma == 0.0:
        return 0.0
    while True:  # rejection: P(|z| > 3) = 0.27 %, so one draw almost always
        z = rng.gauss(0.0, 1.0)
        if abs(z) <= JITTER_TRUNCATION:
            return z * sigma


def delivery_time(
    profile: NetworkProfile,
    send_time_s: float,
    size_bytes: int,
    rng: random.Random,
    link_free_at_s: float,
) -> tuple[float, float]:
    """(arrival time, new ``link_free_at_s``) of one message, in seconds on the caller's clock.

    With ``d = max(0, latency(t) + jitter)`` and ``floor`` the smallest possible ``d``::

        start = max(t + d - floor, link_free_at)   # the variable delay: FIFO queueing
        free = start + 8 * size / bandwidth        # the new link_free_at
        arrival = free + floor                     # idle link: t + 8 * size / bandwidth + d

    Pure but for drawing the jitter from ``rng`` (one draw per message when ``jitter_ms`` >
    0): the same profile, inputs and rng state give the same answer. Messages of one
    direction must be passed in sending order with the previous call's ``link_free_at_s``
    (``-math.inf`` or 0 for an idle link); arrivals then never decrease.
    """
    if size_bytes < 0:
        raise ValueError(f"size_bytes must be >= 0, got {size_bytes}")
    delay_ms = max(0.0, profile.latency_at(send_time_s) + jitter_sample_ms(profile, rng))
    floor_ms = profile.min_delay_ms()
    hold_s = max(0.0, delay_ms - floor_ms) / 1000.0
    start = max(send_time_s + hold_s, link_free_at_s)
    free = start + profile.transmission_s(size_bytes)
    return free + floor_ms / 1000.0, free


def frame_lost(profile: NetworkProfile, rng: random.Random) -> bool:
    """Whether the next server -> client FRAME is lost (draws from ``rng`` when loss > 0)."""
    return profile.loss > 0.0 and rng.random() < profile.loss


@dataclass
class Link:
    """One direction's state for a sequence of ``delivery_time`` calls."""

    profile: NetworkProfile
    direction: Direction
    link_free_at_s: float = -math.inf

    def __post_init__(self) -> None:
        self._rng = self.profile.rng(self.direction)

    def send(self, send_time_s: float, size_bytes: int) -> float:
        """Arrival time of a message sent now, behind every earlier one."""
        arrival, self.link_free_at_s = delivery_time(
            self.profile, send_time_s, size_bytes, self._rng, self.link_free_at_s
        )
        return arrival
