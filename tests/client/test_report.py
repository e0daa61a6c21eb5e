"""The harness report, from synthetic run dirs in the schema of docs/report.md (no harness run)."""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import re
from collections.abc import Sequence
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from client.harness.report import main, progress, write_report, write_sweep_report
from client.harness.results import TABLE, nanmean, nanmedian

ALL_METHODS = (
    "stale", "diffuse", "full", "full@5", "full@20", "full@100", "full+aware", "full+aware+restore",
)  # fmt: skip
COLUMNS = (
    "frame", "time_s", "method", "reference_seq", "frame_age_ms", "apparent_age_ms", "psnr",
    "psnr_reflective", "ssim", "ssim_reflective", "flip", "coverage", "failed_share",
    "mean_steps", "flicker", "warp_ms", "splat_ms", "blend_ms",
)  # fmt: skip
MEDIANS = ("warp_ms", "frame_age_ms", "apparent_age_ms")
PSNR = {
    "stale": 17.0,
    "diffuse": 24.0,
    "full": 30.0,
    "full+aware": 29.8,
    "full+aware+restore": 30.1,
}
WARP_MS = {"stale": 0.05, "diffuse": 1.2, "full": 4.0, "full+aware": 4.3, "full+aware+restore": 4.6}


def _method_row(
    method: str, k: int, latency_ms: float, rng: np.random.Generator
) -> dict[str, float]:
    steps = int(method.split("@")[1]) if "@" in method else 40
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
) -> Path:
    """A run dir as the harness writes it: frames.csv, summary.json from it, images/."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, object]] = []
    for k in range(frames):
        for m in methods:
            values = _method_row(m, k, latency_ms, rng)
            if all_nan:
                values = dict.fromkeys(values, math.nan)
            rows.append(
                {"frame": k, "time_s": k / 60, "method": m, "reference_seq": k // 3, **values}
            )
    with (root / "frames.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    stats = {}
    for m in methods:
        own = [r for r in rows if r["method"] == m]
        stats[m] = {}
        for key, _, _ in TABLE:
            column = np.array([float(r[key]) for r in own])  # type: ignore[arg-type]
            stats[m][key] = nanmedian(column) if key in MEDIANS else nanmean(column)
    summary = {
        "settings": {"display_hz": 60, "width": 64, "height": 36, "frames": frames},
        "network": {"latency_ms": latency_ms, "jitter_ms": 5.0, "bandwidth_mbps": 100, "loss": 0},
        "scene": "thesis",
        "path": "orbit",
        "methods": stats,
        "server": {"render_ms": 30.0, "encode_ms": 5.0, "bytes_per_frame": 120000},
    }
    (root / "summary.json").write_text(json.dumps(summary, indent=1))
    images = root / "images"
    images.mkdir(exist_ok=True)
    for k in keep:
        for name in ("truth", *[n for m in methods for n in (m, f"error_{m}")]):
            shade = int(rng.integers(0, 255))
            Image.new("RGB", (16, 9), (shade, 80, 160)).save(images / f"frame_{k:05d}_{name}.png")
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


def assert_valid_png(data: bytes) -> None:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    with Image.open(io.BytesIO(data)) as image:
        image.verify()


def test_report_is_self_contained_and_complete(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run")
    html_path = write_report(run)
    assert html_path == run / "report.html"
    text = html_path.read_text(encoding="utf-8")
    page = parse(html_path)
    for _tag, attrs in page.tags:
        for key in ("src", "href"):
            value = attrs.get(key)
            assert value is None or value.startswith("data:"), (key, value)
    assert "<script" not in text and "<link" not in text and "url(" not in text
    for m in ALL_METHODS:
        assert f"data-method='{m}'" in text or f'data-method="{m}"' in text, m
    charts = sorted((run / "charts").glob("*.png"))
    assert [p.name for p in charts] == [
        "accuracy_over_time.png", "coverage_vs_steps.png", "flicker.png", "speed_accuracy.png",
    ]  # fmt: skip
    embedded = embedded_pngs(page)
    for chart in charts:
        assert_valid_png(chart.read_bytes())
        assert chart.read_bytes() in embedded, chart.name
    assert "Not drawn" not in text
    explained = [a for t, a in page.tags if t == "p" and a.get("class") == "explain"]
    assert len(explained) >= len(charts) + 2  # every chart, the table, the images
    for section in ("Run settings and network", "Summary per method", "Side by side"):
        assert section in text


def test_summary_table_equals_summary_json(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run")
    summary = json.loads((run / "summary.json").read_text())["methods"]
    rows = parse(write_report(run)).tables["summary"]
    header = [text for _, text in rows[0]]
    assert header == ["method", *[h for _, h, _ in TABLE]]
    decimals = {k: d for k, _, d in TABLE}
    seen = set()
    for row in rows[1:]:
        method = row[0][1]
        seen.add(method)
        for attrs, text in row[1:]:
            key = str(attrs["data-key"])
            expected = summary[method][key]
            exact = float(str(attrs["data-value"]))
            if math.isnan(expected):
                assert math.isnan(exact) and text == "n/a", (method, key)
            else:
                assert exact == expected, (method, key)
                assert float(text) == pytest.approx(expected, abs=0.51 * 10 ** -decimals[key])
    assert seen == set(ALL_METHODS)


def test_side_by_side_images_of_kept_frames(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=(0, 12))
    page = parse(write_report(run))
    text = (run / "report.html").read_text()
    assert "Frame 0" in text and "Frame 12" in text
    embedded = embedded_pngs(page)
    images = sorted((run / "images").glob("*.png"))
    for image in images:
        assert image.read_bytes() in embedded, image.name
    assert len(embedded) == 4 + len(images)


def test_missing_methods_images_and_nan(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "full"), keep=(), all_nan=True)
    (run / "images").rmdir()
    text = write_report(run).read_text()
    assert "No kept frames" in text
    assert "Not drawn: the run has no full@N methods" in text
    assert "n/a" in text
    names = {p.name for p in (run / "charts").glob("*.png")}
    assert names == {"accuracy_over_time.png", "flicker.png"}  # no warp times: no speed chart


def test_a_rewritten_report_drops_charts_it_no_longer_draws(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=())
    write_report(run)
    assert (run / "charts" / "coverage_vs_steps.png").is_file()
    make_run(run, methods=("stale", "diffuse", "full"), keep=())
    write_report(run)
    assert not (run / "charts" / "coverage_vs_steps.png").exists()
    assert len(list((run / "charts").glob("*.png"))) == 3


def test_progress_closes_its_bar_when_left_early(capsys: pytest.CaptureFixture[str]) -> None:
    items = progress(range(100), label="early", force=True)
    assert next(items) == 0
    items.close()
    out, err = capsys.readouterr()
    assert out == "" and "early" in err


def test_methods_missing_from_summary_are_computed(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "diffuse", "full"))
    summary = json.loads((run / "summary.json").read_text())
    del summary["methods"]["diffuse"]
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "images" / "frame_00000_truth.png").write_bytes(b"not a png")
    rows = parse(write_report(run)).tables["summary"]
    assert [r[0][1] for r in rows[1:]] == ["stale", "diffuse *", "full"]


def test_sweep_report_orders_latencies(tmp_path: Path) -> None:
    latencies = (100.0, 20.0, 50.0)
    runs = [make_run(tmp_path / f"run{x:g}", latency_ms=x, keep=()) for x in latencies]
    html_path = write_sweep_report(runs, tmp_path / "sweep")
    assert html_path == tmp_path / "sweep" / "report.html"
    page = parse(html_path)
    order = [float(row[0][1]) for row in page.tables["sweep"][1:]]
    assert order == sorted(order) and set(order) == set(latencies)
    assert [row[0][1] for row in page.tables["runs"][1:]] == ["run20", "run50", "run100"]
    charts = sorted((tmp_path / "sweep" / "charts").glob("*.png"))
    assert [p.name for p in charts] == ["accuracy_vs_latency.png", "frame_age_vs_latency.png"]
    embedded = embedded_pngs(page)
    for chart in charts:
        assert chart.read_bytes() in embedded
    for m in ALL_METHODS:
        assert m in html_path.read_text()
    assert "href=" not in html_path.read_text()  # no run has its own report yet


def test_sweep_report_links_each_runs_report(tmp_path: Path) -> None:
    runs = [make_run(tmp_path / "runs" / f"r{x}", latency_ms=x, keep=()) for x in (10, 30)]
    for run in runs:
        write_report(run)
    page = (write_sweep_report(runs, tmp_path / "sweep")).read_text()
    links = re.findall(r"href='([^']+)'", page)
    assert links == ["../runs/r10/report.html", "../runs/r30/report.html"]
    for link in links:
        assert ((tmp_path / "sweep") / link).resolve().is_file()
    with pytest.raises(ValueError, match="given twice"):
        write_sweep_report([runs[0], runs[1], runs[0].parent / "." / runs[0].name], tmp_path / "s2")
    assert not (tmp_path / "s2").exists()


def test_sweep_needs_latency_and_runs(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=())
    summary = json.loads((run / "summary.json").read_text())
    del summary["network"]["latency_ms"]
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ValueError, match=r"summary\.json: network\.latency_ms"):
        write_sweep_report([run], tmp_path / "sweep")
    with pytest.raises(ValueError, match="no run dirs"):
        write_sweep_report([], tmp_path / "sweep")


def _rewrite(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new, 1))


MALFORMED = {
    "no dir": (lambda r: None, "not a directory"),
    "no summary": (lambda r: (r / "summary.json").unlink(), r"summary\.json: missing"),
    "bad json": (lambda r: (r / "summary.json").write_text("{"), r"summary\.json: not valid JSON"),
    "not object": (lambda r: (r / "summary.json").write_text("[]"), "expected a JSON object"),
    "no methods": (
        lambda r: (r / "summary.json").write_text('{"methods": []}'),
        r"summary\.json: 'methods' must be",
    ),
    "bad stat": (
        lambda r: (r / "summary.json").write_text('{"methods": {"full": {"psnr": "high"}}}'),
        r"summary\.json: methods\.full\.psnr: expected a number",
    ),
    "no frames": (lambda r: (r / "frames.csv").unlink(), r"frames\.csv: missing"),
    "empty frames": (lambda r: (r / "frames.csv").write_text(""), r"frames\.csv: empty"),
    "header only": (
        lambda r: (r / "frames.csv").write_text(",".join(COLUMNS) + "\n"),
        r"frames\.csv: no rows",
    ),
    "no column": (
        lambda r: _rewrite(r / "frames.csv", "time_s,method", "t,method"),
        r"frames\.csv: missing column\(s\) time_s",
    ),
    "bad value": (
        lambda r: _rewrite(r / "frames.csv", "\n0,0.0,stale,", "\nzero,0.0,stale,"),
        r"frames\.csv: line 2: column frame is not a number: 'zero'",
    ),
    "binary": (
        lambda r: (r / "frames.csv").write_bytes(b"\xff\xfe\x00garbage"),
        r"frames\.csv: not a readable CSV",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_run_dir_is_a_one_line_value_error(tmp_path: Path, case: str) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "full"), frames=3, keep=())
    damage, message = MALFORMED[case]
    if case == "no dir":
        run = tmp_path / "nowhere"
    else:
        damage(run)
    with pytest.raises(ValueError, match=message) as info:
        write_report(run)
    assert "\n" not in str(info.value)
    assert not (run / "report.html").exists()


def test_main_writes_reports_and_reports_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = [make_run(tmp_path / f"r{x}", latency_ms=x, keep=(), frames=4) for x in (10, 30)]
    assert main([str(r) for r in runs]) == 0
    assert capsys.readouterr().out.split() == [str(r / "report.html") for r in runs]
    assert main(["--sweep", str(tmp_path / "s"), *map(str, runs)]) == 0
    assert (tmp_path / "s" / "report.html").is_file()
    capsys.readouterr()
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not a directory" in err
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    assert main(["--sweep", str(taken), *map(str, runs)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(taken) in err and err.count("\n") == 1
    assert taken.read_text() == "keep me"


@pytest.mark.parametrize("force", [False, True])
def test_progress_writes_only_to_stderr(capsys: pytest.CaptureFixture[str], force: bool) -> None:
    assert list(progress(range(50), label="score", force=force)) == list(range(50))
    out, err = capsys.readouterr()
    assert out == ""
    assert "score" in err
    if not force:  # plain lines: about every 10 %, then done
        lines = err.strip().splitlines()
        assert 9 <= len(lines) <= 11 and lines[-1].startswith("score: done, 50 in")
        assert lines[0].startswith("score: 5/50 (10%)")


def test_progress_without_total(capsys: pytest.CaptureFixture[str]) -> None:
    assert sum(progress(iter(range(120)))) == sum(range(120))
    out, err = capsys.readouterr()
    assert out == ""
    counts = [line.split()[0] for line in err.splitlines()]
    assert counts == ["1", "2", "5", "10", "20", "50", "100", "done,"]


def test_best_accuracy_values_are_marked(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=())
    summary = json.loads((run / "summary.json").read_text())["methods"]
    rows = parse(write_report(run)).tables["summary"]
    best = {
        str(attrs["data-key"]): row[0][1]
        for row in rows[1:]
        for attrs, _ in row[1:]
        if "best" in str(attrs.get("class"))
    }
    assert best["psnr"] == max(summary, key=lambda m: summary[m]["psnr"])
    assert best["flicker"] == min(summary, key=lambda m: summary[m]["flicker"])
    assert "warp_ms" not in best  # a cost, not an accuracy: no winner


def test_null_in_summary_is_nan(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "full"), keep=())
    text = (run / "summary.json").read_text()
    assert "NaN" in text  # stale has no failed share: the harness writes null for it
    (run / "summary.json").write_text(text.replace("NaN", "null"))
    rows = parse(write_report(run)).tables["summary"]
    stale = {str(a["data-key"]): t for a, t in rows[1][1:]}
    assert rows[1][0][1] == "stale" and stale["failed_share"] == "n/a"
