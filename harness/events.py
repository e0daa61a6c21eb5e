"""The harness's event simulation: which cameras reach the server, which references it renders,
and when each arrives at the client, on a simulated clock (``docs/harness.md``).

Display frame ``k`` is at ``t_k = k / display_hz``; the client sends the camera of every
display frame (``CAMERA_BYTES``) up the link. The server, when free, renders the newest
camera that has reached it (one at a time), taking ``server_s`` (render + encode) per
reference, and sends the reference down the link, where it may be lost. Network delays come
from ``netsim.delivery_time`` (one link state and random stream per direction; nothing is
reordered). Reference 0 is the start-up frame: rendered at the camera of frame 0 and there at
``t = 0``, as the headless client waits for its first frame before the loop.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

from rwarp.harness.netsim import NetworkProfile, delivery_time, frame_lost

CAMERA_BYTES = 160  # a serialized CameraUpdate: header and a 4x4 view matrix


@dataclass(frozen=True)
class Reference:
    """One reference the server rendered in the simulation."""

    index: int  # in render order, from 0 (the start-up frame)
    camera_frame: int  # the display frame whose camera it was rendered at (reference_seq)
    start_s: float  # render start on the simulated clock
    sent_s: float
    arrival_s: float | None  # None: lost on the way
    nbytes: int


# Render the reference for display frame k's camera: returns (server seconds, bytes sent).
RenderFn = Callable[[int], tuple[float, int]]


def camera_arrivals(profile: NetworkProfile, frames: int, display_hz: float) -> list[float]:
    """When each display frame's camera update reaches the server."""
    rng = profile.rng("up")
    link_free = 0.0
    arrivals = []
    for k in range(frames):
        arrival, link_free = delivery_time(profile, k / display_hz, CAMERA_BYTES, rng, link_free)
        arrivals.append(arrival)
    return arrivals


def simulate(
    profile: NetworkProfile, frames: int, display_hz: float, render: RenderFn
) -> Iterator[Reference]:
    """Run the server and the down link until the last display frame, yielding each
    reference in render order (the start-up one first) after ``render`` made it."""
    end_s = (frames - 1) / display_hz
    server_s, nbytes = render(0)
    yield Reference(0, 0, -server_s, 0.0, 0.0, nbytes)
    count, latest_arrival = 1, 0.0
    arrivals = camera_arrivals(profile, frames, display_hz)
    down = profile.rng("down")
    loss = profile.rng("loss")
    link_free, free_s, last = 0.0, 0.0, 0
    while True:
        waiting = [k for k in range(last + 1, frames) if arrivals[k] <= free_s]
        if waiting:
            start = free_s
        elif last + 1 < frames:
            start = arrivals[last + 1]
        else:
            break
        if start > end_s:
            break
        newest = max(k for k in range(last + 1, frames) if arrivals[k] <= start)
        server_s, nbytes = render(newest)
        sent = start + server_s
        arrival, link_free = delivery_time(profile, sent, nbytes, down, link_free)
        latest_arrival = arrival = max(arrival, latest_arrival)  # never reordered
        lost = frame_lost(profile, loss)
        yield Reference(count, newest, start, sent, None if lost else arrival, nbytes)
        count += 1
        free_s, last = sent, newest
        if sent > end_s:
            break


def shown_reference(references: list[Reference], time_s: float) -> Reference:
    """The newest reference that has arrived by ``time_s`` (reference 0 is there at 0)."""
    best = references[0]
    for reference in references:
        arrived = reference.arrival_s is not None and reference.arrival_s <= time_s
        if arrived and reference.camera_frame >= best.camera_frame:
            best = reference
    return best
