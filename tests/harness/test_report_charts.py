"""The report's pictures: labels of the speed-accuracy chart, error maps with their colour bar."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from numpy.typing import NDArray
from PIL import Image

from rwarp.harness.charts import speed_accuracy_figure
from rwarp.harness.error_maps import MIN_WIDTH_PX, SCALE_LABEL
from rwarp.harness.outputs import ERROR_FULL_SCALE, heat
from rwarp.harness.report import write_report
from tests.harness.report_runs import embedded_by_alt, make_run, parse

# docs/harness.md, the example run (--steps 5,100): PSNR, PSNR refl., warp ms per method;
# full and full@100 land on the same spot.
EXAMPLE = {
    "stale": (23.90, 21.61, 1.5),
    "diffuse": (26.31, 22.76, 10.6),
    "full": (29.96, 27.66, 16.3),
    "full+thesis": (25.90, 22.22, 17.8),
    "full+aware": (29.96, 27.66, 16.9),
    "full+aware+restore": (29.96, 27.66, 18.7),
    "full@5": (30.07, 27.84, 15.7),
    "full@100": (29.96, 27.66, 16.3),
}
# BENCHMARKS.md, the search-steps sweep with early exit (thesis, 640x360): PSNR refl. and warp
# ms only; full@20 to full@280 sit in one row at 28.07 dB.
STEPS = {
    "full@1": (math.nan, 29.07, 35.3),
    "full@2": (math.nan, 28.71, 35.0),
    "full@5": (math.nan, 28.53, 37.1),
    "full@10": (math.nan, 28.10, 36.7),
    "full@20": (math.nan, 28.07, 36.1),
    "full@40": (math.nan, 28.07, 36.8),
    "full@80": (math.nan, 28.07, 38.6),
    "full@160": (math.nan, 28.07, 39.8),
    "full@280": (math.nan, 28.07, 43.4),
}


def _gap(box: object, x: float, y: float) -> float:
    x0, y0, x1, y1 = box.x0, box.y0, box.x1, box.y1  # type: ignore[attr-defined]
    return math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))


def _check_labels(figure: Figure) -> int:
    """Every label is anchored on its own dot and touches no other dot or label; the dot
    nearest to it is its own or a leader line joins it to its own. Returns the labels seen."""
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()  # type: ignore[attr-defined]
    seen = 0
    for ax in figure.axes:
        dots = {c.get_gid(): tuple(c.get_offsets()[0]) for c in ax.collections}
        radius = {
            c.get_gid(): math.sqrt(c.get_sizes()[0]) / 2 * figure.dpi / 72 for c in ax.collections
        }
        at = {name: ax.transData.transform(xy) for name, xy in dots.items()}
        boxes = {t.get_gid(): t.get_window_extent(renderer) for t in ax.texts}
        assert set(boxes) == set(dots)
        for text in ax.texts:
            name = text.get_gid()
            assert tuple(text.xy) == dots[name], name  # the anchor is its own dot
            box = boxes[name]
            others = [n for n in dots if math.dist(at[n], at[name]) > 1.0]  # not the same spot
            for other in others:
                assert _gap(box, *at[other]) > radius[other], (name, "covers", other)
            for other, other_box in boxes.items():
                assert other == name or not box.overlaps(other_box), (name, other)
            nearest = min(dots, key=lambda n: _gap(box, *at[n]))
            leaders = [line for line in ax.lines if line.get_gid() == f"leader:{name}"]
            if nearest in others:
                assert len(leaders) == 1, (name, "reads as", nearest)
                start = (leaders[0].get_xdata()[0], leaders[0].get_ydata()[0])
                assert start == dots[name]
            seen += 1
    return seen


@pytest.mark.parametrize("table", [EXAMPLE, STEPS], ids=["example", "steps"])
def test_each_label_sits_on_its_own_dot_and_no_other(table: dict[str, tuple[float, ...]]) -> None:
    stats = {m: {"psnr": a, "psnr_reflective": b, "warp_ms": c} for m, (a, b, c) in table.items()}
    figure = speed_accuracy_figure(stats, list(table))
    assert figure is not None
    points = sum(
        math.isfinite(v) for s in stats.values() for v in (s["psnr"], s["psnr_reflective"])
    )
    assert _check_labels(figure) == points


def test_labels_are_placed_the_same_every_time() -> None:
    stats = {m: {"psnr": a, "psnr_reflective": b, "warp_ms": c} for m, (a, b, c) in EXAMPLE.items()}
    spots = []
    for _ in range(2):
        figure = speed_accuracy_figure(stats, list(EXAMPLE))
        assert figure is not None
        spots.append([(t.get_gid(), t.xyann) for ax in figure.axes for t in ax.texts])
    assert spots[0] == spots[1]


def _heat_t(row: NDArray[np.uint8]) -> NDArray[np.float64]:
    """For each pixel of a row, the error (as a share of full scale) whose heat colour it is;
    NaN where no heat colour is within 12 levels."""
    palette = heat(np.linspace(0.0, ERROR_FULL_SCALE, 256)).astype(np.float64)
    distance = np.linalg.norm(row[:, None, :].astype(np.float64) - palette[None], axis=-1)
    t = distance.argmin(axis=1) / 255.0
    return np.where(distance.min(axis=1) <= 12, t, np.nan)


def _rgb(data: bytes | Path) -> NDArray[np.uint8]:
    with Image.open(io.BytesIO(data) if isinstance(data, bytes) else data) as image:
        return np.asarray(image.convert("RGB"))


def test_error_maps_carry_their_colour_bar(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "full"), keep=(6,), frames=8)
    page = parse(write_report(run))
    assert SCALE_LABEL in (run / "report.html").read_text()
    shown = {alt: png for alt, png in embedded_by_alt(page).items() if alt.startswith("error ")}
    assert set(shown) == {"error stale", "error full"}
    for alt, png in shown.items():
        picture = _rgb(png)
        written = _rgb(run / "images" / f"frame_00006_{alt.replace(' ', '_')}.png")
        factor = math.ceil(MIN_WIDTH_PX / written.shape[1])  # 16 px wide: enlarged 20 times
        top = written.repeat(factor, 0).repeat(factor, 1)
        assert picture.shape[1] == top.shape[1] and picture.shape[0] > top.shape[0]
        assert np.array_equal(picture[: top.shape[0]], top)  # the map itself, unchanged
        rows = [_heat_t(row) for row in picture[top.shape[0] :]]
        bar = max(rows, key=lambda t: np.unique(t[np.isfinite(t)]).size)  # the most colours
        found = bar[np.isfinite(bar)]
        assert np.unique(found).size > 100  # the heat colours, in 256 steps
        start, end = np.argmax(found < 0.05), len(found) - np.argmax(found[::-1] > 0.95)
        assert end - start > 0.6 * picture.shape[1]  # from no error to full scale, wide
        assert np.all(np.diff(found[start:end]) >= -0.02)  # rising left to right


def test_every_error_map_of_a_real_size_gets_the_bar(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("full",), keep=(0,), frames=2)
    big = heat(np.random.default_rng(1).uniform(0, 0.3, (360, 640)))
    Image.fromarray(big).save(run / "images" / "frame_00000_error_full.png")
    picture = _rgb(embedded_by_alt(parse(write_report(run)))["error full"])
    assert picture.shape[1] == 640 and picture.shape[0] > 360  # not enlarged
    assert np.array_equal(picture[:360], big)


def test_the_colour_bar_text_reads_at_the_width_the_report_shows_it() -> None:
    # The report shows a map 320 px wide: the label's line under the bar must be at least 10 px
    # tall there (it was 5 px), and no text may run off either edge.
    from rwarp.harness.error_maps import error_scale

    strip = error_scale(MIN_WIDTH_PX).astype(np.int32)
    dark = strip.sum(axis=-1) < 3 * 120  # text and tick marks; the bar's colours are not grey
    grey = np.ptp(strip, axis=-1) < 40
    text = dark & grey
    rows = np.flatnonzero(text.any(axis=1))
    lines = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    assert len(lines) >= 2  # the tick numbers, then the label
    assert max(len(line) for line in lines) >= 10
    assert not text[:, 0].any() and not text[:, -1].any()


def test_the_kept_frames_wrap_instead_of_running_off_the_page(tmp_path: Path) -> None:
    methods = ("stale", "diffuse", "full", "full@5", "full@100")
    run = make_run(tmp_path / "run", methods=methods, keep=(1,), frames=4)
    html = write_report(run).read_text()
    assert "class='frames'" in html and "flex-wrap:wrap" in html
    assert "overflow-x" not in html  # nothing to scroll sideways to
    assert html.count("<figure>") == 1 + len(methods)  # the truth and each method
