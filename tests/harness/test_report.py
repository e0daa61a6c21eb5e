"""The harness report, from synthetic run dirs in the schema of docs/report.md (no harness run)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from rwarp.common.progress import progress
from rwarp.harness import charts as drawing
from rwarp.harness.report import main, write_report, write_sweep_report
from rwarp.harness.results import GLASS_COLUMNS, TABLE, load_run
from tests.harness.report_runs import (
    COLUMNS,
    SHOWN,
    assert_valid_png,
    embedded_pngs,
    make_run,
    parse,
)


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
    for m in SHOWN:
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


@pytest.mark.parametrize("glass", [False, True])
def test_summary_table_equals_summary_json(tmp_path: Path, glass: bool) -> None:
    run = make_run(tmp_path / "run", glass=glass)
    summary = json.loads((run / "summary.json").read_text())["methods"]
    rows = parse(write_report(run)).tables["summary"]
    header = [text for _, text in rows[0]]
    # The refractive columns only where a method has a value (a scene with glass), beside
    # the reflective ones.
    assert header == ["method", *[h for k, h, _ in TABLE if glass or k not in GLASS_COLUMNS]]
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
    assert seen == set(SHOWN)


def test_side_by_side_images_of_kept_frames(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=(0, 12))
    page = parse(write_report(run))
    text = (run / "report.html").read_text()
    assert "Frame 0" in text and "Frame 12" in text
    embedded = embedded_pngs(page)
    pictures = [
        run / "images" / f"frame_{k:05d}_{m}.png" for k in (0, 12) for m in ("truth", *SHOWN)
    ]
    for image in pictures:
        assert image.read_bytes() in embedded, image.name
    errors = 2 * len(SHOWN)  # each with its colour bar (test_report_charts.py)
    assert len(embedded) == 4 + len(pictures) + errors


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
    assert [p.name for p in charts] == [
        "accuracy_vs_latency.png", "frame_age_vs_latency.png", "speed_accuracy.png",
    ]  # fmt: skip
    embedded = embedded_pngs(page)
    for chart in charts:
        assert chart.read_bytes() in embedded
    for m in SHOWN:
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
    assert best["psnr"] == max(SHOWN, key=lambda m: summary[m]["psnr"])
    assert best["flicker"] == min(SHOWN, key=lambda m: summary[m]["flicker"])
    assert "warp_ms" not in best  # a cost, not an accuracy: no winner


def test_null_in_summary_is_nan(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", methods=("stale", "full"), keep=())
    text = (run / "summary.json").read_text()
    assert "NaN" in text  # stale has no failed share: the harness writes null for it
    (run / "summary.json").write_text(text.replace("NaN", "null"))
    rows = parse(write_report(run)).tables["summary"]
    stale = {str(a["data-key"]): t for a, t in rows[1][1:]}
    assert rows[1][0][1] == "stale" and stale["failed_share"] == "n/a"


def test_one_configuration_is_one_series(tmp_path: Path) -> None:
    # --steps 5,20,100 beside full: full and full@20 are the same 20-step search, once each
    run = make_run(tmp_path / "run", keep=(3,))
    summary = json.loads((run / "summary.json").read_text())["methods"]
    loaded = load_run(run)
    assert loaded.methods == list(SHOWN)
    assert loaded.stats["full@20"] == summary["full@20"]  # its own numbers, not full's
    assert set(loaded.images[3]) == {"truth", *SHOWN, *(f"error_{m}" for m in SHOWN)}
    rows = parse(write_report(run)).tables["summary"]
    assert [row[0][1] for row in rows[1:]] == list(SHOWN)
    figure = drawing.speed_accuracy_figure(loaded.stats, loaded.methods)
    assert figure is not None
    for ax in figure.axes:
        dots = [c.get_gid() for c in ax.collections]
        assert sorted(dots) == sorted(SHOWN)
        steps_line = [line for line in ax.lines if line.get_label() == "full@N (by steps)"]
        assert [len(line.get_xdata()) for line in steps_line] == [3]  # full@5, full@20, full@100


def test_smoothed_forms_and_unknown_names_are_kept_apart(tmp_path: Path) -> None:
    methods = ("stale", "full+aware", "full+aware@20", "full+aware@5", "mystery")
    run = make_run(tmp_path / "run", methods=methods, keep=())
    assert load_run(run).methods == ["stale", "full+aware", "full+aware@5", "mystery"]


def test_two_reference_forms_follow_their_one_reference_forms(tmp_path: Path) -> None:
    methods = ("full+2ref", "mystery", "full", "stale", "diffuse+2ref", "diffuse", "full@5")
    run = make_run(tmp_path / "run", methods=methods, keep=())
    order = ["stale", "diffuse", "diffuse+2ref", "full", "full+2ref", "full@5", "mystery"]
    assert load_run(run).methods == order


def test_sweep_report_has_a_speed_accuracy_point_per_configuration(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    latencies = (20.0, 100.0)
    methods = ("stale", "diffuse", "full", "full@5", "full@20")
    runs = [
        make_run(tmp_path / f"r{x:g}", latency_ms=x, methods=methods, keep=()) for x in latencies
    ]
    drawn = []
    figure_of = drawing.speed_accuracy_figure

    def keep(*args: object, **kwargs: object) -> object:
        drawn.append(figure_of(*args, **kwargs))  # type: ignore[arg-type]
        return drawn[-1]

    monkeypatch.setattr(drawing, "speed_accuracy_figure", keep)
    page = parse(write_sweep_report(runs, tmp_path / "sweep"))
    chart = tmp_path / "sweep" / "charts" / "speed_accuracy.png"
    assert chart.read_bytes() in embedded_pngs(page)
    expected = {
        f"{m}, {x:g} ms" for m in ("stale", "diffuse", "full@5", "full@20") for x in latencies
    }
    assert len(drawn) == 1
    for ax in drawn[0].axes:
        assert {c.get_gid() for c in ax.collections} == expected
        assert {t.get_gid() for t in ax.texts} == expected
        assert {t.get_text() for t in ax.texts} == {"20 ms", "100 ms"}  # the legend names methods
        colours = {c.get_gid(): tuple(c.get_facecolor()[0]) for c in ax.collections}
        assert colours["full@5, 20 ms"] == colours["full@5, 100 ms"] != colours["stale, 20 ms"]


def test_no_bandwidth_cap_reads_unlimited(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", keep=(), bandwidth_mbps=None)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["network"]["bandwidth_mbps"] is None  # summary.json keeps null
    other = make_run(tmp_path / "capped", keep=(), latency_ms=80.0)
    runs = parse(write_sweep_report([run, other], tmp_path / "sweep")).tables["runs"]
    assert [row[3][1] for row in runs[1:]] == ["unlimited", "100.0"]
    summary["settings"]["render_ms"] = None  # measured: no fixed render time
    (run / "summary.json").write_text(json.dumps(summary))
    tables = parse(write_report(run)).tables
    network, settings = (
        dict((r[0][1], r[1][1]) for r in tables[k]) for k in ("network", "settings")
    )
    assert network["bandwidth_mbps"] == "unlimited" and settings["render_ms"] == "n/a"
    assert not {"None", "null", "NaN"} & {*network.values(), *settings.values()}
