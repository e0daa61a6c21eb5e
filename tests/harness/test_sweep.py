"""``rwarp harness --latency-ms A,B,...``: one run dir per latency, the sweep report, errors."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
import pytest
from PIL import Image

from rwarp.cli import main
from rwarp.common.cli import UserError
from rwarp.harness.command import parse_latencies
from rwarp.harness.sweep import latency_dir_name
from tests.harness.report_runs import embedded_by_alt, embedded_pngs, parse

HZ = 60.0
NEAR_MS, FAR_MS = 10.0, 80.0
# 36 frames at 60 Hz: the start-up transient (the first reference shown until the first
# round trip is over, 12 frames at 80 ms) stays under half, so the median frame age is the
# steady one.
TINY = ("--width", "64", "--height", "36", "--seconds", "0.6", "--render-ms", "15")


def harness(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rwarp", "harness", *TINY, *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def summary(run_dir: Path) -> dict[str, Any]:
    document: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return document


@pytest.fixture(scope="module")
def sweep(
    gl_context: moderngl.Context, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("sweep")
    # --steps 20 beside full: the same configuration twice, as a user may ask for it
    methods = ("--methods", "stale,full", "--steps", "20", "--keep-frames", "12")
    result = harness("--latency-ms", "10,80", *methods, "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out, result


def test_one_run_dir_per_latency_with_its_own_report(
    sweep: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, result = sweep
    for latency in (NEAR_MS, FAR_MS):
        run_dir = out / f"latency_{latency:.0f}ms"
        assert summary(run_dir)["network"]["latency_ms"] == latency
        # `full` and `full@20` are one configuration: warped and scored once, as full@20.
        assert list(summary(run_dir)["methods"]) == ["stale", "full@20"]
        assert (run_dir / "frames.csv").is_file() and (run_dir / "report.html").is_file()
    lines = result.stderr.splitlines()
    assert "sweep: latency 10 ms (1/2)" in lines and "sweep: latency 80 ms (2/2)" in lines
    assert lines[-1] == f"harness: report {out / 'report.html'}"


def test_the_sweep_report_covers_both_latencies(
    sweep: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, _ = sweep
    page = (out / "report.html").read_text()
    for latency in (NEAR_MS, FAR_MS):
        assert f"data-latency='{latency!r}'" in page
        assert latency_dir_name(latency) in page
    charts = {path.name for path in (out / "charts").iterdir()}
    assert charts == {"accuracy_vs_latency.png", "frame_age_vs_latency.png", "speed_accuracy.png"}
    assert (out / "charts" / "speed_accuracy.png").read_bytes() in embedded_pngs(
        parse(out / "report.html")
    )


def test_full_and_full_at_20_are_shown_once(
    sweep: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, _ = sweep
    rows = parse(out / "report.html").tables["sweep"][1:]
    assert [row[1][1] for row in rows] == ["stale", "full@20"] * 2
    for latency in (NEAR_MS, FAR_MS):
        run_dir = out / latency_dir_name(latency)
        table = parse(run_dir / "report.html").tables["summary"]
        assert [row[0][1] for row in table[1:]] == ["stale", "full@20"]


def test_the_error_maps_shown_have_their_colour_bar(
    sweep: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, _ = sweep
    run_dir = out / latency_dir_name(FAR_MS)
    shown = embedded_by_alt(parse(run_dir / "report.html"))
    for method in ("stale", "full@20"):
        with Image.open(run_dir / "images" / f"frame_00012_error_{method}.png") as image:
            written = np.asarray(image.convert("RGB"))
        with Image.open(io.BytesIO(shown[f"error {method}"])) as image:
            picture = np.asarray(image.convert("RGB"))
        assert written.shape == (36, 64, 3)  # the run's size, enlarged 5 times in the report
        top = written.repeat(5, 0).repeat(5, 1)
        assert picture.shape[1] == 320 and picture.shape[0] > top.shape[0] + 20
        assert np.array_equal(picture[: top.shape[0]], top)
        assert not np.array_equal(picture[top.shape[0] :], 255)  # a bar, not a white margin


def test_frame_age_grows_by_the_added_round_trip(
    sweep: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, _ = sweep
    near = summary(out / latency_dir_name(NEAR_MS))["methods"]["stale"]["frame_age_ms"]
    far = summary(out / latency_dir_name(FAR_MS))["methods"]["stale"]["frame_age_ms"]
    added_round_trip_ms = 2 * (FAR_MS - NEAR_MS)
    display_frame_ms = 1e3 / HZ
    assert far - near >= added_round_trip_ms - display_frame_ms
    assert far - near <= added_round_trip_ms + display_frame_ms


def test_no_report_skips_the_sweep_report_too(gl_context: moderngl.Context, tmp_path: Path) -> None:
    options = ("--latency-ms", "0,12.5", "--methods", "stale", "--no-report", "--no-flip")
    result = harness(*options, "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert sorted(path.name for path in tmp_path.iterdir()) == ["latency_0ms", "latency_12.5ms"]
    assert summary(tmp_path / "latency_12.5ms")["network"]["latency_ms"] == 12.5
    assert not list(tmp_path.rglob("report.html"))


def test_latency_lists_parse() -> None:
    assert parse_latencies("50") == (50.0,)
    assert parse_latencies("10, 12.5,150") == (10.0, 12.5, 150.0)
    assert [latency_dir_name(x) for x in (10.0, 12.5, 0.0)] == [
        "latency_10ms",
        "latency_12.5ms",
        "latency_0ms",
    ]


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("", "''"),
        ("10,,50", "'10,,50'"),
        ("10,", "'10,'"),
        ("10,fast", "'fast'"),
        ("10,-5", "'-5'"),
        ("nan", "'nan'"),
        ("10,50,10.0", "'10.0'"),
    ],
)
def test_bad_latency_lists_name_the_option_and_the_text(text: str, named: str) -> None:
    with pytest.raises(UserError) as error:
        parse_latencies(text)
    message = str(error.value)
    assert message.startswith("--latency-ms: ") and named in message
    assert "\n" not in message


def test_bad_lists_exit_2_with_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["harness", "--out", str(tmp_path), "--latency-ms", "10,x"]) == 2
    assert main(["harness", "--out", str(tmp_path), "--latency-ms=-5,10"]) == 2
    suite = ["harness", "--suite", "stability", "--quick", "--latency-ms", "10,50"]
    assert main([*suite, "--out", str(tmp_path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3
    assert all(line.startswith("rwarp harness: error: --latency-ms") for line in lines)
    assert "--suite" in lines[2]
    assert not list(tmp_path.iterdir())


def test_a_scene_file_of_ones_own_is_scored(tmp_path: Path) -> None:
    scene = tmp_path / "ball.json"
    scene.write_text(
        '{"camera": {"eye": [0, 1.5, 5], "target": [0, 1, 0]}, "objects": ['
        '{"type": "sphere", "center": [0, 1, 0], "radius": 1,'
        ' "material": {"albedo": [0.8, 0.3, 0.2], "reflectivity": 0.5}},'
        '{"type": "quad", "corner": [-5, 0, 5], "edge_u": [10, 0, 0], "edge_v": [0, 0, -10]}]}'
    )
    out = tmp_path / "run"
    result = harness("--scene", str(scene), "--methods", "stale,full", "--out", str(out))
    assert result.returncode == 0, result.stderr
    report = summary(out)
    assert report["settings"]["scene"] == str(scene)
    assert math.isfinite(report["methods"]["full"]["psnr"])
    # A file whose name a server could not offer is refused in one line.
    bad = tmp_path / "my ball.json"
    bad.write_text(scene.read_text())
    result = harness("--scene", str(bad), "--out", str(tmp_path / "bad"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "rename the file" in result.stderr
