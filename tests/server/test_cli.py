"""`rwarp render` end to end, and one-line errors for bad input."""

from __future__ import annotations

import importlib.metadata
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rwarp.common.layers import load_npz


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rwarp", *args], capture_output=True, text=True, timeout=120
    )


def picture(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image)


def test_render_writes_layers_pictures_and_report(tmp_path: Path) -> None:
    # A subprocess, not main(): the command creates its own GL context, which would become
    # current in this process and leave the tests' shared context behind.
    out = tmp_path / "frame"
    result = run_cli(
        "render",
        "--scene",
        "thesis",
        "--width",
        "64",
        "--height",
        "36",
        "--eye",
        "0,4,8",
        "--fov",
        "55",
        "--smooth-normals",
        "aware",
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    layers = load_npz(out / "layers.npz")
    assert (layers.height, layers.width) == (36, 64)
    np.testing.assert_allclose(layers.eye, [0.0, 4.0, 8.0])
    assert layers.proj[1, 1] == pytest.approx(1.0 / np.tan(np.radians(55.0) / 2.0))
    assert layers.smooth_normals == "aware"
    final_png = picture(out / "final.png")
    np.testing.assert_array_equal(final_png, np.round(np.clip(layers.final, 0, 1) * 255))
    for name in ("normal", "object_id", "reflected_position", "background"):
        assert picture(out / f"{name}.png").shape == (36, 64, 3)
    report = json.loads((out / "render.json").read_text())
    assert report["scene"] == "thesis" and report["timings_ms"]["total"] > 0
    timings = report["timings_ms"]
    assert set(timings) == {"primary", "smoothing", "reflection", "readback", "total"}
    assert timings["reflection"] > 0 and timings["smoothing"] > 0
    wall = report["wall_s"]
    assert set(wall) == {"start-up", "scene", "render", "layers.npz", "pictures", "total"}
    stages = sum(seconds for stage, seconds in wall.items() if stage != "total")
    assert wall["total"] >= stages - 0.01  # each rounded to 1 ms
    # The line says the whole command's time beside the raytrace's.
    assert f"{wall['total']:.1f} s in all" in result.stderr and "raytrace" in result.stderr
    # Progress as it goes: a line when each stage starts, before the final one.
    lines = result.stderr.splitlines()
    assert len(lines) == 3 and lines[0].startswith("render: scene thesis ready in ")
    assert lines[0].endswith(" s; tracing 64x36")
    assert lines[1].startswith("render: traced in ")
    assert lines[1].endswith(" s; writing layers.npz and pictures")
    assert lines[2].startswith("rendered thesis at 64x36:")


def test_exr_holds_every_layer_and_the_camera(tmp_path: Path) -> None:
    import OpenEXR

    out = tmp_path / "frame"
    result = run_cli("render", "--width", "40", "--height", "24", "--exr", "--out", str(out))
    assert result.returncode == 0, result.stderr
    layers = load_npz(out / "layers.npz")
    with OpenEXR.File(str(out / "layers.exr"), separate_channels=True) as exr_file:
        header = dict(exr_file.header())  # a copy: the file's own dict goes with it
        channels = {name: c.pixels.copy() for name, c in exr_file.channels().items()}
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    np.testing.assert_array_equal(header["rwarp_view"], layers.view)
    np.testing.assert_array_equal(header["rwarp_proj"], layers.proj)
    assert header["rwarp_smooth_normals"] == "off"
    assert len(channels) == 3 + 7 * 3 + 4  # R, G, B; seven 3-vectors; four scalars
    for index, axis in enumerate("RGB"):  # the final image is what a viewer opens first
        np.testing.assert_array_equal(channels[axis], layers.final[..., index])
    np.testing.assert_array_equal(
        channels["reflected_position.Z"], layers.reflected_position[..., 2]
    )
    np.testing.assert_array_equal(channels["object_id"], layers.object_id.astype(np.float32))
    np.testing.assert_array_equal(channels["background"], layers.background.astype(np.float32))
    wall = json.loads((out / "render.json").read_text())["wall_s"]
    assert wall["layers.exr"] > 0 and "layers.exr" in result.stderr


def test_a_fused_render_reports_no_separate_reflection(tmp_path: Path) -> None:
    out = tmp_path / "frame"
    result = run_cli("render", "--width", "32", "--height", "18", "--out", str(out))
    assert result.returncode == 0, result.stderr
    timings = json.loads((out / "render.json").read_text())["timings_ms"]
    assert set(timings) == {"primary_and_reflection", "readback", "total"}
    assert timings["total"] == pytest.approx(
        timings["primary_and_reflection"] + timings["readback"], abs=0.02
    )


def test_version_is_the_package_version() -> None:
    result = run_cli("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == f"rwarp {importlib.metadata.version('rwarp')}"


def test_guard_band_widens_view_and_size(tmp_path: Path) -> None:
    out = tmp_path / "wide"
    result = run_cli(
        "render",
        "--width",
        "40",
        "--height",
        "20",
        "--fov",
        "50",
        "--guard-band",
        "0.25",
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr
    layers = load_npz(out / "layers.npz")
    # 0.25 of 40x20: bands of 5 and 2.5 -> 3 whole pixels a side, the view widened to match
    assert (layers.width, layers.height) == (50, 26)
    tan_half = np.tan(np.radians(50.0) / 2.0) * 26 / 20
    assert layers.proj[1, 1] == pytest.approx(1.0 / tan_half)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scene", "nowhere"], "unknown scene 'nowhere'"),
        (["--width", "-3"], "rwarp render: error: --width must be in 1..8192, got -3"),
        (["--eye", "1,2"], "argument --eye: expected 3 finite numbers"),
        (["--eye", "0,1,0", "--target", "0,1,0"], "camera: eye and target must differ"),
        (["--smooth-normals", "blur"], "invalid choice: 'blur'"),
        (["--height", "9000"], "rwarp render: error: --height must be in 1..8192, got 9000"),
    ],
)
def test_bad_arguments_give_one_line_errors(tmp_path: Path, args: list[str], message: str) -> None:
    result = run_cli("render", "--out", str(tmp_path / "x"), *args)
    assert result.returncode == 2
    assert message in result.stderr
    assert result.stderr.count("\n") == 1  # one line, no usage block


def test_bad_scene_file_names_the_field(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    scene.write_text(
        json.dumps(
            {
                "camera": {"eye": [0, 1, 5], "target": [0, 0, 0]},
                "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": -1}],
            }
        )
    )
    result = run_cli("render", "--scene", str(scene), "--out", str(tmp_path / "x"))
    assert result.returncode == 2
    assert "objects[0].radius" in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_serve_on_a_port_in_use_says_so_in_one_line_before_starting() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = run_cli("serve", "--port", str(port))
    assert result.returncode == 2
    assert result.stderr == (
        f"rwarp serve: error: --host 127.0.0.1 --port {port}: cannot listen there "
        "(Address already in use)\n"
    )


def test_serve_listens_on_every_address_of_its_host_as_uvicorn_would() -> None:
    from rwarp.server.threaded_server import listen_sockets

    (v4,) = listen_sockets("127.0.0.1", 0)
    try:
        with socket.create_connection(v4.getsockname()[:2], timeout=5):
            pass  # listening already: a client that comes early waits, it is not refused
    finally:
        v4.close()
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    try:
        (v6,) = listen_sockets("::1", 0)
    except OSError as error:  # a kernel without an IPv6 loopback
        pytest.skip(f"no IPv6 loopback: {error}")
    try:  # IPv6 only, as asyncio binds it: --host :: does not open IPv4 as well
        assert v6.getsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY) == 1
    finally:
        v6.close()
