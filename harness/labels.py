"""Labels beside the dots of a scatter chart: each on its own dot, clear of the others.

``place_labels`` puts each label at the best of a few spots around its dot (``_LABEL_SPOTS``),
its text box measured with the Agg renderer on the final layout (``freeze_layout`` fixes it
first), so what is checked is what is drawn. Deterministic: the same chart, the same spots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.transforms import Bbox


def _gap(box: Bbox, x: float, y: float) -> float:
    """Distance in pixels from a point to a box (0 inside it)."""
    return math.hypot(max(box.x0 - x, 0.0, x - box.x1), max(box.y0 - y, 0.0, y - box.y1))


def _box_gap(a: Bbox, b: Bbox) -> float:
    """Distance in pixels between two boxes (0 where they touch or overlap)."""
    dx = max(a.x0 - b.x1, 0.0, b.x0 - a.x1)
    dy = max(a.y0 - b.y1, 0.0, b.y0 - a.y1)
    return math.hypot(dx, dy)


Score = tuple[bool, bool, bool, int, float]


def _score(
    box: Bbox, own: tuple[float, float], ring: int, others: Sequence[tuple[float, float]],
    placed: Sequence[Bbox], frame: Bbox, dot_px: float,
) -> Score:  # fmt: skip
    """How good a label box is (larger is better): touching no other dot or label, inside the
    axes, clearly nearer its own dot than any other (another at least twice as far), on the
    nearest ring, then clear of the rest (beyond ``_CLEAR_PX`` the order of the spots decides)."""
    clear = min(
        [_gap(box, ox, oy) - dot_px for ox, oy in others]
        + [_box_gap(box, other) for other in placed],
        default=math.inf,
    )
    near = 2 * _gap(box, *own) + dot_px
    return (
        clear > 0,
        frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 <= box.y1 <= frame.y1,
        all(_gap(box, ox, oy) > near for ox, oy in others),
        -ring,
        min(clear, _CLEAR_PX),
    )


def place_labels(ax: Axes, points: Sequence[tuple[str, str, float, float]], dot_px: float) -> None:
    """Label each point ``(name, text, x, y)`` beside itself, clear of the other points and of
    earlier labels; the label's ``gid`` is the point's name.

    Needs the final layout (``freeze_layout``): the text boxes are measured where they will
    be drawn. The most crowded dots (nearest to another) are labelled first, as they have the
    fewest free spots; each label takes the spot of the best ``_score``. A label that is not
    clearly its dot's (in a tight cluster) gets a thin leader line to it. Dots within a pixel
    of each other (equal results) share their spots.
    """
    renderer = cast("FigureCanvasAgg", ax.figure.canvas).get_renderer()  # type: ignore[no-untyped-call]
    frame = ax.get_window_extent(renderer)
    centres = [tuple(ax.transData.transform((x, y))) for _, _, x, y in points]

    def crowding(i: int) -> float:
        return min((math.dist(centres[i], c) for j, c in enumerate(centres) if j != i), default=0)

    placed: list[Bbox] = []
    for i in sorted(range(len(points)), key=crowding):  # stable: ties keep the given order
        (name, label, x, y), own = points[i], centres[i]
        others = [c for c in centres if math.dist(c, own) > 1.0]
        text = ax.annotate(label, (x, y), (0, 0), textcoords="offset points", fontsize=8, gid=name)
        text.set_in_layout(False)  # the layout is final; labels must not move the axes
        best: tuple[Score, tuple[float, float, str, str]] | None = None
        for ring, dx, dy, ha, va in _LABEL_SPOTS:
            text.xyann = (dx, dy)
            text.set(ha=ha, va=va)
            score = _score(
                text.get_window_extent(renderer), own, ring, others, placed, frame, dot_px
            )
            if best is None or score > best[0]:
                best = (score, (dx, dy, ha, va))
        assert best is not None  # _LABEL_SPOTS is not empty
        (_, _, clearly_own, _, _), (dx, dy, ha, va) = best
        text.xyann = (dx, dy)
        text.set(ha=ha, va=va)
        box = text.get_window_extent(renderer)
        placed.append(box)
        if not clearly_own:  # from the dot (drawn under it) to the nearest point of the label
            end = (min(max(own[0], box.x0), box.x1), min(max(own[1], box.y0), box.y1))
            lx, ly = ax.transData.inverted().transform(end)
            ax.plot([x, lx], [y, ly], color="0.45", lw=0.6, zorder=1.5, gid=f"leader:{name}")


def _label_spots() -> tuple[tuple[int, float, float, str, str], ...]:
    """(ring, dx, dy, ha, va), offsets in points: per ring right, left, above, below, then
    the diagonals, the text aligned so that it grows away from its dot."""
    directions = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1))
    spots = []
    for ring, distance in enumerate((5.0, 11.0, 18.0, 26.0)):
        for ux, uy in directions:
            scale = distance / math.hypot(ux, uy)
            ha = {1: "left", -1: "right", 0: "center"}[ux]
            va = {1: "bottom", -1: "top", 0: "center"}[uy]
            spots.append((ring, ux * scale, uy * scale, ha, va))
    return tuple(spots)


_LABEL_SPOTS = _label_spots()
_CLEAR_PX = 12.0  # clear enough: a label this far from everything else reads as its dot's


def freeze_layout(fig: Figure) -> None:
    """Lay the figure out and fix its axes limits now, so what is measured afterwards is where
    it lands (labels and leader lines added later move nothing)."""
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)
    fig.set_layout_engine("none")
    for ax in fig.axes:
        ax.set_xlim(ax.get_xlim())
        ax.set_ylim(ax.get_ylim())
