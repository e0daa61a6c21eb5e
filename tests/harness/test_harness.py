"""rwarp harness: repeatable runs against a real server, the outputs, the options.

The event simulation it runs on: tests/harness/test_events.py."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
import pytest

from rwarp.cli import build_parser, main
from rwarp.client.camera_path import OrbitPath
from rwarp.client.display import ClientOptions
from rwarp.client.warp import WarpSettings
from rwarp.common.camera import normalize
from rwarp.harness.command import DEFAULT_METHODS
from rwarp.harness.defaults import HARNESS_SESSION
from rwarp.harness.errors import HarnessError
from rwarp.harness.events import Reference, shown_reference
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.paths import harness_path
from rwarp.harness.run import run_harness
from rwarp.harness.scoring import (
    CSV_COLUMNS,
    MEAN_KEYS,
    MEDIAN_KEYS,
    TIMING_COLUMNS,
    parse_methods,
)
from rwarp.harness.server import LocalServer
from rwarp.harness.settings import HarnessSettings
from tests.servers import free_port

HZ = 60.0
SUMMARY_KEYS = {"settings", "network", "scene", "path", "methods", "server"}


@pytest.fixture(scope="module")
def server_url() -> Iterator[str]:
    with LocalServer() as server:
        yield server.url


def settings(url: str, **changes: object) -> HarnessSettings:
    methods = str(changes.pop("methods", "stale,diffuse,full"))
    values: dict[str, object] = {
        "methods": tuple(parse_methods(methods)),
        "session": replace(HARNESS_SESSION, width=96, height=54),
        "seconds": 0.4,
        "render_ms": 20.0,
        "server": url,
        **changes,
    }
    return HarnessSettings(**values)  # type: ignore[arg-type]


def rows(out: Path) -> list[dict[str, str]]:
    with (out / "frames.csv").open(newline="") as file:
        return list(csv.DictReader(file))


def run(
    ctx: moderngl.Context, url: str, out: Path, network: NetworkProfile, **changes: object
) -> dict[str, Any]:
    return run_harness(settings(url, **changes), network, out, ctx)


def test_methods_parse_to_warp_settings_and_smoothing() -> None:
    methods = {m.name: m for m in parse_methods("stale,full+aware+restore,full+thesis", "5,100")}
    assert methods["stale"].settings.method == "stale"
    assert methods["full+aware+restore"].smoothing == "aware"
    assert methods["full+aware+restore"].settings.restore_detail
    assert not methods["full+thesis"].settings.restore_detail
    assert methods["full@5"].settings.steps == 5 and methods["full@100"].smoothing == "off"
    two = {m.name: m for m in parse_methods("diffuse+2ref,full+aware+restore+2ref,full+2ref@5")}
    assert two["diffuse+2ref"].settings == WarpSettings("diffuse", references=2)
    assert two["full+aware+restore+2ref"].smoothing == "aware"
    assert two["full+aware+restore+2ref"].settings.references == 2
    assert two["full+2ref@5"].settings.steps == 5
    assert methods["full+thesis"].settings.references == 1
    predicted = {m.name: m for m in parse_methods("stale+predict,full+aware+2ref+predict,full")}
    assert predicted["stale+predict"].predict and not predicted["full"].predict
    assert predicted["full+aware+2ref+predict"].settings.references == 2
    assert predicted["full+aware+2ref+predict"].smoothing == "aware"
    bounded = {m.name: m for m in parse_methods("full+bounded@2,full+aware+restore+bounded+2ref")}
    assert (
        bounded["full+bounded@2"].settings == WarpSettings(steps=2, restore_detail=False).guarded()
    )
    assert bounded["full+bounded@2"].settings.edge_fallback
    assert bounded["full+aware+restore+bounded+2ref"].settings.max_travel > 0
    assert methods["full+thesis"].settings.edge_fallback  # the default's guard
    assert methods["full+thesis"].settings.max_travel == 0.0  # the bound: only with +bounded
    plain = parse_methods("full,full+bounded", edge_fallback=False)
    assert not plain[0].settings.edge_fallback and plain[1].settings.edge_fallback
    bad_names = ("bogus", "stale@3", "full+restore", "full@x", "full@5000", "stale+2ref")
    more_bad = ("full+2ref+aware", "2ref", "full+predict+2ref", "predict", "full+2ref+bounded")
    for bad in (*bad_names, *more_bad, "diffuse+bounded", "full+bounded+aware"):
        with pytest.raises(ValueError):
            parse_methods(bad)
    assert not any(m.settings.early_exit for m in methods.values())  # WarpSettings' default
    early = parse_methods("full,full+aware", "5", early_exit=True)
    assert [m.settings.early_exit for m in early] == [True, True, True]


def test_two_runs_with_the_same_settings_write_the_same_frames(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    network = NetworkProfile(latency_ms=30.0, jitter_ms=10.0, loss=0.1, seed=7)
    first, second = tmp_path / "a", tmp_path / "b"
    run(ctx, server_url, first, network)
    run(ctx, server_url, second, network)

    def untimed(out: Path) -> list[list[str]]:
        return [[row[c] for c in CSV_COLUMNS if c not in TIMING_COLUMNS] for row in rows(out)]

    assert untimed(first) == untimed(second)
    assert len(rows(first)) == 3 * 24


def test_frames_show_the_newest_arrived_reference(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    network = NetworkProfile(latency_ms=45.0, jitter_ms=15.0, loss=0.15, seed=2)
    run(ctx, server_url, tmp_path, network, methods="full")
    # The run's schedule (references.csv, what the simulation decided): check each row
    # against the rules.
    with (tmp_path / "references.csv").open() as file:
        references = [
            Reference(
                int(r["index"]),
                int(r["camera_frame"]),
                float(r["start_s"]),
                float(r["sent_s"]),
                float(r["arrival_s"]) if r["arrival_s"] else None,
                int(r["bytes"]),
            )
            for r in csv.DictReader(file)
        ]
    for row in rows(tmp_path):
        frame = int(row["frame"])
        expected = shown_reference(references, frame / HZ).camera_frame
        assert int(row["reference_seq"]) == expected
        assert float(row["frame_age_ms"]) == pytest.approx(1e3 * (frame - expected) / HZ, abs=1e-3)


def test_frame_age_grows_with_latency_while_full_beats_stale(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    near = run(ctx, server_url, tmp_path / "near", NetworkProfile(latency_ms=10.0))
    far = run(ctx, server_url, tmp_path / "far", NetworkProfile(latency_ms=120.0))
    assert far["methods"]["full"]["frame_age_ms"] > near["methods"]["full"]["frame_age_ms"] + 100
    full, stale = far["methods"]["full"], far["methods"]["stale"]
    assert full["psnr_reflective"] > stale["psnr_reflective"]
    # At 10 ms the shown reference barely differs from the display camera, and at 96x54 the
    # search's 0.03 rad acceptance is ~1.5 px of reflection: full is only about as good.
    full, stale = near["methods"]["full"], near["methods"]["stale"]
    assert full["psnr_reflective"] > stale["psnr_reflective"] - 1.5
    stale_drop = near["methods"]["stale"]["psnr"] - far["methods"]["stale"]["psnr"]
    assert stale_drop > 0.5  # the staler the reference, the worse it looks
    # What the user sees: the stale image looks exactly as old as its reference; the full
    # warp looks (nearly) current however far the reference lags.
    frames = [r for r in rows(tmp_path / "far") if int(r["frame"]) >= 20]
    for row in frames:
        if row["method"] == "stale":
            assert float(row["apparent_age_ms"]) == pytest.approx(float(row["frame_age_ms"]))
    stale_age = far["methods"]["stale"]["apparent_age_ms"]
    assert stale_age == pytest.approx(far["methods"]["stale"]["frame_age_ms"])
    # Measured at 96x54: stale 250 ms, full 33 ms (a coarse warp's error hardly differs from
    # the truths of the last few frames, so the best match lands a frame or two back).
    assert far["methods"]["full"]["apparent_age_ms"] < 0.25 * stale_age


def test_summary_has_every_method_and_the_schema(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    methods = "stale,diffuse,full,full+thesis,full+aware,full+aware+restore,full@5"
    run(ctx, server_url, tmp_path, NetworkProfile(), methods=methods, seconds=0.1)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS
    assert list(summary["methods"]) == methods.split(",")
    for entry in summary["methods"].values():
        assert set(entry) == set(MEAN_KEYS) | set(MEDIAN_KEYS)
    assert {"render_ms", "encode_ms", "bytes_per_frame"} <= set(summary["server"])
    assert summary["network"]["latency_ms"] == 50.0
    assert {row["method"] for row in rows(tmp_path)} == set(methods.split(","))
    # Means and medians over the frames after the start-up frame 0 (exact, at age 0).
    full = [row for row in rows(tmp_path) if row["method"] == "full"]
    assert full[0]["frame"] == "0" and len(full) == 6
    later = [row for row in full if row["frame"] != "0"]
    for key, reduce in (("psnr", np.mean), ("ssim_reflective", np.mean), ("warp_ms", np.median)):
        expected = float(reduce([float(row[key]) for row in later]))
        assert summary["methods"]["full"][key] == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert summary["methods"]["full"]["frame_age_ms"] > 0.0  # frame 0's age 0 is left out
    assert summary["methods"]["full"]["psnr_refractive"] is None  # NaN: no glass in thesis


def test_refractive_scores_are_taken_on_the_glass_pixels(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    summary = run(ctx, server_url, tmp_path, NetworkProfile(), scene="glass", seconds=0.2)
    table = summary["methods"]
    for method in ("stale", "diffuse", "full"):
        assert (
            math.isfinite(table[method]["psnr_refractive"]) and table[method]["ssim_refractive"] > 0
        )
    # The refractive pixels are a part of the image: their score is their own.
    assert table["full"]["psnr_refractive"] != table["full"]["psnr"]
    first = next(row for row in rows(tmp_path) if row["method"] == "full")
    # Frame 0 is the reference's own view (lossy: sent before any acknowledgement; its
    # colours' codes at crf 20, about 44 dB): far above the moved views' (below 30 dB).
    assert float(first["psnr_refractive"]) > 35.0


def test_cli_writes_csv_summary_and_kept_images(
    gl_context: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    args = ["harness", "--width", "96", "--height", "54", "--seconds", "0.1", "--render-ms", "15"]
    args += ["--latency-ms", "20", "--keep-frames", "0,3", "--server", server_url]
    try:
        assert main([*args, "--out", str(out)]) == 0
    finally:  # the command made (and released) its own context current: restore the tests'
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    assert rows(out)[0].keys() == set(CSV_COLUMNS)
    assert list(rows(out)[0]) == list(CSV_COLUMNS)
    names = {p.name for p in (out / "images").iterdir()}
    for method in DEFAULT_METHODS.split(","):
        assert {f"frame_00003_{method}.png", f"frame_00003_error_{method}.png"} <= names
    assert "frame_00000_truth.png" in names
    assert (out / "report.html").is_file()
    assert json.loads((out / "summary.json").read_text())["server"]["render_ms"] > 0
    # A second run into the same folder keeps none of the first run's images.
    args[args.index("0,3")] = "1"
    try:
        assert main([*args, "--no-report", "--out", str(out)]) == 0
    finally:
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    assert {p.name.split("_")[1] for p in (out / "images").iterdir()} == {"00001"}


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (["--methods", "full@many"], "full@many"),
        (["--loss", "2"], "--loss"),
        (["--jitter-ms", "-1"], "--jitter-ms"),
        (["--display-hz", "inf"], "--display-hz"),
        (["--seconds", "nan"], "--seconds"),
        (["--seconds", "1e300"], "at most"),
        (["--render-ms", "inf"], "--render-ms"),
        (["--width", "4"], "--width must be in 16..4096, got 4"),
        (["--seconds", "0.5", "--display-hz", "10", "--keep-frames", "2,5"], "0..4"),
    ],
)
def test_cli_errors_are_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, options: list[str], named: str
) -> None:
    assert main(["harness", "--out", str(tmp_path / "out"), *options]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and named in lines[0]
    assert not (tmp_path / "out").exists()


def test_a_server_that_is_not_there_is_said_in_one_line_within_the_connect_timeout(
    tmp_path: Path,
) -> None:
    url = f"ws://127.0.0.1:{free_port()}/ws"
    command = [sys.executable, "-m", "rwarp", "harness", "--server", url, "--no-flip"]
    result = subprocess.run(
        [*command, "--seconds", "0.2", "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.startswith(f"rwarp harness: error: --server: no server at {url}: ")
    assert result.stderr.count("\n") == 1 and "connection refused" in result.stderr
    # ... which the receiver's connect timeout says (not the 60 s reference timeout's text).


def test_realtime_runs_through_the_delay_proxy(
    ctx: moderngl.Context, server_url: str, tmp_path: Path
) -> None:
    network = NetworkProfile(latency_ms=60.0)
    summary = run(ctx, server_url, tmp_path, network, realtime=True, render_ms=None, seconds=0.3)
    table = rows(tmp_path)
    assert len(table) == 3 * 18
    shown = [int(row["reference_seq"]) for row in table if row["method"] == "full"]
    assert shown == sorted(shown) and shown[-1] > 0  # newer references arrived on the way
    assert summary["methods"]["full"]["frame_age_ms"] >= 120.0  # at least the round trip
    with pytest.raises(HarnessError, match=r"^realtime: smoothed methods") as error:
        run(ctx, server_url, tmp_path, network, realtime=True, methods="full+aware")
    assert error.value.option_text().startswith("--realtime: smoothed methods")
    # Predicted and not: two streams.
    with pytest.raises(HarnessError, match=r"^realtime runs one stream"):
        run(
            ctx,
            server_url,
            tmp_path,
            network,
            realtime=True,
            predict=False,
            methods="full,full+predict",
        )


def test_prediction_is_the_default_and_can_be_turned_off() -> None:
    parser = build_parser()
    assert parser.parse_args(["harness", "--out", "x"]).predict
    assert not parser.parse_args(["harness", "--out", "x", "--no-predict"]).predict
    assert (
        parser.parse_args(["view"]).predict
        and not parser.parse_args(["view", "--no-predict"]).predict
    )
    assert (
        HarnessSettings(methods=()).predict
        and ClientOptions(start=HarnessSettings(methods=()).start_camera()).predict
    )
    off = HarnessSettings(methods=tuple(parse_methods("full,full+predict")), predict=False)
    assert [off.mode_of(m) for m in off.methods] == [("off", False), ("off", True)]


def test_shake_path_swings_the_view_fast_about_a_fixed_eye() -> None:
    start = HarnessSettings(methods=()).start_camera()
    path = harness_path("shake", start)
    assert np.allclose(path.at(0.0).view(), start.view())
    peak = path.at(0.1)  # a quarter period: the full amplitude
    forward = [normalize((c.target - c.eye) * [1.0, 0.0, 1.0]) for c in (start, peak)]  # yaw
    assert np.degrees(np.arccos(np.clip(forward[0] @ forward[1], -1, 1))) == pytest.approx(8.0)
    assert np.allclose(peak.eye, start.eye)
    assert isinstance(harness_path("orbit", start), OrbitPath)
