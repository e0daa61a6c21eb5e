"""The error heat maps as the report shows them: each with its colour bar under it.

The harness writes ``images/frame_NNNNN_error_<method>.png`` as bare heat maps (pixel for
pixel with the frames beside them, ``outputs.heat``); ``with_scale`` returns one as a PNG with
the bar of that heat scale stacked under it, so a reader can tell what a colour means.
"""

from __future__ import annotations

import functools
import io
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rwarp.harness.outputs import ERROR_FULL_SCALE, heat

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SCALE_LABEL = "mean absolute error per pixel (linear RGB, 0 to 1)"
BAR_LABEL = "mean abs. error per pixel, linear RGB"  # the bar's own, short enough to fit
MIN_WIDTH_PX = 320  # smaller maps are enlarged (whole pixels) so the bar's text stays legible
# The bar's text, in points of a 3.2-inch-wide figure: about 12 px tall where the report shows
# the map 320 px wide (its figure width, docs/report.md), larger on wider maps.
LABEL_PT = 9


@functools.lru_cache(maxsize=8)
def error_scale(width_px: int, full_scale: float = ERROR_FULL_SCALE) -> NDArray[np.uint8]:
    """The colour bar of the heat maps as an RGB strip ``width_px`` wide: ``heat``'s colours
    from 0 to ``full_scale`` (white beyond it: the arrow), with ticks and units.

    Text and bar scale with the width (a fixed 3.2-inch figure), so they read the same when the
    report shows the map at the width of its column, whatever the run's resolution.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize
    from matplotlib.figure import Figure

    width_in = 3.2
    fig = Figure(figsize=(width_in, 0.72), dpi=width_px / width_in)
    canvas = FigureCanvasAgg(fig)
    colours = heat(np.linspace(0.0, full_scale, 256), full_scale) / 255.0
    cmap = ListedColormap(colours).with_extremes(over=colours[-1])
    bar = fig.colorbar(
        ScalarMappable(Normalize(0.0, full_scale), cmap),
        cax=fig.add_axes((0.07, 0.7, 0.84, 0.2)),
        orientation="horizontal",
        extend="max",
        extendfrac=0.03,
    )
    bar.ax.tick_params(labelsize=LABEL_PT, length=2, pad=1)
    bar.set_label(BAR_LABEL, fontsize=LABEL_PT, labelpad=1)
    canvas.draw()  # type: ignore[no-untyped-call]
    strip = np.asarray(canvas.buffer_rgba())[..., :3]  # type: ignore[no-untyped-call]
    if strip.shape[1] < width_px:  # the canvas may round its size down: pad with white
        strip = np.pad(strip, ((0, 0), (0, width_px - strip.shape[1]), (0, 0)), constant_values=255)
    result: NDArray[np.uint8] = np.ascontiguousarray(strip[:, :width_px])
    return result


def with_scale(path: Path) -> bytes | None:
    """The heat map PNG at ``path`` with its colour bar under it, as PNG bytes; None when the
    file is not a readable PNG (the report leaves it out, as any other image)."""
    from PIL import Image

    try:
        data = path.read_bytes()
        if not data.startswith(PNG_SIGNATURE):
            return None
        with Image.open(io.BytesIO(data)) as image:
            picture = np.asarray(image.convert("RGB"))
    except (OSError, ValueError):  # PIL's UnidentifiedImageError is an OSError
        return None
    factor = max(1, math.ceil(MIN_WIDTH_PX / picture.shape[1]))
    picture = picture.repeat(factor, axis=0).repeat(factor, axis=1)
    stacked = np.vstack([picture, error_scale(picture.shape[1])])
    out = io.BytesIO()
    Image.fromarray(stacked).save(out, format="PNG")
    return out.getvalue()
