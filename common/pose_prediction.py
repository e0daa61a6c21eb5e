"""Where the camera will be when a frame is shown: the newest pose moved on by the velocity of
the last ones (``predict_view``), so that the server renders for the time of display instead
of the time the camera was captured.

Damping, because the cost of a wrong guess is an image that swings past where the user
stopped: the speed used is never more than the smaller of the last two measured (a velocity
estimate that spikes is believed only when two samples agree), a motion that slows down is
taken to go on slowing until it stops (``_covered``), the rotation is extrapolated by at most
``MAX_TURN_DEG``, and the lead by at most ``MAX_LEAD_MS``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rwarp.common.camera import FloatArray, axis_rotation, eye_from_view

# What the viewer and the harness do unless told otherwise: prediction wins on every steady
# motion measured and costs the frames of one reference after a stop (docs/protocol.md).
PREDICT_BY_DEFAULT = True
MAX_LEAD_MS = 1000.0
MAX_TURN_DEG = 30.0
# A motion is continued in full once it has kept its sense for this many leads.
STEADY_SHARE = 1.5


@dataclass(frozen=True)
class PoseSample:
    """A camera pose (rigid world -> camera) and the client time it was captured at."""

    time_ms: float
    view: FloatArray


def turn_between(a: FloatArray, b: FloatArray) -> tuple[FloatArray, float]:
    """(unit world axis, angle in radians) of the turn from rigid view ``a``'s orientation to
    ``b``'s (the axis is +y where there is no turn)."""
    # Orientations camera -> world are the transposed rotations; b's is turn @ a's.
    turn = b[:3, :3].T @ a[:3, :3]
    angle = math.acos(float(np.clip((np.trace(turn) - 1.0) / 2.0, -1.0, 1.0)))
    axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    length = float(np.linalg.norm(axis))
    return (axis / length if length > 1e-12 else np.array([0.0, 1.0, 0.0])), angle


def _motion(a: PoseSample, b: PoseSample) -> tuple[FloatArray, FloatArray, float, float]:
    """(unit rotation axis, velocity, angular speed rad/ms, speed units/ms) from a to b."""
    dt = b.time_ms - a.time_ms
    axis, angle = turn_between(a.view, b.view)
    velocity = (eye_from_view(b.view) - eye_from_view(a.view)) / dt
    return axis, velocity, angle / dt, float(np.linalg.norm(velocity))


def predict_view(samples: Sequence[PoseSample], lead_ms: float) -> FloatArray:
    """The pose ``lead_ms`` after the newest of ``samples`` (oldest first, times increasing);
    the newest itself when there is no motion to go by."""
    samples = list(samples)  # a deque does not slice
    newest = samples[-1]
    lead = min(max(lead_ms, 0.0), MAX_LEAD_MS)
    steps = [_motion(a, b) for a, b in itertools.pairwise(samples) if b.time_ms > a.time_ms]
    if not steps or lead == 0.0 or samples[-2].time_ms >= newest.time_ms:
        return newest.view.copy()
    axis, velocity, angular, speed = steps[-1]
    spans = [b.time_ms - a.time_ms for a, b in itertools.pairwise(samples)]
    before = steps[-2] if len(steps) >= 2 else None
    turn_lead, move_lead = _steady_ms(samples, steps, lead)
    # Rotation and translation each go on as far as their own speeds say.
    turned = _covered(angular, None if before is None else before[2], spans[-2:], turn_lead)
    moved = _covered(speed, None if before is None else before[3], spans[-2:], move_lead)
    if turned == 0.0 and moved == 0.0:  # stopped, or not trusted
        return newest.view.copy()
    angle = min(turned, math.radians(MAX_TURN_DEG))
    direction = velocity / max(float(np.linalg.norm(velocity)), 1e-300)
    eye = eye_from_view(newest.view) + direction * moved
    rotation = newest.view[:3, :3] @ axis_rotation(axis, angle).T
    view = np.eye(4)
    view[:3, :3] = rotation
    view[:3, 3] = -rotation @ eye
    return view


def _covered(last: float, before: float | None, spans: list[float], horizon_ms: float) -> float:
    """How far (an angle or a distance) a motion goes on in ``horizon_ms`` after the newest
    sample, from the speeds of the last step (``last``) and the one before (``before``, None
    if there is none; ``spans``: their durations, oldest first). Never faster than the
    smaller of the two, so a speed-up, or a single jump, is believed only once two steps
    agree. A motion that slowed down between the two steps' middles goes on slowing at that
    rate from the newest sample on and stops, so a stop seen coming is not overshot."""
    if horizon_ms <= 0.0 or last == 0.0:
        return 0.0
    if before is None or last >= before:
        return (last if before is None else before) * horizon_ms
    slowing = (before - last) / (0.5 * (spans[0] + spans[1]))  # per ms, between the middles
    now = last - slowing * 0.5 * spans[1]  # the speed at the newest sample
    if now <= 0.0:
        return 0.0
    until = min(horizon_ms, now / slowing)
    return now * until - 0.5 * slowing * until * until


def _steady_ms(
    samples: Sequence[PoseSample],
    steps: list[tuple[FloatArray, FloatArray, float, float]],
    lead_ms: float,
) -> tuple[float, float]:
    """How far ahead to continue the turn and the move, from how long each has kept its sense
    (the newest step's direction)."""
    axis, velocity, _, _ = steps[-1]
    times = [sample.time_ms for sample in samples]
    newest = times[-1]
    turning = moving = times[-2]
    for index, (other_axis, other_velocity, angular, _) in enumerate(reversed(steps[:-1])):
        start = times[-3 - index]  # a step without motion ends the run as a reversal does
        if turning == times[-2 - index] and angular > 0.0 and float(other_axis @ axis) > 0.0:
            turning = start
        if moving == times[-2 - index] and float(other_velocity @ velocity) > 0.0:
            moving = start
    return lead_ms * _trust(newest - turning, lead_ms), lead_ms * _trust(newest - moving, lead_ms)


def _trust(steady_ms: float, lead_ms: float) -> float:
    """0 for a motion that kept its sense for less than the lead (an oscillation that fast is
    not continued), rising to 1 at ``STEADY_SHARE`` leads."""
    return float(np.clip((steady_ms - lead_ms) / ((STEADY_SHARE - 1.0) * lead_ms), 0.0, 1.0))
