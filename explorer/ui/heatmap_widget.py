"""Precision heatmaps; in JupyterLab a click on a cell inspects it.

The heatmap is the report layer's precision map (``explorer.report.precision_maps``, one
painter and one look for every per-cell map): y (m) across, theta (deg) up, one rectangle
per cell, darker green for higher precision (the paper's Figures 8-10), grey dots where a
cell has no test samples, and grey with a hatch where the cell has no certified ball (no
precision there; its hover tip says why: ``explorer.report.cell_states``).

``HeatmapView`` renders that picture once per test set with Agg and hands it to
``HeatmapCanvas``, a small anywidget whose page script (``heatmap_widget.js``) draws it on
a canvas with every cell's rectangle and hover text: the outline of a clicked cell and the
hover tip are drawn by the page at once, with no kernel round trip, and the clicked index
goes to the kernel, where ``CellExplorer.on_cell`` runs. When the explorer's cell changes
by another route (the viewer's Next cell, the test-set choice, code), the view sets the
widget's ``selected`` and the page moves the outline. ``HeatmapView.press`` runs the
page's click in Python (tests, ``ExplorerApp.click``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction
from explorer.errors import ExplorerError
from explorer.report.heatmap import OUTLINE, share_colorbar
from explorer.report.precision_maps import draw_precision, precision_grid_figure


def plot_heatmap(
    ax: Any,
    abstraction: Abstraction,
    values: np.ndarray,
    *,
    title: str | None = None,
    annotate: bool | None = None,
    colorbar: bool = True,
    label: str = "precision",
    cell_values: dict[tuple[int, ...], float] | None = None,
) -> Any:
    """Draw one heatmap of ``values`` (grid shape) into ``ax``; returns the ScalarMappable.

    Cells of a refined partition (indices longer than two) take their number from
    ``cell_values`` (index -> value).
    """
    numbers: dict[tuple[int, ...], float | None] = dict(cell_values or {})
    for cell in abstraction.cells:
        if len(cell.index) == 2:
            numbers[cell.index] = float(values[cell.index])
    mappable = draw_precision(ax, abstraction, None, values=numbers, annotate=annotate)
    if title:
        ax.set_title(title, fontsize=9)
    if colorbar:
        share_colorbar(ax.figure, mappable, label, ax=ax, fraction=0.05, pad=0.02)
    return mappable


# The selected cell's outline width in points (converted to the picture's pixels).
OUTLINE_POINTS = 2.5
# Picture pixels per CSS pixel: drawn at twice the pixels, the heatmap stays sharp on HiDPI
# screens (a plain screen scales it down); the redraw costs the same (its time is the
# precision, not Agg) and the PNG about twice the bytes.
PIXEL_RATIO = 2.0


class HeatmapView:
    """A click-to-inspect precision heatmap bound to a ``CellExplorer``.

    The heatmap is drawn with Agg once per test set and sent as a PNG, with every cell's
    rectangle (picture pixels, top left origin) and hover text, to ``widget``
    (``explorer.ui.heatmap_canvas.HeatmapCanvas``); the page outlines and hovers cells by
    itself and sends a click's index here, where ``explorer.on_cell`` runs.

    Args:
        explorer: the ``CellExplorer``; a click calls ``explorer.on_cell(*index)``.
        test_set: the test set whose precision is drawn (default the explorer's).
        figsize: the picture's size in inches, at ``dpi`` CSS pixels an inch.
        pixel_ratio: picture pixels per CSS pixel (the picture has ``dpi * pixel_ratio``
            pixels an inch; ``size``, the rectangles and ``press`` are in them).
    """

    def __init__(
        self,
        explorer: Any,
        *,
        test_set: str | None = None,
        figsize: tuple[float, float] = (5.2, 3.8),
        dpi: float = 90,
        pixel_ratio: float = PIXEL_RATIO,
    ) -> None:
        from explorer.report.figures import agg_figure
        from explorer.ui.heatmap_canvas import HeatmapCanvas

        self.explorer = explorer
        self.test_set = test_set or explorer.test_set
        self.figure = agg_figure(*figsize)
        self.figure.set_dpi(dpi * pixel_ratio)
        self.ax = self.figure.add_subplot(1, 1, 1)
        self.colorbar = None
        self.last_click: tuple[int, ...] | None = None
        self.size: tuple[int, int] = (0, 0)  # the picture's (width, height) in pixels
        self._rects = np.zeros((0, 4))  # per cell (left, top, right, bottom), picture pixels
        self._indices: list[tuple[int, ...]] = []
        self.widget = HeatmapCanvas(
            outline={"colour": OUTLINE, "width": OUTLINE_POINTS * self.figure.dpi / 72},
            pixel_ratio=pixel_ratio,
        )
        self.widget.on_msg(self._on_message)
        self.redraw()
        # The outline moves with the numbers, before a first visit's images are rendered.
        subscribe = getattr(explorer, "subscribe_numbers", explorer.subscribe)
        self._listener = subscribe(self._on_view)

    # ------------------------------------------------------------------ drawing
    def redraw(self, test_set: str | None = None) -> None:
        """Draw the heatmap afresh (e.g. for another test set) and send it to the page."""
        from explorer.report.figures import png_bytes

        if test_set is not None:
            self.test_set = test_set
        a = self.explorer.abstraction
        self.ax.clear()
        self._paint()
        png = png_bytes(self.figure, dpi=self.figure.dpi)  # lays out, then renders
        width, height = (round(v) for v in self.figure.bbox.size)
        self.size = (width, height)
        self._indices = [tuple(c.index) for c in a.cells]
        lo = [(c.bounds["y"][0], math.degrees(c.bounds["theta"][0])) for c in a.cells]
        hi = [(c.bounds["y"][1], math.degrees(c.bounds["theta"][1])) for c in a.cells]
        p0, p1 = self.ax.transData.transform(lo), self.ax.transData.transform(hi)
        self._rects = np.column_stack([
            np.minimum(p0[:, 0], p1[:, 0]), height - np.maximum(p0[:, 1], p1[:, 1]),
            np.maximum(p0[:, 0], p1[:, 0]), height - np.minimum(p0[:, 1], p1[:, 1]),
        ])
        current = self.explorer.current
        with self.widget.hold_sync():  # one message: the picture, its cells, the selection
            self.widget.picture = png
            self.widget.cells = [
                {"index": list(index), "rect": [round(float(v), 2) for v in rect],
                 "tip": self.hover_text(index)}
                for index, rect in zip(self._indices, self._rects)
            ]
            self.widget.selected = [] if current is None else list(current.index)

    def _paint(self) -> None:
        """Draw the test set's precision on ``self.ax`` (another map: override this and
        ``hover_text``)."""
        a = self.explorer.abstraction
        refined = any(len(c.index) > 2 for c in a.cells)
        mesh = plot_heatmap(
            self.ax,
            a,
            self.explorer.precision_grid(self.test_set),
            title=f"{a.system} {a.partition_name} {a.invariant}: precision, {self.test_set}",
            colorbar=False,
            cell_values=self.explorer.precision_by_cell(self.test_set) if refined else None,
        )
        if self.colorbar is None:
            self.colorbar = share_colorbar(self.figure, mesh, "precision", ax=self.ax,
                                           fraction=0.05, pad=0.02)

    # ------------------------------------------------------------------ geometry
    def cell_at(self, y: float, theta_deg: float) -> tuple[int, ...] | None:
        """Grid index of the cell under data coordinates (y in m, theta in degrees)."""
        a = self.explorer.abstraction
        position = int(a.locate(np.array([y]), np.array([math.radians(theta_deg)]))[0])
        return None if position < 0 else a.cells[position].index

    def cell_at_pixel(self, x: float, y: float) -> tuple[int, ...] | None:
        """The cell under picture pixel (x, y) from the top left, by the rule the page
        uses: the first rectangle with left <= x < right and top <= y < bottom."""
        r = self._rects
        inside = np.flatnonzero((r[:, 0] <= x) & (x < r[:, 2]) & (r[:, 1] <= y) & (y < r[:, 3]))
        return self._indices[int(inside[0])] if len(inside) else None

    def rect_of(self, *index: int) -> tuple[float, float, float, float]:
        """The cell's rectangle on the picture: (left, top, right, bottom) in pixels from
        the top left, as the page is sent it."""
        if tuple(index) not in self._indices:
            raise ExplorerError(f"no cell {tuple(index)} in the heatmap")
        return tuple(float(v) for v in self._rects[self._indices.index(tuple(index))])

    def pixel_of(self, *index: int) -> tuple[float, float]:
        """Picture pixel (x, y from the top left) of the centre of the cell ``index``."""
        left, top, right, bottom = self.rect_of(*index)
        return (left + right) / 2, (top + bottom) / 2

    def hover_text(self, index: tuple[int, ...]) -> str:
        """What hovering a cell shows: its radius and its precision on the test set."""
        from explorer.report import units

        explorer = self.explorer
        position = explorer.abstraction.position(tuple(index))
        cell = explorer.abstraction.cells[position]
        if self.test_set in explorer.test_sets:
            samples = explorer.cell_samples(self.test_set, position)
            value, n = samples.value, samples.n
        else:
            entry = cell.precision.get(self.test_set) or {}
            value, n = entry.get("value"), entry.get("n", 0)
        meaning = explorer.meaning(position, self.test_set)
        if meaning.kind in ("no_ball", "outside_invariant"):
            return f"cell {tuple(index)}: {meaning.label}\n{meaning.reason}"
        return (f"cell {tuple(index)}: radius {units.radius(cell.radius)}\n"
                f"precision {self.test_set}: {units.percent(value)} of {n}")

    # ------------------------------------------------------------------ events
    def press(self, x: float, y: float) -> tuple[int, ...] | None:
        """A mouse press at picture pixel (x, y), as the page sends it: the cell under
        it (None: outside the grid, nothing happens)."""
        index = self.cell_at_pixel(x, y)
        if index is not None:
            self._on_message(self.widget, {"type": "click", "index": list(index)}, [])
        return index

    def _on_message(self, _widget: Any, content: Any, _buffers: Any) -> None:
        if not isinstance(content, dict) or content.get("type") != "click":
            return
        index = tuple(int(v) for v in content.get("index", ()))
        if index not in self._indices:  # (a page of an older picture)
            return
        try:
            self.last_click = index
            self.explorer.on_cell(
                *index,
                test_set=self.test_set if self.test_set in self.explorer.test_set_names
                else None,
            )
        finally:  # the page keeps its own outline until then
            self.widget.send({"type": "done", "index": list(index)})

    def _on_view(self, view: Any) -> None:
        self.widget.selected = list(view.index)

    def close(self) -> None:
        self.explorer.unsubscribe(self._listener)
        self.widget.close()


def heatmap_grid(
    abstractions: Sequence[Abstraction],
    test_sets: Sequence[str],
    *,
    values: dict[tuple[int, str], np.ndarray] | None = None,
    figure: Any = None,
    title: str | None = None,
) -> Any:
    """Figures 8-10 (``explorer.report.precision_maps.precision_grid_figure``) on a pyplot
    figure made inside ``plt.ioff()``, so a notebook shows it once.

    ``values[(column, test_set)]`` overrides the precision grids stored in the
    abstractions (e.g. computed from samples with ``CellExplorer.precision_grid``).
    """
    import matplotlib.pyplot as plt

    rows, cols = len(test_sets), len(abstractions)
    if figure is None:
        with plt.ioff():
            figure = plt.figure(figsize=(3.9 * cols + 0.6, 3.3 * rows), layout="constrained")
    return precision_grid_figure(abstractions, test_sets, values=values, figure=figure,
                                 title=title)
