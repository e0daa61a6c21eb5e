"""A reference wider than the display sideways (the adaptive guard band's,
server/adaptive_guard.py) rendered at a lower sample density (what the auto codec picks on a
thin link, ``SessionParams.density``). The warp must take it as it is (its own size and field
of view) and cover a turn the plain band cannot, close to a raytrace at the display camera."""

from __future__ import annotations

import numpy as np

from rwarp.common.camera import guard_band, guard_band_size
from rwarp.common.pose_prediction import PoseSample
from rwarp.server.adaptive_guard import adaptive_band
from tests.client.warp_bench import HEIGHT, WIDTH, Bench, psnr, turned


def test_a_coarse_wide_reference_covers_a_turn_the_plain_band_cannot(bench: Bench) -> None:
    start = bench.camera("thesis")
    display = turned(start, 14.0)
    truth = bench.render("thesis", display).final
    # The band the server sizes from these two poses (a history full at two), at the density
    # that keeps it within 1.5 x the plain band's pixels.
    history = [PoseSample(0.0, start.view()), PoseSample(100.0, display.view())]
    margin = adaptive_band(history, 100.0, start.fov_y_deg, WIDTH, HEIGHT, 0.2, 8.0, 2)
    plain_band = np.prod(guard_band_size(WIDTH, HEIGHT, 0.2))
    density = float(np.sqrt(1.5 * plain_band / np.prod(guard_band_size(WIDTH, HEIGHT, margin))))
    assert margin[0] > margin[1] > 0.2 and density < 1.0
    results = {}
    for name, band, scale in [("plain", 0.2, 1.0), ("adaptive", margin, density)]:
        camera, width, height = guard_band(start, WIDTH, HEIGHT, band, scale)
        reference = bench.render("thesis", camera, width, height)
        results[name] = (width * height, bench.warp(reference, display, method="full"))
    plain_pixels, plain = results["plain"]
    adaptive_pixels, adaptive = results["adaptive"]
    assert adaptive_pixels <= 1.5 * plain_pixels
    assert plain.stats()["coverage"] < 0.95  # 14 degrees is far past the plain band's 5
    assert adaptive.stats()["coverage"] == 1.0
    both = ~plain.undefined
    # Where both show the scene the coarser reference (0.79 density) costs 1.3 dB: measured
    # 27.2 against 28.5 dB; over the whole display 27.7 dB.
    assert psnr(adaptive.color, truth, both) > psnr(plain.color, truth, both) - 2.5
    assert psnr(adaptive.color, truth, np.ones_like(both)) > 26.0
