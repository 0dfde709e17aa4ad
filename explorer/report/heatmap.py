"""The one heatmap painter: per-cell numbers on the (y, theta) plane, one look per cell state.

Every per-cell map of the project goes through :func:`paint_cells`: precision maps
(``explorer.report.precision_maps``), closed-loop rate maps (``explorer.report.loop_figures``)
and the notebook's click-to-inspect widget (``explorer.ui.heatmap_widget``). Cells are
rectangles over (y in m, theta in degrees), so refined partitions draw like uniform ones.

A cell's look comes from its state (:data:`CellState`), defined once in :data:`STYLES`:

* ``"value"``: filled from the colour map by its number in [0, 1] (Greens: darker is more),
  the percentage written in small partitions;
* ``"no_data"``: light grey with dots: no samples (test pairs, runs) in the cell;
* ``"no_ball"``: grey, hatched ``///``: no certified ball (radius null or 0, or no fit); the
  fill still shows the cell's number if it has one (a closed-loop rate), grey otherwise (a
  precision map gives such a cell no number: ``explorer.report.cell_states``);
* ``"outside_domain"``: grey cross-hatch: the plane outside the partition's domain (drawn
  when ``extent`` reaches past it), where the abstraction says nothing;
* ``"outside_invariant"``: pale blue, blue cross-hatch: (sublevel form) no state of the cell
  lies in Inv_c, so nothing is claimed there; not the same as "no ball".
* ``"precise"``, ``"imprecise"``, ``"undecided"``: green, red, dotted yellow: the operating
  envelope's decision for the cell (``explorer.report.envelope_maps``).

A legend lists the states other than ``"value"`` that the picture shows. A new state (for
example "outside the invariant") is one entry in :data:`CellState` and :data:`STYLES`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

CellState = Literal["value", "no_data", "no_ball", "outside_domain", "outside_invariant",
                    "precise", "imprecise", "undecided"]
CELL_STATES: tuple[CellState, ...] = get_args(CellState)
CMAP = "Greens"
EDGE = "#999999"
# The selected cell's outline, in the heatmaps and on the 3D view's partition map (RGB).
OUTLINE_RGB = (230, 0, 126)
OUTLINE = "#" + "".join(f"{c:02x}" for c in OUTLINE_RGB)  # "#e6007e"


@dataclass(frozen=True)
class StateStyle:
    """How a cell state looks: fill (None: from the colour map), hatch, hatch colour,
    the legend's label and the text written in an annotated cell without a number."""

    face: str | None
    hatch: str | None
    hatch_colour: str
    label: str
    text: str = ""


STYLES: dict[CellState, StateStyle] = {
    "value": StateStyle(None, None, EDGE, "share (colour bar)"),
    "no_data": StateStyle("#eeeeee", "..", "#aaaaaa", "no samples or runs in the cell"),
    "no_ball": StateStyle("#d9d9d9", "///", "#a0a0a0",
                          "no certified ball (nothing promised; not a perception score)",
                          "no ball"),
    "outside_domain": StateStyle("#f4f4f4", "xx", "#c8c8c8", "outside the domain"),
    "outside_invariant": StateStyle("#dde6f0", "xx", "#6f8fb5", "outside the invariant set",
                                    "out"),
    # the operating envelope's decisions (explorer.report.envelope_maps)
    "precise": StateStyle("#74c476", None, EDGE, "precise: precision > tau"),
    "imprecise": StateStyle("#fb6a4a", None, EDGE, "imprecise: precision < tau"),
    "undecided": StateStyle("#fee391", "..", "#c9a33a", "undecided: budget or images spent"),
}


@dataclass(frozen=True)
class CellPaint:
    """One cell to paint: its box, its number (None: none) and its state."""

    bounds: Mapping[str, tuple[float, float]]  # {"y": (lo, hi), "theta": (lo, hi)}, radians
    value: float | None
    state: CellState


def _rectangle(bounds: Mapping[str, Sequence[float]], **style: Any) -> Any:
    from matplotlib.patches import Rectangle

    (ylo, yhi), (tlo, thi) = bounds["y"], bounds["theta"]
    return Rectangle((ylo, math.degrees(tlo)), yhi - ylo, math.degrees(thi - tlo), **style)


def paint_cells(
    ax: Any,
    cells: Sequence[CellPaint],
    domain: Mapping[str, Sequence[float]],
    *,
    cmap: str = CMAP,
    annotate: bool | None = None,
    legend: bool = True,
    extent: Mapping[str, Sequence[float]] | None = None,
) -> Any:
    """Paint ``cells`` on a matplotlib Axes; returns the ScalarMappable for a colour bar.

    Args:
        domain: the partition's domain ``{"y": (lo, hi), "theta": (lo, hi)}`` (radians).
        annotate: write percentages in the cells (default: 100 cells or fewer).
        legend: list the states other than "value" that appear.
        extent: the plane shown (default the domain); what lies outside the domain is
            painted "outside_domain".
    """
    import matplotlib as mpl
    from matplotlib.collections import PatchCollection

    unknown = {c.state for c in cells} - set(CELL_STATES)
    if unknown:
        raise ValueError(f"unknown cell state(s) {sorted(unknown)}; known: {CELL_STATES}")
    colours = mpl.colormaps[cmap]
    normaliser = mpl.colors.Normalize(vmin=0.0, vmax=1.0)
    extent = extent or domain
    shown: list[CellState] = []
    if _reaches_past(extent, domain):
        style = STYLES["outside_domain"]
        ax.add_patch(_rectangle(extent, facecolor=style.face, hatch=style.hatch,
                                edgecolor=style.hatch_colour, linewidth=0.0, zorder=0))
        ax.add_patch(_rectangle(domain, facecolor="white", edgecolor="none", zorder=0))
        shown.append("outside_domain")
    faces, patches = [], []
    for cell in cells:
        style = STYLES[cell.state]
        has_value = cell.value is not None and math.isfinite(cell.value)
        faces.append(colours(normaliser(cell.value)) if has_value and cell.state != "no_data"
                     else mpl.colors.to_rgba(style.face or "white"))
        patches.append(_rectangle(cell.bounds))
    ax.add_collection(PatchCollection(patches, facecolors=faces, edgecolors=EDGE,
                                      linewidths=0.4, zorder=1))
    for cell in cells:
        style = STYLES[cell.state]
        if style.hatch:
            ax.add_patch(_rectangle(cell.bounds, fill=False, hatch=style.hatch,
                                    edgecolor=style.hatch_colour, linewidth=0.0, zorder=2))
        if cell.state != "value" and cell.state not in shown:
            shown.append(cell.state)
    if annotate is None:
        annotate = len(cells) <= 100
    if annotate:
        for cell in cells:
            has_value = cell.value is not None and math.isfinite(cell.value)
            text = f"{100 * cell.value:.0f}%" if has_value else STYLES[cell.state].text
            if not text:
                continue
            (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
            dark = has_value and cell.value > 0.6  # type: ignore[operator]
            ax.text(0.5 * (ylo + yhi), math.degrees(0.5 * (tlo + thi)), text, ha="center",
                    va="center", fontsize=6, color="white" if dark else "#333333", zorder=3)
    finish_axes(ax, extent)
    if legend and shown:
        add_legend(ax, shown)
    mappable = mpl.cm.ScalarMappable(norm=normaliser, cmap=colours)
    mappable.set_array(np.array([]))
    return mappable


def share_colorbar(figure: Any, mappable: Any, label: str, **kwargs: Any) -> Any:
    """The colour bar of a map of shares (``paint_cells``' 0-1 scale), ticked 0-100 % as
    the cells' numbers are written."""
    from matplotlib.ticker import PercentFormatter

    bar = figure.colorbar(mappable, label=label, **kwargs)
    bar.ax.yaxis.set_major_formatter(PercentFormatter(xmax=1.0))
    return bar


def _reaches_past(extent: Mapping[str, Sequence[float]],
                  domain: Mapping[str, Sequence[float]]) -> bool:
    return any(extent[a][0] < domain[a][0] or extent[a][1] > domain[a][1] for a in ("y", "theta"))


def finish_axes(ax: Any, extent: Mapping[str, Sequence[float]]) -> None:
    """Limits and labels of a per-cell map (y in m, theta in degrees)."""
    (ylo, yhi), (tlo, thi) = extent["y"], extent["theta"]
    ax.set_xlim(ylo, yhi)
    ax.set_ylim(math.degrees(tlo), math.degrees(thi))
    ax.set_xlabel("y: lateral offset (m)")
    ax.set_ylabel("θ: heading (deg)")


def legend_handles(states: Sequence[CellState]) -> list[Any]:
    """One legend entry per state, drawn as the map draws it."""
    from matplotlib.patches import Patch

    return [Patch(facecolor=STYLES[s].face or "white", hatch=STYLES[s].hatch,
                  edgecolor=STYLES[s].hatch_colour, label=STYLES[s].label) for s in states]


def add_legend(ax: Any, states: Sequence[CellState]) -> Any:
    """The legend of ``states``, below the map (outside the cells)."""
    return ax.legend(handles=legend_handles(states), loc="upper center",
                     bbox_to_anchor=(0.5, -0.16), ncols=min(3, len(states)), fontsize=6,
                     frameon=False, handlelength=1.6, handleheight=1.2)
