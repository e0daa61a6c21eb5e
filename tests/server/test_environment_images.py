"""Loading environment images: Radiance HDR (flat and run-length), PNG, OpenEXR, intensity."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from numpy.typing import NDArray
from PIL import Image

from rwarp.common.scene import Sphere
from rwarp.common.scene_json import SceneError
from rwarp.server.scene_loader import (
    load_environment_image,
    load_scene_file,
    read_radiance_hdr,
)
from tests.server.test_scene_loader import asset, write_scene

# --- environment images ---------------------------------------------------------------------


def encode_rle_channel(values: bytes) -> bytes:
    """New-style Radiance RLE for one channel: runs of >= 3 equal bytes, else literals."""
    encoded = bytearray()
    start = 0
    while start < len(values):
        run = 1
        while start + run < len(values) and run < 127 and values[start + run] == values[start]:
            run += 1
        if run >= 3:
            encoded += bytes([128 + run, values[start]])
            start += run
            continue
        end = start + 1
        while end < len(values) and end - start < 128:
            if end + 2 < len(values) and values[end] == values[end + 1] == values[end + 2]:
                break
            end += 1
        encoded += bytes([end - start]) + values[start:end]
        start = end
    return bytes(encoded)


def write_rgbe(path: Path, rgbe: NDArray[np.uint8], rle: bool, resolution: str = "") -> None:
    height, width = rgbe.shape[:2]
    header = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=2.0\n\n"
    header += (resolution or f"-Y {height} +X {width}").encode() + b"\n"
    body = bytearray()
    for row in rgbe:
        if rle:
            body += bytes([2, 2, width >> 8, width & 0xFF])
            for channel in range(4):
                body += encode_rle_channel(row[:, channel].tobytes())
        else:
            body += row.tobytes()
    path.write_bytes(header + bytes(body))


def known_rgbe(width: int = 20, height: int = 3) -> NDArray[np.uint8]:
    rng = np.random.default_rng(7)
    rgbe = rng.integers(0, 256, size=(height, width, 4), dtype=np.uint8)
    rgbe[..., 3] = rng.integers(100, 160, size=(height, width))
    rgbe[0, :12] = (10, 20, 30, 130)  # a long run in every channel
    rgbe[1, 3] = (200, 100, 50, 0)  # exponent 0 decodes to black
    return rgbe


def expected_from_rgbe(rgbe: NDArray[np.uint8]) -> NDArray[np.float64]:
    exponent = rgbe[..., 3:4].astype(np.float64)
    scale = np.where(exponent > 0, 2.0 ** (exponent - 136.0), 0.0)
    result: NDArray[np.float64] = rgbe[..., :3].astype(np.float64) * scale
    return result


@pytest.mark.parametrize("rle", [False, True])
def test_radiance_round_trip_is_exact(tmp_path: Path, rle: bool) -> None:
    rgbe = known_rgbe()
    path = tmp_path / "tiny.hdr"
    write_rgbe(path, rgbe, rle)
    image = read_radiance_hdr(path)
    assert image.dtype == np.float32
    np.testing.assert_array_equal(image, expected_from_rgbe(rgbe))
    assert image[0, 0, 0] == 10.0 * 2.0**-6
    assert np.all(image[1, 3] == 0.0)


def test_radiance_bottom_up_rows_are_flipped(tmp_path: Path) -> None:
    rgbe = known_rgbe()
    path = tmp_path / "flipped.hdr"
    write_rgbe(path, rgbe[::-1], rle=True, resolution="+Y 3 +X 20")
    np.testing.assert_array_equal(read_radiance_hdr(path), expected_from_rgbe(rgbe))


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"P6\n2 2\n255\n", "not a Radiance HDR file"),
        (b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\0\0\0\0", "pixel format"),
        (b"#?RADIANCE\n\n+X 2 -Y 2\n", "resolution line"),
        (b"#?RADIANCE\n\n-Y 2 +X 2\n\1\1\1\1", "ends early, in scanline 0"),
        (b"#?RADIANCE\n\n-Y 1 +X 8\n\2\2\0\x08\x05\1\1", "corrupt run-length data"),
        (b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe", "truncated Radiance header"),
    ],
)
def test_broken_radiance_files_are_reported(tmp_path: Path, content: bytes, problem: str) -> None:
    path = tmp_path / "broken.hdr"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: .*{re.escape(problem)}"):
        read_radiance_hdr(path)


def test_shared_studio_hdr_decodes() -> None:
    image = load_environment_image(asset("envmaps/studio.hdr"))
    assert image.shape == (512, 1024, 3)
    assert image.dtype == np.float32
    assert np.all(np.isfinite(image))
    assert image.min() >= 0.0
    assert np.mean(image > 0.0) > 0.99
    assert 1.0 < image.max() < 1e5  # a real HDR: light sources far above 1
    assert 1e-3 < float(np.median(image)) < 1.0  # a dim studio lit by two bright lamps
    assert 0.1 < float(image.mean()) < 100.0


def test_shared_png_is_divided_by_255() -> None:
    path = asset("envmaps/derived/studio_ldr.png")
    image = load_environment_image(path)
    with Image.open(path) as stored:
        expected = np.asarray(stored.convert("RGB"), dtype=np.float32) / np.float32(255.0)
    assert image.shape == (512, 1024, 3)
    np.testing.assert_array_equal(image, expected)


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "L"])
def test_png_round_trip(tmp_path: Path, mode: str) -> None:
    rng = np.random.default_rng(1)
    channels = {"RGB": 3, "RGBA": 4, "L": 1}[mode]
    pixels = rng.integers(0, 256, size=(4, 6, channels), dtype=np.uint8)
    path = tmp_path / "env.png"
    Image.fromarray(pixels.squeeze(-1) if channels == 1 else pixels, mode).save(path)
    image = load_environment_image(path)
    rgb = np.repeat(pixels, 3, axis=-1) if channels == 1 else pixels[..., :3]
    np.testing.assert_array_equal(image, rgb.astype(np.float32) / np.float32(255.0))


def test_exr_round_trip(tmp_path: Path) -> None:
    pixels = np.random.default_rng(2).random((5, 8, 3)).astype(np.float32) * 40.0
    path = tmp_path / "env.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": pixels}) as exr_file:
        exr_file.write(str(path))
    np.testing.assert_array_equal(load_environment_image(path), pixels)


def test_exr_grey_channel_fills_rgb(tmp_path: Path) -> None:
    grey = np.linspace(0.0, 3.0, 12, dtype=np.float32).reshape(3, 4).astype(np.float16)
    path = tmp_path / "grey.exr"
    header = {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": grey}) as exr_file:
        exr_file.write(str(path))
    image = load_environment_image(path)
    assert image.dtype == np.float32
    np.testing.assert_array_equal(image, np.repeat(grey.astype(np.float32)[..., None], 3, -1))


def test_environment_intensity_scales_the_image(tmp_path: Path) -> None:
    rgbe = known_rgbe()
    write_rgbe(tmp_path / "env.hdr", rgbe, rle=True)
    environment = {"type": "image", "path": "env.hdr", "intensity": 0.5}
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1}
    scene = load_scene_file(write_scene(tmp_path, [sphere], environment=environment))
    np.testing.assert_array_equal(scene.environment.image, 0.5 * expected_from_rgbe(rgbe))
    assert scene.environment.source == str(tmp_path / "env.hdr")
    assert isinstance(scene.objects[0], Sphere)


def test_default_environment_is_the_sky(tmp_path: Path) -> None:
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1}
    scene = load_scene_file(write_scene(tmp_path, [sphere]))
    assert scene.environment.source == "sky"
    assert scene.environment.image.shape == (256, 512, 3)
