"""The percept scatter of a cell, like the paper's Figure 7.

Two panels over the percept plane z = (d, psi):

* **percepts**: the cell's ground truths z* (blue), the perceived values z (green inside
  the safe ball, red crosses outside), every sample's safe ball around its own centre
  A z* + b (thin purple: an "in ball" percept lies in its own ball, so inside this union),
  the ball of the selected sample (the selected image's, else the farthest) bold with its
  percept ringed, and, dashed, the region the ball's centre sweeps over the cell.
* **residuals**: z - (A z* + b) for every sample with the ball of radius r at the origin.
  A sample is inside exactly when its residual lies in this ball, so this panel is the
  precision measure itself.

``PerceptScatter`` keeps its artists and updates them on each click (no figure rebuild).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from explorer.abstraction.model import NormName
from explorer.abstraction.problem import unit_directions
from explorer.systems import get_system

TRUTH = "#1f77b4"
INSIDE = "#2ca02c"
OUTSIDE = "#d62728"
BALL = "#7b3fb5"
LEGEND_HTML = (
    f"<small><span style='color:{TRUTH}'>&#9679;</span> ground truth z* &nbsp; "
    f"<span style='color:{INSIDE}'>&#9679;</span> perceived, in the ball &nbsp; "
    f"<span style='color:{OUTSIDE}'>&#10005;</span> perceived, outside &nbsp; "
    f"<span style='color:{BALL}'>&#9711;</span> safe balls of the samples (bold: the "
    f"selected sample's) &nbsp; "
    f"<span style='color:{BALL}'>- - -</span> centres A z* + b over the cell</small>"
)


def ball_outline(
    centre: np.ndarray, radius: float | None, norm: NormName, count: int = 129
) -> np.ndarray:
    """Points (count, 2) on the ball's boundary (empty for no ball, large for inf)."""
    if radius is None:
        return np.zeros((0, 2))
    r = radius if math.isfinite(radius) else 1e3
    u = unit_directions(count - 1, norm)
    pts = np.asarray(centre)[None, :] + r * u
    return np.vstack([pts, pts[:1]])


def degree_ticks(axis: Any, nbins: int = 4) -> None:
    """Label a matplotlib axis that holds radians in degrees: at most ``nbins`` ticks at
    round degree values."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    class DegreeLocator(MaxNLocator):
        def tick_values(self, vmin: float, vmax: float) -> np.ndarray:
            return np.radians(super().tick_values(math.degrees(vmin), math.degrees(vmax)))

    axis.set_major_locator(DegreeLocator(nbins))
    axis.set_major_formatter(FuncFormatter(lambda value, _: f"{math.degrees(value):.3g}"))


class PerceptScatter:
    """Figure-7 scatter for one test set of a cell; call ``update(view)`` per click.

    Args:
        figure: a matplotlib Figure to draw into (default a new one, made inside
            ``plt.ioff()`` with the current backend).
        test_set: which test set to show; default the explorer's current one.
    """

    def __init__(
        self,
        figure: Any = None,
        *,
        test_set: str | None = None,
        figsize: tuple[float, float] = (8.0, 3.4),
        dpi: float = 80,
        legend: bool = True,
        titles: bool = True,
    ) -> None:
        if figure is None:
            import matplotlib.pyplot as plt

            with plt.ioff():
                figure = plt.figure(figsize=figsize, dpi=dpi, layout="constrained")
        self.figure = figure
        self.test_set = test_set
        # The live panel writes the titles as HTML (``scatter_titles``) instead: text is most
        # of a draw, and the titles change with every cell.
        self.titles = titles
        self.last_titles: tuple[str, str] = ("", "")
        self.ax_percept, self.ax_residual = figure.subplots(1, 2)
        from matplotlib.ticker import MaxNLocator

        for ax in (self.ax_percept, self.ax_residual):
            ax.set_xlabel("d (m)")
            ax.set_ylabel("psi (deg)")
            ax.grid(alpha=0.25)
            # Few ticks: text is most of the drawing time, and a click redraws it.
            ax.xaxis.set_major_locator(MaxNLocator(4))
            # psi is plotted in radians (the norm's own units: the l2 ball stays round)
            # and labelled in degrees, at round degree values, as everywhere else.
            degree_ticks(ax.yaxis)
        ax = self.ax_percept
        empty = np.zeros((0, 2))
        self._truth = ax.scatter(*empty.T, s=10, c=TRUTH, label="ground truth z*", zorder=2)
        self._inside = ax.scatter(*empty.T, s=12, c=INSIDE, label="perceived, in ball", zorder=3)
        self._outside = ax.scatter(
            *empty.T, s=16, c=OUTSIDE, marker="x", label="perceived, outside", zorder=3
        )
        from matplotlib.collections import LineCollection

        self._balls = ax.add_collection(LineCollection([], colors=BALL, linewidths=0.6,
                                                       alpha=0.3, zorder=1))
        (self._ball,) = ax.plot([], [], color=BALL, lw=2, label="safe ball (selected sample)")
        (self._selected,) = ax.plot([], [], "o", ms=9, mfc="none", mec="black", mew=1.2,
                                    zorder=4)
        (self._sweep,) = ax.plot(
            [], [], color=BALL, lw=1, ls="--", alpha=0.7, label="centres A z*+b"
        )
        if legend:  # the live panel shows LEGEND_HTML instead: a legend costs a third of a draw
            figure.legend(
                handles=[self._truth, self._inside, self._outside, self._ball, self._sweep],
                loc="outside lower center",
                ncols=5,
                fontsize=7,
                frameon=False,
            )
        ax = self.ax_residual
        ax.axhline(0, color="0.6", lw=0.8)
        ax.axvline(0, color="0.6", lw=0.8)
        self._r_inside = ax.scatter(*empty.T, s=12, c=INSIDE, zorder=3)
        self._r_outside = ax.scatter(*empty.T, s=16, c=OUTSIDE, marker="x", zorder=3)
        (self._r_ball,) = ax.plot([], [], color=BALL, lw=2)
        if titles:
            self.ax_percept.set_title("percepts", fontsize=9)
            self.ax_residual.set_title("z - (A z* + b)", fontsize=9)
        self._layout_frozen = False

    def update(self, view: Any, test_set: str | None = None) -> None:
        """Show ``view``'s samples of ``test_set`` (or the first test set with samples)."""
        if not self._layout_frozen:
            # Lay out once, then keep the positions: the constrained layout costs as much as
            # the drawing itself on every click.
            self.figure.draw_without_rendering()  # the layout only, nothing rendered
            self.figure.set_layout_engine("none")
            self._layout_frozen = True
        name = test_set or self.test_set
        if name not in view.precision:
            name = next((n for n, s in view.precision.items() if s.n), None)
        samples = view.precision.get(name) if name else None
        cell = view.cell
        norm = view.norm
        if samples is None or samples.n == 0:
            truth = percept = residual = np.zeros((0, 2))
            inside = np.zeros(0, bool)
        else:
            truth, percept = samples.truth, samples.percept
            residual = percept - samples.centre
            inside = samples.inside
        ok = np.isfinite(percept).all(axis=1) if len(percept) else np.zeros(0, bool)
        self._truth.set_offsets(truth)
        self._inside.set_offsets(percept[inside & ok])
        self._outside.set_offsets(percept[~inside & ok])
        self._r_inside.set_offsets(residual[inside & ok])
        self._r_outside.set_offsets(residual[~inside & ok])
        # Every sample's ball about its own centre, the selected sample's bold, and the
        # sweep of centres over the cell.
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        ground_truth = get_system(view.system).ground_truth
        corners = ground_truth(np.array([[0.0, ylo, tlo], [0.0, yhi, tlo], [0.0, yhi, thi],
                                         [0.0, ylo, thi], [0.0, ylo, tlo]]))
        k = _selected_sample(view, samples)
        if k is None:
            centre = cell.centres(ground_truth(np.array([[0.0, *cell.centre_state()]])))[0]
            self._selected.set_data([], [])
        else:
            centre = samples.centre[k]
            self._selected.set_data([percept[k, 0]], [percept[k, 1]])
        finite = cell.radius is not None and math.isfinite(cell.radius)
        centres = samples.centre if samples is not None and finite else np.zeros((0, 2))
        self._balls.set_segments([ball_outline(c, cell.radius, norm, 49) for c in centres])
        self._ball.set_data(*ball_outline(centre, cell.radius, norm).T)
        self._sweep.set_data(*cell.centres(corners).T)
        self._r_ball.set_data(*ball_outline(np.zeros(2), cell.radius, norm).T)
        # Limits: everything finite that is drawn, with a margin.
        r = cell.radius if cell.radius is not None and math.isfinite(cell.radius) else 0.0
        pts = [
            truth,
            percept[ok],
            corners @ cell.A.T + cell.b,
            centre[None, :] + r,
            centre[None, :] - r,
            *((centres + r, centres - r) if len(centres) else ()),
        ]
        _fit(self.ax_percept, np.vstack([p for p in pts if len(p)]), equal=True)
        _fit(
            self.ax_residual,
            np.vstack([residual[ok], [[r, r], [-r, -r]], [[0.0, 0.0]]]),
            symmetric=True,
            equal=True,
        )
        self.last_titles = scatter_titles(view, name, samples)
        if self.titles:
            self.ax_percept.set_title(self.last_titles[0], fontsize=9)
            self.ax_residual.set_title(self.last_titles[1], fontsize=9)
        self.figure.canvas.draw_idle()


def scatter_titles(view: Any, name: str | None, samples: Any) -> tuple[str, str]:
    """(percept panel's title, residual panel's title) for ``view``'s ``samples`` of test
    set ``name``."""
    cell = view.cell
    value = samples.value if samples is not None else None
    text = "no samples" if value is None else f"{100 * value:.0f} % inside ({samples.n})"
    meaning = view.meaning(name)
    if meaning.kind in ("no_ball", "outside_invariant"):  # no share to be inside of
        text = f"{meaning.label} ({samples.n if samples is not None else 0} percepts)"
    radius = (
        meaning.label
        if not cell.has_ball
        else ("inf" if math.isinf(cell.radius) else f"{cell.radius:.3g}")
    )
    return (f"cell {tuple(view.index)}: percepts, r = {radius}" if cell.has_ball
            else f"cell {tuple(view.index)}: percepts, {radius}",
            f"z - (A z* + b): {name}, {text}")


def _selected_sample(view: Any, samples: Any) -> int | None:
    """Position in ``samples`` of the selected image's sample, else of the farthest one
    (the first image shows it); None without samples."""
    if samples is None or samples.n == 0:
        return None
    images = getattr(view, "images", None) or []
    if images:
        item = images[min(view.selected_image, len(images) - 1)]
        if item.test_set == samples.name:
            where = np.flatnonzero(samples.rows == item.row)
            if len(where):
                return int(where[0])
    distance = np.where(np.isfinite(samples.distance), samples.distance, -np.inf)
    return int(np.argmax(distance))


def _fit(ax: Any, points: np.ndarray, symmetric: bool = False, equal: bool = False) -> None:
    """Limits holding ``points``; ``equal``: one data unit is as long on both axes (the l2
    ball is drawn round), by widening the shorter range for the axes' shape."""
    points = points[np.isfinite(points).all(axis=1)]
    if not len(points):
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    if symmetric:
        m = np.maximum(np.abs(lo), np.abs(hi))
        lo, hi = -m, m
    if equal:
        box = ax.get_position()
        fig_w, fig_h = ax.figure.get_size_inches()
        shape = (box.height * fig_h) / max(box.width * fig_w, 1e-9)  # height / width
        span = np.maximum(hi - lo, 1e-6)
        mid = 0.5 * (lo + hi)
        if span[1] < span[0] * shape:
            span[1] = span[0] * shape
        else:
            span[0] = span[1] / shape
        lo, hi = mid - span / 2, mid + span / 2
    pad = np.maximum(0.08 * (hi - lo), 1e-3)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])


def plot_percept_scatter(view: Any, test_set: str | None = None, figure: Any = None) -> Any:
    """A new figure with ``view``'s percept scatter (for reports and static notebooks)."""
    scatter = PerceptScatter(figure, test_set=test_set)
    scatter.update(view, test_set)
    return scatter.figure
