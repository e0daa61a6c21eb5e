"""What a display frame's warp is tuned by (``WarpSettings``) and what it gives back
(``WarpResult``): the settings every method shares and the per-pixel diagnostics."""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from dataclasses import dataclass, field, fields, replace
from enum import IntFlag
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import Camera

METHODS = ("stale", "diffuse", "full")
STEP_RULES = ("gauss_newton", "normalized", "thesis")
HOLE_FILLS = ("farthest", "nearest", "off")
NONE = 0xFFFFFFFF
MIN_TRAVEL_PX = 8.0
GUARDED_MAX_TRAVEL = 0.0125  # measured best on the orbit at 640x360 (8 of 640 pixels)


class WarpStatus(IntFlag):
    """A warped pixel's status word (``WarpResult.status``): how it got its colour (the low
    two bits) and whether its reflection search failed. The GLSL gets these as ``#define``s
    (``status_defines``), so they are written only here."""

    SPLATTED = 0  # a reference point landed here
    FILLED = 1  # hole filled from a neighbour's source
    UNDEFINED = 2  # nothing to show
    FAILED = 4  # the reflection search did not converge
    PREVIOUS = 8  # shown from the previous reference (``WarpSettings.references == 2``)


COVERAGE_MASK = WarpStatus.FILLED | WarpStatus.UNDEFINED
SPLATTED, FILLED, UNDEFINED = WarpStatus.SPLATTED, WarpStatus.FILLED, WarpStatus.UNDEFINED
FAILED_BIT = WarpStatus.FAILED
PREVIOUS_BIT = WarpStatus.PREVIOUS


def status_defines() -> dict[str, str]:
    """The status values as the warp's GLSL ``#define``s them (unsigned literals)."""
    names = {"SPLATTED": SPLATTED, "FILLED": FILLED, "UNDEFINED": UNDEFINED}
    bits = {"FAILED_BIT": FAILED_BIT, "PREVIOUS_BIT": PREVIOUS_BIT}
    return {f"{n}": f"{int(v)}u" for n, v in {**names, **bits}.items()}


def _tuned(default: Any, help: str = "", **option: Any) -> Any:
    """A ``WarpSettings`` field; with ``help``, also a command-line option (``add_warp_arguments``):
    ``flag`` names it (default ``--<field>``), ``choices``/``metavar`` as argparse's; a
    ``True`` boolean is turned off by ``--no-<flag>``."""
    return field(default=default, metadata={"help": help, **option} if help else {})


@dataclass(frozen=True)
class WarpSettings:
    """Everything a display frame's warp can be tuned by; all are compared by the harness.
    The fields with help text are the warp's command-line options (``add_warp_arguments``)."""

    method: str = _tuned("full", "how the reference reaches the display", choices=METHODS)
    steps: int = _tuned(20, "search step budget, 0..1000")
    threshold_rad: float = _tuned(
        0.03, "angle (radians) a match must come within", flag="--threshold", metavar="RAD"
    )
    step_rule: str = _tuned("gauss_newton", "the search's step", choices=STEP_RULES)
    # Off: a search runs until Gauss-Newton has converged (its trust region below 0.01
    # pixels) or its steps are spent. Measured (bench/early_exit.py): stopping once the match is
    # within the threshold loses 0.3-1.0 dB of reflective PSNR for 5-20 % less warp time.
    early_exit: bool = _tuned(
        False, "stop a search once its match is within the threshold (or --exit-px)"
    )
    # With early_exit: once the match is within threshold_rad (None), or within the angle of
    # exit_px display pixels if smaller. Measured (docs/warp.md): exit_px 1 gains 0.6-0.9 dB
    # on thesis/rough at 1280x720 and loses 1.5 dB on a planar mirror.
    exit_px: float | None = _tuned(
        None, "exit early at the angle of PX display pixels instead of --threshold", metavar="PX"
    )
    max_step_px: float = 16.0  # Gauss-Newton trust-region radius, in reference pixels
    thesis_rate: float = 1e-5  # the thesis's step: uv (in [0, 1]) -= rate * gradient
    max_footprint_px: float = _tuned(
        4.0, "largest splat half-extent, display pixels, 0.5..16", flag="--footprint", metavar="PX"
    )
    hole_fill: str = _tuned("farthest", "how holes are filled", choices=HOLE_FILLS)
    fill_radius: int = _tuned(4, "hole search radius, pixels", metavar="PX")
    restore_detail: bool = _tuned(  # only acts on layers rendered with smoothed normals
        True,
        "detail restoration after the search (acts only on layers rendered with smoothed normals)",
    )
    # Guards against false matches past reflected edges (docs/warp.md "False matches"): a
    # match in a cell that mixes sky and hits gives way to the best one outside such cells if
    # that is within the threshold (edge_fallback; on: +0.08-0.17 dB reflective on the orbit,
    # strafe and rough, -0.10 on the grazing mirror, BENCHMARKS.md "The edge fallback as the
    # default"), and the Gauss-Newton search stays within max_travel x the reference's width of
    # its start (0: no bound; off: it loses where reflections move fast, BENCHMARKS.md "False
    # matches past reflected edges"). ``guarded()`` turns both on, the fallback in its broad
    # form (broad_edges: cells between hits 1.5x apart in distance are edges too, and any
    # clean match replaces an edge one), as the guards were measured there.
    max_travel: float = 0.0
    edge_fallback: bool = _tuned(
        True, "a match in a cell that mixes sky and hits gives way to an acceptable clean one"
    )
    broad_edges: bool = False
    # 2: also warp the reference before the newest and keep, per pixel, the better result
    # (client/shaders/warp_merge.glsl); only for the warping methods.
    references: int = _tuned(
        1, "2: also warp the previous reference, filling what the newest misses", choices=(1, 2)
    )

    def __post_init__(self) -> None:
        checks = [
            (self.method in METHODS, f"method must be one of {METHODS}, got {self.method!r}"),
            (
                self.step_rule in STEP_RULES,
                f"step_rule must be one of {STEP_RULES}, got {self.step_rule!r}",
            ),
            (
                self.hole_fill in HOLE_FILLS,
                f"hole_fill must be one of {HOLE_FILLS}, got {self.hole_fill!r}",
            ),
            (0 <= self.steps <= 1000, f"steps must be in 0..1000, got {self.steps}"),
            (
                0.0 < self.threshold_rad < np.pi,
                f"threshold_rad must be in (0, pi), got {self.threshold_rad}",
            ),
            (
                0.5 <= self.max_footprint_px <= 16,
                f"max_footprint_px must be in [0.5, 16], got {self.max_footprint_px}",
            ),
            (0 <= self.fill_radius <= 32, f"fill_radius must be in 0..32, got {self.fill_radius}"),
            (self.max_step_px > 0, f"max_step_px must be positive, got {self.max_step_px}"),
            (self.thesis_rate > 0, f"thesis_rate must be positive, got {self.thesis_rate}"),
            (
                self.exit_px is None or self.exit_px > 0,
                f"exit_px must be positive or None, got {self.exit_px}",
            ),
            (self.references in (1, 2), f"references must be 1 or 2, got {self.references}"),
            (0.0 <= self.max_travel <= 1.0, f"max_travel must be in [0, 1], got {self.max_travel}"),
            (
                self.references == 1 or self.method != "stale",
                "references 2 needs a warping method (diffuse or full), not stale",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def guarded(self) -> WarpSettings:
        """These settings with both false-match guards on (the harness's ``+bounded``)."""
        return replace(self, max_travel=GUARDED_MAX_TRAVEL, edge_fallback=True, broad_edges=True)

    def travel_px(self, reference_width: int) -> float:
        """The search's bound from its start in reference pixels: ``max_travel`` of the width,
        at least ``MIN_TRAVEL_PX`` (a few pixels must stay reachable at any size, or the
        threshold, several pixels wide on small references, could never be met); 0: none."""
        if self.max_travel == 0.0:
            return 1e30
        return max(MIN_TRAVEL_PX, self.max_travel * reference_width)

    def exit_angle(self, camera: Camera, height: int) -> float:
        """The early-exit angle in radians for a display of ``height`` rows through
        ``camera``: ``threshold_rad``, or ``exit_px`` rows' share of the vertical field of
        view if that is smaller."""
        if self.exit_px is None:
            return self.threshold_rad
        pixel = np.radians(camera.fov_y_deg) / height
        return float(min(self.exit_px * pixel, self.threshold_rad))


DEFAULT_SETTINGS = WarpSettings()  # the warp when not told otherwise (all field defaults)
BOUNDED_OPTION = "bounded"  # not a field: ``guarded()`` on the command line
WARP_OPTION_NAMES = tuple(spec.name for spec in fields(WarpSettings) if spec.metadata)


def _option_flag(name: str) -> str:
    spec = next(spec for spec in fields(WarpSettings) if spec.name == name)
    return str(spec.metadata.get("flag", "--" + name.replace("_", "-")))


def add_warp_arguments(parser: argparse.ArgumentParser, names: Iterable[str]) -> None:
    """The options of the ``WarpSettings`` fields ``names`` (and ``BOUNDED_OPTION``), with
    the fields' defaults; ``warp_from_args`` reads them back."""
    types = {"int": int, "float": float, "str": str, "float | None": float}
    specs = {spec.name: spec for spec in fields(WarpSettings)}
    for name in names:
        if name == BOUNDED_OPTION:
            parser.add_argument(
                "--bounded",
                action="store_true",
                help="the false-match guards: bound the search, fall back from reflected edges",
            )
            continue
        spec, flag = specs[name], _option_flag(name)
        if spec.type == "bool":  # --flag and --no-flag, the default as the field's
            parser.add_argument(
                flag,
                dest=name,
                action=argparse.BooleanOptionalAction,
                default=spec.default,
                help=spec.metadata["help"],
            )
            continue
        shown = "" if spec.default is None else f" (default {spec.default})"
        parser.add_argument(
            flag,
            dest=name,
            type=types[str(spec.type)],
            default=spec.default,
            choices=spec.metadata.get("choices"),
            metavar=spec.metadata.get("metavar"),
            help=spec.metadata["help"] + shown,
        )


def warp_from_args(args: argparse.Namespace, names: Iterable[str]) -> WarpSettings:
    """The settings that the options ``names`` in ``args`` ask for; ``ValueError`` naming the
    option that is out of range."""
    names = tuple(names)
    values = {name: getattr(args, name) for name in names if name != BOUNDED_OPTION}
    try:
        settings = WarpSettings(**values)
    except ValueError as error:  # its text starts with the field's name: say the option's
        name, _, rest = str(error).partition(" ")
        flag = _option_flag(name) if name in WARP_OPTION_NAMES else name
        raise ValueError(f"{flag} {rest}") from None
    return settings.guarded() if BOUNDED_OPTION in names and args.bounded else settings


@dataclass
class WarpResult:
    """One warped display frame with its diagnostics."""

    color: NDArray[np.float32]  # (H, W, 3) linear RGB
    status: NDArray[np.uint32]  # SPLATTED / FILLED / UNDEFINED, | FAILED_BIT
    steps: NDArray[np.float32]  # search steps per pixel (0 where no search ran)
    angle: NDArray[np.float32]  # final search angle in radians (0 where no search ran)
    reflective: NDArray[np.bool_]  # pixels where the reflection search ran
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def failed(self) -> NDArray[np.bool_]:
        return np.asarray((self.status & FAILED_BIT) != 0)

    @property
    def from_previous(self) -> NDArray[np.bool_]:
        return np.asarray((self.status & PREVIOUS_BIT) != 0)

    @property
    def undefined(self) -> NDArray[np.bool_]:
        return np.asarray((self.status & COVERAGE_MASK) == UNDEFINED)

    def stats(self) -> dict[str, float]:
        pixels = self.status.size
        reflective = int(self.reflective.sum())
        return {
            "coverage": float(1.0 - self.undefined.sum() / pixels),
            "filled": float(((self.status & COVERAGE_MASK) == FILLED).sum() / pixels),
            "reflective_share": reflective / pixels,
            "failed_share": float(self.failed.sum() / reflective) if reflective else 0.0,
            "mean_steps": float(self.steps[self.reflective].mean()) if reflective else 0.0,
            "previous_share": float(self.from_previous.sum() / pixels),
            **{f"{name}_ms": value for name, value in self.timings_ms.items()},
        }
