"""Precision heatmaps; in JupyterLab (``%matplotlib widget``) a click inspects a cell.

The heatmap is the report layer's precision map (``explorer.report.precision_maps``, one
painter and one look for every per-cell map): y (m) across, theta (deg) up, one rectangle
per cell, darker green for higher precision (the paper's Figures 8-10), grey dots where a
cell has no test samples, and a hatch where the cell has no safe ball.

``HeatmapFigure`` connects matplotlib's ``button_press_event`` to
``CellExplorer.on_cell``; the same handler runs in tests from a synthetic
``MouseEvent("button_press_event", canvas, x, y, button=1)._process()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction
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


def _render_rgba(figure: Any) -> np.ndarray:
    """The figure rendered to an (H, W, 4) uint8 array at its own dpi.

    Goes through ``savefig`` (a temporary Agg canvas), never ``canvas.draw()``: on an ipympl
    canvas that has not been displayed yet, ``draw()`` stores a frame the browser cannot
    decode and the widget then stays 0 x 0 pixels.
    """
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="rgba", dpi=figure.dpi)
    width, height = (round(v) for v in figure.bbox.size)
    return np.frombuffer(buffer.getvalue(), np.uint8).reshape(height, width, 4).copy()


def _rect(x: float, y: float, w: float, h: float, **kwargs: Any) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, **kwargs)


class HeatmapFigure:
    """A click-to-inspect precision heatmap bound to a ``CellExplorer``.

    After the heatmap is drawn once, the figure keeps that picture as a background image
    and only the highlight of the selected cell is drawn on top of it: a click then costs
    a blit, not a re-render of every cell and label.

    Args:
        explorer: the ``CellExplorer``; a click calls ``explorer.on_cell(i, j)``.
        test_set: the test set whose precision is drawn (default the explorer's).
        figure: a Figure to draw into; default a new one made inside ``plt.ioff()``.
    """

    def __init__(
        self,
        explorer: Any,
        *,
        test_set: str | None = None,
        figure: Any = None,
        figsize: tuple[float, float] = (5.2, 3.8),
        dpi: float = 90,
    ) -> None:
        if figure is None:
            import matplotlib.pyplot as plt

            with plt.ioff():
                figure = plt.figure(figsize=figsize, dpi=dpi, layout="constrained")
        self.figure = figure
        self.explorer = explorer
        self.test_set = test_set or explorer.test_set
        self.ax = figure.add_subplot(1, 1, 1)
        self.overlay = None
        self._highlight = None
        self._colorbar = None
        self._background = None
        self._snapshot_key = None
        self.last_click: tuple[int, int] | None = None
        self._tip = None  # the hover text, made with the overlay
        self.hovered: tuple[int, ...] | None = None
        self.redraw()
        self._cid = figure.canvas.mpl_connect("button_press_event", self._on_press)
        self._hover_cid = figure.canvas.mpl_connect("motion_notify_event", self._on_move)
        # The outline moves with the numbers, before a first visit's images are rendered.
        subscribe = getattr(explorer, "subscribe_numbers", explorer.subscribe)
        self._listener = subscribe(self._on_view)

    # ------------------------------------------------------------------ drawing
    def redraw(self, test_set: str | None = None) -> None:
        """Draw the heatmap afresh (e.g. for another test set) and snapshot it."""
        if test_set is not None:
            self.test_set = test_set
        a = self.explorer.abstraction
        fig = self.figure
        if self._background is not None:
            self._background.remove()
            self._background = None
        self.ax.set_visible(True)
        self.ax.clear()
        values = self.explorer.precision_grid(self.test_set)
        title = f"{a.system} {a.partition_name} {a.invariant}: precision, {self.test_set}"
        refined = any(len(c.index) > 2 for c in a.cells)
        mesh = plot_heatmap(
            self.ax,
            a,
            values,
            title=title,
            colorbar=False,
            cell_values=self.explorer.precision_by_cell(self.test_set) if refined else None,
        )
        if self._colorbar is None:
            self._colorbar = share_colorbar(fig, mesh, "precision", ax=self.ax, fraction=0.05,
                                            pad=0.02)
        self._colorbar.ax.set_visible(True)
        fig.set_layout_engine("constrained")
        if self._highlight is not None:
            # the snapshot must not hold the outline or the tip: they would stay when moved
            self._highlight.set_visible(False)
            self._tip.set_visible(False)
        picture = _render_rgba(fig)  # lays out and renders the static picture
        fig.set_layout_engine("none")  # positions stay; later draws skip the layout
        if self.overlay is None:
            self.overlay = fig.add_axes(self.ax.get_position(), frameon=False)
            self.overlay.set_axis_off()
            self._highlight = _rect(
                0, 0, 0, 0, fill=False, edgecolor=OUTLINE, lw=2.5, visible=False
            )
            self.overlay.add_patch(self._highlight)
            self._tip = self.overlay.text(
                0.01, 0.99, "", transform=self.overlay.transAxes, ha="left", va="top",
                fontsize=7, zorder=6, visible=False,
                bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.9, "lw": 0.5})
        self.overlay.set_position(self.ax.get_position())
        self.overlay.set_xlim(self.ax.get_xlim())
        self.overlay.set_ylim(self.ax.get_ylim())
        self._snapshot(picture)
        if self.explorer.current is not None:
            self._mark(self.explorer.current.cell)
        fig.canvas.draw_idle()

    def _snapshot(self, buffer: np.ndarray) -> None:
        """Keep the rendered heatmap as a background image; hide what it shows."""
        fig = self.figure
        self._snapshot_key = (fig.dpi, buffer.shape)
        self.ax.set_visible(False)
        self._colorbar.ax.set_visible(False)
        self._background = fig.figimage(buffer, 0, 0, origin="upper", zorder=-10)

    def _check_snapshot(self) -> None:
        # ipympl may change the dpi (HiDPI screens) or the size: redraw then.
        width, height = self.figure.canvas.get_width_height(physical=True)
        if (
            self._snapshot_key is None
            or self._snapshot_key[0] != self.figure.dpi
            or self._snapshot_key[1][:2] != (height, width)
        ):
            self.redraw()

    def _mark(self, cell: Any) -> None:
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        self._highlight.set_bounds(ylo, math.degrees(tlo), yhi - ylo, math.degrees(thi - tlo))
        self._highlight.set_visible(True)

    # ------------------------------------------------------------------ events
    def cell_at(self, y: float, theta_deg: float) -> tuple[int, ...] | None:
        """Grid index of the cell under data coordinates (y in m, theta in degrees)."""
        a = self.explorer.abstraction
        position = int(a.locate(np.array([y]), np.array([math.radians(theta_deg)]))[0])
        return None if position < 0 else a.cells[position].index

    def pixel_of(self, i: int, j: int) -> tuple[float, float]:
        """Display coordinates (pixels from the bottom left) of cell (i, j)'s centre."""
        yc, tc = self.explorer.abstraction.cell(i, j).centre_state()
        x, y = self.ax.transData.transform((yc, math.degrees(tc)))
        return float(x), float(y)

    def _on_press(self, event: Any) -> None:
        if event.button not in (1, None) or event.x is None:
            return
        # The heatmap axes are hidden behind their snapshot: map pixels through them.
        y, theta_deg = self.ax.transData.inverted().transform((event.x, event.y))
        (x0, x1), (t0, t1) = self.ax.get_xlim(), self.ax.get_ylim()
        if not (min(x0, x1) <= y <= max(x0, x1) and min(t0, t1) <= theta_deg <= max(t0, t1)):
            return
        index = self.cell_at(y, theta_deg)
        if index is None:
            return
        self.last_click = tuple(index)
        self.explorer.on_cell(
            *index,
            test_set=self.test_set if self.test_set in self.explorer.test_set_names else None,
        )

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
        return (f"cell {tuple(index)}: radius {units.radius(cell.radius)}\n"
                f"precision {self.test_set}: {units.percent(value)} of {n}")

    def _on_move(self, event: Any) -> None:
        index = None
        if event.x is not None and self._tip is not None:
            y, theta_deg = self.ax.transData.inverted().transform((event.x, event.y))
            (x0, x1), (t0, t1) = self.ax.get_xlim(), self.ax.get_ylim()
            if min(x0, x1) <= y <= max(x0, x1) and min(t0, t1) <= theta_deg <= max(t0, t1):
                index = self.cell_at(y, theta_deg)
        if index == self.hovered:  # redraw only when the hovered cell changes
            return
        self.hovered = None if index is None else tuple(index)
        if index is None:
            self._tip.set_visible(False)
        else:
            self._tip.set_text(self.hover_text(index))
            self._tip.set_visible(True)
        self.figure.canvas.draw_idle()

    def _on_view(self, view: Any) -> None:
        self._check_snapshot()
        self._mark(view.cell)
        self.figure.canvas.draw_idle()

    def close(self) -> None:
        self.figure.canvas.mpl_disconnect(self._cid)
        self.figure.canvas.mpl_disconnect(self._hover_cid)
        self.explorer.unsubscribe(self._listener)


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
