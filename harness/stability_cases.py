"""The stability suite's cases (``rwarp.harness.stability`` runs them): each a scene, a camera path,
a network, methods and a size where warping is known to fail or degrade, with its expectation
and the check of it (``rwarp.harness.stability_checks``, ``docs/stability.md``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypedDict

from rwarp.client.camera_path import CameraPath, Keyframe, OrbitPath, RecordedPath, StrafePath
from rwarp.common.camera import START_EYE, START_FOV_DEG, START_TARGET, Camera
from rwarp.common.session_params import DEFAULT_SCENE
from rwarp.harness.defaults import HARNESS_SESSION
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.scoring import parse_methods
from rwarp.harness.settings import HarnessSettings
from rwarp.harness.stability_checks import (
    Check,
    check_at_rest,
    check_borders,
    check_disocclusion,
    check_fast_turn,
    check_glass_and_mirror,
    check_large_rotation,
    check_more_steps,
    check_predicted,
    check_prediction_gain,
    check_prediction_idle,
    check_reflective,
    check_refractive,
    check_rough,
    check_stop_and_go,
    check_two_references,
    check_within_band,
    spike_check,
)

PathMaker = Callable[[Camera], CameraPath]
RENDER_MS = 20.0  # fixed server time per reference: the schedule is repeatable
NETWORK = NetworkProfile(latency_ms=50.0)  # one way: a 100 ms round trip


@dataclass(frozen=True)
class Case:
    """One named stability case; ``quick_*`` are the small version (``--quick``, the tests)."""

    name: str
    hard: str  # why it is hard for the method
    expectation: str
    check: Check
    methods: str
    scene: str = DEFAULT_SCENE
    path: str | PathMaker = "orbit"
    eye: tuple[float, float, float] = START_EYE
    target: tuple[float, float, float] = START_TARGET
    fov_deg: float = START_FOV_DEG
    network: NetworkProfile = NETWORK
    quick_network: NetworkProfile | None = None  # None: ``network``
    quick_check: Check | None = None  # None: ``check``
    seconds: float = 2.0
    predict: bool = False  # the server renders for the predicted pose (--predict)
    quick_seconds: float = 0.3
    display_hz: float = 60.0
    quick_display_hz: float | None = None  # None: ``display_hz``
    size: tuple[int, int] = (320, 180)
    quick_size: tuple[int, int] = (160, 90)
    guard_band: float = HARNESS_SESSION.guard_band
    # The cases about what lies past the band's edge keep it fixed (0): the default widens it.
    guard_budget: float = HARNESS_SESSION.guard_budget
    # The suite measures the warp, not the link: its references are lossless, so that what a
    # case finds is the method's (the adaptive codec's choices are measured in bench/).
    codec: str = "lossless"

    def settings(self, quick: bool, server: str | None, flip: bool, path: str) -> HarnessSettings:
        width, height = self.quick_size if quick else self.size
        seconds = self.quick_seconds if quick else self.seconds
        hz = (self.quick_display_hz if quick else None) or self.display_hz
        frames = max(1, round(seconds * hz))
        return HarnessSettings(
            methods=tuple(parse_methods(self.methods)),
            scene=self.scene,
            path=path,
            seconds=seconds,
            session=replace(
                HARNESS_SESSION,
                width=width,
                height=height,
                guard_band=self.guard_band,
                guard_budget=self.guard_budget,
                codec=self.codec,
            ),
            display_hz=hz,
            render_ms=RENDER_MS,
            keep_frames=tuple(sorted({frames // 2, frames - 1})),  # the report's images
            flip=flip,
            eye=self.eye,
            target=self.target,
            fov_deg=self.fov_deg,
            server=server,
            predict=self.predict,
        )

    def profile(self, quick: bool) -> NetworkProfile:
        return self.quick_network if quick and self.quick_network is not None else self.network

    def checker(self, quick: bool) -> Check:
        return self.quick_check if quick and self.quick_check is not None else self.check


def _still(start: Camera) -> CameraPath:
    return RecordedPath((Keyframe(0.0, start),))


def _fast_strafe(start: Camera) -> CameraPath:
    return StrafePath(start, amplitude=0.8, period_s=1.2)


class _Viewpoint(TypedDict):
    path: PathMaker
    eye: tuple[float, float, float]
    target: tuple[float, float, float]


def _fast_orbit(start: Camera) -> CameraPath:
    return OrbitPath(start, degrees_per_s=60.0)


# Strafing past the big sphere, close by: the floor and wall behind it come into view.
PAST_THE_SPHERE = _Viewpoint(path=_fast_strafe, eye=(1.5, 2.2, 3.0), target=(-1.4, 1.6, -0.8))


CASES: tuple[Case, ...] = (
    Case(
        "at_rest",
        "nothing: the display camera is the reference camera, so every warp must reproduce the "
        "reference exactly (a regression check of the resampling, the guard band crop and the "
        "search's settling)",
        "full reproduces the truth: min PSNR > 50 dB, coverage 1",
        check_at_rest,
        "stale,full",
        path=_still,
    ),
    Case(
        "large_rotation",
        "a head shake (+-8 deg at 2.5 Hz, 126 deg/s) with a 100 ms round trip turns the view "
        "by more than the 5.2 deg the fixed 0.2 guard band covers: the reference has no pixels "
        "there",
        "coverage 1 at frame 0, min coverage of full < 0.99 (beyond the guard band)",
        check_large_rotation,
        "stale,full",
        path="shake",
        guard_budget=0.0,
    ),
    Case(
        "adaptive_band",
        "large_rotation's head shake with the default adaptive guard band (--guard-budget 2): "
        "the server must widen the band before it has seen the swing, and then by what the "
        "swing needs, within twice the plain band's pixels",
        "min coverage of full stays 1",
        check_within_band,
        "stale,full",
        path="shake",
    ),
    Case(
        "small_rotation",
        "the contrast to large_rotation: a head turn (+-15 deg, 3 s period, 31 deg/s) turns the "
        "view by about 4 deg in a round trip, within the 5.2 deg of the guard band",
        "min coverage of full stays 1",
        check_within_band,
        "stale,full",
        path="turn",
    ),
    Case(
        "disocclusion",
        "strafing past the big sphere reveals floor and wall behind it that the reference never "
        "saw: the warp can only fill the holes from the background (fixed band: the holes, "
        "not the band's edges, are the case)",
        "min coverage < 1, full's worst PSNR 10 dB below frame 0, full still beats stale",
        check_disocclusion,
        "stale,full",
        guard_budget=0.0,
        **PAST_THE_SPHERE,
    ),
    Case(
        "grazing_mirror",
        "low over the mirror floor the reflected rays graze it: reflected points move fast "
        "across the reference and the search must travel far",
        "full's reflective PSNR beats diffuse's",
        check_reflective,
        "diffuse,full",
        eye=(0.0, 0.35, 4.5),
        target=(0.0, 0.3, -4.0),
    ),
    Case(
        "environment",
        "the mirrors reflect the sky (no ceiling, open front): reflected points at infinity "
        "have no depth, the search must follow directions only",
        "full's reflective PSNR beats diffuse's",
        check_reflective,
        "diffuse,full",
        path=_fast_strafe,
        eye=(0.0, 2.0, 1.5),
        target=(0.0, 1.2, -5.0),
    ),
    Case(
        "rough",
        "the bumpy mirror ball's neighbouring normals differ a lot: the search's linear model "
        "of the reflection fails on many pixels unless the normals are smoothed",
        "failed share with aware smoothing <= 0.6 x without",
        check_rough,
        "full,full+aware",
        scene="rough",
    ),
    Case(
        "smoothing_borders",
        "the thesis's smoothing averages normals across object borders (sphere against floor "
        "and wall), bending the spheres' reflections; aware smoothing keeps the borders",
        "aware's reflective PSNR >= 1 dB above thesis's and within 0.5 dB of unsmoothed full",
        check_borders,
        "full,full+thesis,full+aware",
    ),
    Case(
        "network_spike",
        "one-way latency jumps to 300 ms for a second: references sent then arrive late and "
        "everything behind them queues, so frame age jumps; it must recover after",
        "max frame age >= 300 ms during the spike, back to its level before after it",
        spike_check(1.0, 1.0, 300.0),
        "full",
        network=NetworkProfile(latency_ms=50.0, spike=(1.0, 1.0, 300.0)),
        seconds=3.0,
        # Quick: a 150 ms spike on a 20 ms network at 30 Hz, 0.9 s (27 frames).
        quick_check=spike_check(0.15, 0.15, 300.0),
        quick_network=NetworkProfile(latency_ms=20.0, spike=(0.15, 0.15, 300.0)),
        quick_seconds=0.9,
        quick_display_hz=30.0,
    ),
    Case(
        "predicted_orbit",
        "the orbit with pose prediction: each reference is rendered for where the camera will "
        "be when it is shown, so the warp has little left to do, once the motion has lasted "
        "1.5 frame ages (before that nothing is predicted)",
        "full's coverage from 0.5 s on: mean >= 0.995, min >= 0.99",
        check_predicted,
        "stale,full",
        predict=True,
        quick_seconds=0.9,
        quick_display_hz=30.0,
    ),
    Case(
        "stop_and_go",
        "prediction continues a motion the user has just stopped (the stopgo path: 40 deg/s "
        "for 0.5 s, then still): the references already rendered ahead show the view swung "
        "past the stop",
        "with --predict, full reproduces the still view from 0.2 s after each stop on (min "
        "PSNR > 50 dB): the overshoot lasts one frame age plus a reference, no longer",
        check_stop_and_go,
        "stale,full",
        path="stopgo",
        predict=True,
        quick_seconds=0.9,
        quick_display_hz=30.0,
    ),
    Case(
        "predicted_strafe",
        "the strafe with and without pose prediction in one run: the camera slides at up to "
        "2.5 units/s and reverses every 1.5 s, slowing into each reversal: prediction must "
        "follow the slowing down, not hold the speed past the turning point",
        "full+predict's mean PSNR from 0.5 s on above full's",
        check_prediction_gain,
        "full,full+predict",
        path="strafe",
        quick_seconds=0.9,
        quick_display_hz=30.0,
    ),
    Case(
        "predicted_shake",
        "the head shake with and without pose prediction: a swing lasts 0.2 s, little more "
        "than the 1.5 frame ages (0.18 s) after which the damped prediction continues a "
        "motion in full, so it extrapolates only the swings' ends, and they reverse",
        "full+predict's mean PSNR within 0.2 dB of full's, no frame more than 1 dB worse",
        check_prediction_idle,
        "full,full+predict",
        path="shake",
        quick_seconds=0.9,
        quick_display_hz=30.0,
    ),
    Case(
        "two_references",
        "the disocclusion case's strafe, shown from two references: behind the sphere the newest "
        "reference never saw what the one before it may have seen, from further along",
        "full+2ref: mean coverage and PSNR not below full's",
        check_two_references,
        "full,full+2ref",
        guard_budget=0.0,
        **PAST_THE_SPHERE,
    ),
    Case(
        "fast_turn",
        "large_rotation's head shake shown from two references: past the 0.2 band's edge the "
        "newest reference has no pixels, but the one before it, from earlier in the swing, "
        "may have",
        "full+2ref's mean coverage from 0.5 s on above full's, PSNR not below full's",
        check_fast_turn,
        "full,full+2ref",
        path="shake",
        quick_seconds=0.9,
        quick_display_hz=30.0,
        guard_budget=0.0,
    ),
    Case(
        "reflection_disocclusion",
        "past a reflected object's edge the bilinear look-up mixes object and background texels "
        "into a false match, which more search steps find more often (issue 13, item 4)",
        "20 search steps lose at most 1 dB of reflective PSNR against 2; with the false-match "
        "guards (+bounded) they lose nothing",
        check_more_steps,
        "full@2,full@20,full+bounded@2,full+bounded@20",
    ),
)
# Glass (the built-in ``glass`` scene, docs/layers.md "Refraction"): the refraction search
# against the refraction kept on the surface (diffuse) and the unwarped reference (stale).
GLASS_CASES: tuple[Case, ...] = (
    Case(
        "glass_grazing",
        "the glass block's face seen at a grazing angle while strafing: Fresnel's reflected "
        "share dominates and changes fast with the view angle, which the client recomputes",
        "full's refractive PSNR beats diffuse's and stale's",
        check_refractive,
        "stale,diffuse,full",
        scene="glass",
        path="strafe",
        eye=(4.6, 1.1, 3.4),
        target=(1.2, 0.9, 0.6),
    ),
    Case(
        "glass_total_reflection",
        "orbiting the glass block: light entering its front meets its sides past the critical "
        "angle and reflects totally inside; paths that do so once are unfolded and searched, "
        "those that do so again held (kept on the surface)",
        "full's refractive PSNR beats diffuse's and stale's",
        check_refractive,
        "stale,diffuse,full",
        scene="glass",
        eye=(0.6, 2.0, 4.4),
        target=(2.4, 0.9, 0.9),
    ),
    Case(
        "glass_and_mirror",
        "the glass sphere before the back mirror and a mirror sphere behind the sheet: each "
        "layer's search must find its own light (mirrors seen through glass show their "
        "diffuse colour: the raytracer bounces no further; glass seen in a mirror shows its "
        "opaque albedo)",
        "full's refractive PSNR beats diffuse's and stale's, and its reflective PSNR diffuse's",
        check_glass_and_mirror,
        "stale,diffuse,full",
        scene="glass",
    ),
    Case(
        "glass_sheet",
        "strafing before the thin sheet: nothing bends, the light through moves against the "
        "sheet as the panels and mirror sphere behind it do",
        "full's refractive PSNR beats diffuse's and stale's",
        check_refractive,
        "stale,diffuse,full",
        scene="glass",
        path="strafe",
        eye=(0.7, 1.3, 2.8),
        target=(0.7, 1.1, -3.0),
    ),
    Case(
        "glass_fast_orbit",
        "a fast orbit (60 deg/s) around the glass sphere: with a 100 ms round trip the image "
        "through the sphere, inverted and magnified, moves far between references",
        "full's refractive PSNR beats diffuse's and stale's",
        check_refractive,
        "stale,diffuse,full",
        scene="glass",
        path=_fast_orbit,
        eye=(-0.4, 2.2, 3.4),
        target=(-1.4, 1.6, -0.8),
    ),
)
CASES = CASES + GLASS_CASES
CASE_NAMES = tuple(case.name for case in CASES)


def case_named(name: str) -> Case:
    for case in CASES:
        if case.name == name:
            return case
    raise KeyError(f"unknown stability case {name!r} (expected {', '.join(CASE_NAMES)})")
