"""Synthetic harness run dirs in the schema of docs/report.md, and reading the reports back.

``make_run`` writes what the harness writes (frames.csv, summary.json from it, images/) for
the report tests, without a harness run; ``parse`` reads a report's tags and tables.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
from collections.abc import Sequence
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from PIL import Image

from rwarp.harness.outputs import heat
from rwarp.harness.results import GLASS_COLUMNS, TABLE, nanmean, nanmedian

# What --methods stale,diffuse,full,full+aware,full+aware+restore --steps 5,20,100 writes;
# full is full@20 (the default steps): one configuration, shown once as full@20 (SHOWN).
ALL_METHODS = (
    "stale", "diffuse", "full", "full@5", "full@20", "full@100", "full+aware", "full+aware+restore",
)  # fmt: skip
SHOWN = ("stale", "diffuse", "full+aware", "full+aware+restore", "full@5", "full@20", "full@100")
SAME_CONFIGURATION = {"full": "full@20"}
COLUMNS = (
    "frame", "time_s", "method", "reference_seq", "frame_age_ms", "apparent_age_ms", "psnr",
    "psnr_reflective", "ssim", "ssim_reflective", "flip", "coverage", "failed_share",
    "mean_steps", "flicker", "warp_ms", "splat_ms", "blend_ms",
)  # fmt: skip
MEDIANS = ("warp_ms", "frame_age_ms", "apparent_age_ms")
PSNR = {"stale": 17.0, "diffuse": 24.0, "full+aware": 29.8, "full+aware+restore": 30.1}
WARP_MS = {"stale": 0.05, "diffuse": 1.2, "full+aware": 4.3, "full+aware+restore": 4.6}


def _method_row(
    method: str, k: int, latency_ms: float, rng: np.random.Generator, glass: bool = False
) -> dict[str, float]:
    steps = int(method.split("@")[1]) if "@" in method else 20
    searched = method not in ("stale", "diffuse")
    psnr = PSNR.get(method, 30.0 - 8.0 * math.exp(-steps / 12)) - latency_ms / 100
    failed = 0.6 * math.exp(-steps / 20) if searched else math.nan
    return {
        "frame_age_ms": 2 * latency_ms + 20 + rng.normal(0, 3),
        "apparent_age_ms": 2 * latency_ms + 20 if method == "stale" else 1000 / 60 * (k % 2),
        "psnr": psnr + rng.normal(0, 0.5),
        "psnr_reflective": (psnr - 3 if searched else psnr - 8) + rng.normal(0, 0.5),
        "ssim": 0.9 + rng.normal(0, 0.01),
        "ssim_reflective": 0.8 + rng.normal(0, 0.01),
        "flip": 0.1 + rng.normal(0, 0.01),
        "coverage": 1.0 - 0.3 * math.exp(-steps / 15) if method != "stale" else 1.0,
        "failed_share": failed,
        "mean_steps": min(steps, 30.0) if searched else math.nan,
        "flicker": math.nan if k == 0 else abs(rng.normal(0.01, 0.003)),
        "warp_ms": WARP_MS.get(method, 0.4 + 0.04 * steps) + abs(rng.normal(0, 0.05)),
        "splat_ms": 0.5,
        "blend_ms": 0.2,
        **(
            {"psnr_refractive": psnr - 6 + rng.normal(0, 0.5), "ssim_refractive": 0.6}
            if glass
            else {}
        ),
    }


def make_run(
    root: Path,
    *,
    latency_ms: float = 50.0,
    methods: Sequence[str] = ALL_METHODS,
    frames: int = 24,
    keep: Sequence[int] = (0, 12),
    seed: int = 0,
    all_nan: bool = False,
    bandwidth_mbps: float | None = 100.0,
    glass: bool = False,
) -> Path:
    """A run dir as the harness writes it: frames.csv, summary.json from it, images/ (error
    maps drawn by the harness's ``heat``)."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, object]] = []
    for k in range(frames):
        scored: dict[str, dict[str, float]] = {}  # one configuration scores the same
        for m in methods:
            config = SAME_CONFIGURATION.get(m, m)
            values = scored.setdefault(config, _method_row(config, k, latency_ms, rng, glass))
            values = {**values, "warp_ms": values["warp_ms"] + abs(rng.normal(0, 0.05))}
            if all_nan:
                values = dict.fromkeys(values, math.nan)
            rows.append(
                {"frame": k, "time_s": k / 60, "method": m, "reference_seq": k // 3, **values}
            )
    with (root / "frames.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, (*COLUMNS, *GLASS_COLUMNS) if glass else COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    stats = {}
    for m in methods:
        own = [r for r in rows if r["method"] == m]
        stats[m] = {}
        for key, _, _ in TABLE:
            column = np.array([float(r.get(key, math.nan)) for r in own])  # type: ignore[arg-type]
            stats[m][key] = nanmedian(column) if key in MEDIANS else nanmean(column)
    summary = {
        "settings": {"display_hz": 60, "width": 64, "height": 36, "frames": frames},
        "network": {
            "latency_ms": latency_ms,
            "jitter_ms": 5.0,
            "bandwidth_mbps": bandwidth_mbps,
            "loss": 0,
        },
        "scene": "glass" if glass else "thesis",
        "path": "orbit",
        "methods": stats,
        "server": {"render_ms": 30.0, "encode_ms": 5.0, "bytes_per_frame": 120000},
    }
    (root / "summary.json").write_text(json.dumps(summary, indent=1))
    images = root / "images"
    images.mkdir(exist_ok=True)
    for k in keep:
        for name in ("truth", *methods):
            shade = int(rng.integers(0, 255))
            Image.new("RGB", (16, 9), (shade, 80, 160)).save(images / f"frame_{k:05d}_{name}.png")
        for m in methods:
            error = heat(rng.uniform(0.0, 0.3, (9, 16)))
            Image.fromarray(error).save(images / f"frame_{k:05d}_error_{m}.png")
    return root


class _Html(HTMLParser):
    """Every tag's attributes, and the text of each table cell by table id."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.tables: dict[str, list[list[tuple[dict[str, str | None], str]]]] = {}
        self._table: str | None = None
        self._cell: dict[str, str | None] | None = None
        self._text = ""

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        if tag == "table":
            self._table = dict(attrs).get("id") or f"table{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table:
            self._cell, self._text = dict(attrs), ""

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._text += data

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table:
            self.tables[self._table][-1].append((self._cell, self._text.strip()))
            self._cell = None
        elif tag == "table":
            self._table = None


def parse(path: Path) -> _Html:
    parser = _Html()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def embedded_pngs(page: _Html) -> list[bytes]:
    prefix = "data:image/png;base64,"
    out = []
    for tag, attrs in page.tags:
        src = attrs.get("src")
        if tag == "img" and src and src.startswith(prefix):
            out.append(base64.b64decode(src[len(prefix) :]))
    return out


def embedded_by_alt(page: _Html) -> dict[str, bytes]:
    """The embedded PNGs by their alt text."""
    prefix = "data:image/png;base64,"
    return {
        str(attrs.get("alt")): base64.b64decode(src[len(prefix) :])
        for tag, attrs in page.tags
        if tag == "img" and (src := attrs.get("src")) and src.startswith(prefix)
    }


def assert_valid_png(data: bytes) -> None:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    with Image.open(io.BytesIO(data)) as image:
        image.verify()
