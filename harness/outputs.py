"""The harness's files: frames.csv, summary.json and the kept images (docs/harness.md)."""

from __future__ import annotations

import collections
import csv
import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rwarp.common.json_files import tidy
from rwarp.harness.events import Reference

if TYPE_CHECKING:
    from rwarp.client.receiver import ReceivedFrame
    from rwarp.harness.netsim import NetworkProfile

# The mean absolute error (linear RGB, 0..1) that the heat maps show as white; the report's
# colour bar under each error map is drawn from heat() with it.
ERROR_FULL_SCALE = 0.25


@dataclass
class ServerLog:
    """The server's stage times and sizes of the references a run used."""

    render_ms: list[float] = field(default_factory=list)
    encode_ms: list[float] = field(default_factory=list)
    nbytes: list[int] = field(default_factory=list)
    pixels: list[int] = field(default_factory=list)  # rendered per reference
    steps: list[str] = field(default_factory=list)  # how each was coded: "lossy q90 384x216"
    link_mbps: list[float] = field(default_factory=list)  # the estimates the choices went by
    schedule: list[Reference] = field(default_factory=list)  # the simulation's references

    def add(self, frame: ReceivedFrame) -> None:
        header = frame.header
        self.render_ms.append(header.render_ms)
        self.encode_ms.append(header.encode_ms)
        self.nbytes.append(frame.nbytes)
        self.pixels.append(frame.frame.width * frame.frame.height)
        quality = "" if header.payload.codec == "lossless" else f" q{header.quality}"
        size = f"{frame.frame.width}x{frame.frame.height}"
        self.steps.append(f"{header.payload.codec}{quality} {size}")


def color8(color: NDArray[np.floating]) -> NDArray[np.uint8]:
    from rwarp.common.visualize import color_to_8bit

    return color_to_8bit(color)


def heat(error: NDArray[np.float64], full_scale: float = ERROR_FULL_SCALE) -> NDArray[np.uint8]:
    """Black (no error) over red to yellow-white at ``full_scale`` mean absolute error."""
    t = np.clip(error / full_scale, 0.0, 1.0)
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], -1)
    return np.asarray(np.round(rgb * 255), np.uint8)


def save(file: Path, picture: NDArray[np.uint8]) -> None:
    from PIL import Image

    Image.fromarray(picture).save(file)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(round(value, 6))
    return str(value)


def _median(values: list[float] | list[int]) -> float | None:
    return float(statistics.median(values)) if values else None


def _mean(values: list[int]) -> float | None:
    return float(statistics.fmean(values)) if values else None


def write_outputs(
    settings: dict[str, Any],
    network: NetworkProfile,
    rows: list[dict[str, Any]],
    log: ServerLog,
    out: Path,
) -> dict[str, Any]:
    # scoring pulls in the warp and the metrics: not needed by the report, which uses heat()
    from rwarp.harness.scoring import CSV_COLUMNS, summarize_rows

    with (out / "frames.csv").open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(CSV_COLUMNS)
        for row in rows:
            writer.writerow([_cell(row[column]) for column in CSV_COLUMNS])
    if log.schedule:
        _write_references(log, out / "references.csv")
    summary = {
        "settings": settings,  # HarnessSettings.json()
        "network": network.as_dict(),
        "scene": settings["scene"],
        "path": settings["path"],
        "methods": summarize_rows(rows, settings["methods"]),
        "server": {
            "render_ms": _median(log.render_ms),
            "encode_ms": _median(log.encode_ms),
            "bytes_per_frame": _median(log.nbytes),
            "references": len(log.nbytes),
            "pixels_per_reference": _mean(log.pixels),
            "bits_per_pixel": _median(
                [8.0 * b / p for b, p in zip(log.nbytes, log.pixels, strict=True)]
            ),
            "steps": dict(collections.Counter(log.steps).most_common()),
            "link_mbps": _median(log.link_mbps),
        },
    }
    text = json.dumps(tidy(summary), indent=1, default=_json_default)
    (out / "summary.json").write_text(text.replace("NaN", "null") + "\n")
    return summary


REFERENCE_COLUMNS = (
    "index",
    "camera_frame",
    "start_s",
    "sent_s",
    "arrival_s",
    "bytes",
    "codec",
    "quality",
    "density",
    "step",
    "link_mbps",
)


def _write_references(log: ServerLog, file: Path) -> None:
    """One row per reference of the simulation: when it was rendered, sent and arrived
    (empty: lost), its bytes and how it was made."""
    with file.open("w", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(REFERENCE_COLUMNS)
        for reference, step in zip(log.schedule, log.steps, strict=False):
            choice = reference.choice
            writer.writerow(
                [
                    reference.index,
                    reference.camera_frame,
                    _cell(reference.start_s),
                    _cell(reference.sent_s),
                    "" if reference.arrival_s is None else _cell(reference.arrival_s),
                    reference.nbytes,
                    "" if choice is None else choice.codec,
                    "" if choice is None else choice.quality,
                    "" if choice is None else choice.density,
                    step,
                    "" if reference.link_mbps is None else _cell(reference.link_mbps),
                ]
            )


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
