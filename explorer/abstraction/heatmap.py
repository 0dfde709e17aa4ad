"""Precision heatmaps like the paper's Figures 8-10.

Cells are drawn as rectangles on the (y, theta) plane (theta in degrees), filled from the
Greens colour map by precision (darker green = higher precision). White: the cell has no
safe ball (radius null or 0, or no abstraction). Light grey with a dot pattern: the cell has
a ball but no test pairs. A colour bar and a title with the system, partition, invariant and
test set. Works with any partition, refined ones included.

Sublevel form: a cell outside the invariant set Inv_c (nothing is claimed there) is drawn
pale blue with cross hatching and "out", apart from white "no ball"; the level set
V(m*(x)) = c is drawn as a dashed line.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.engine import radius_from_json


def _has_ball(cell: dict[str, Any]) -> bool:
    r = radius_from_json(cell.get("radius"))
    return cell.get("A") is not None and r is not None and r > 0


def draw_heatmap(ax: Any, document: dict[str, Any], name: str, *, annotate: bool | None = None,
                 cmap: str = "Greens") -> Any:
    """Draw the heatmap of test set ``name`` on a matplotlib Axes; returns the ScalarMappable."""
    import matplotlib as mpl
    from matplotlib.patches import Rectangle

    colours = mpl.colormaps[cmap]
    normaliser = mpl.colors.Normalize(vmin=0.0, vmax=1.0)
    cells = document["cells"]
    if annotate is None:
        annotate = len(cells) <= 100
    for cell in cells:
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        tlo, thi = math.degrees(tlo), math.degrees(thi)
        entry = cell.get("precision", {}).get(name)
        value = None if entry is None else entry.get("value")
        if _outside_invariant(cell):
            face, hatch, text = OUTSIDE_FACE, "xx", "out"
        elif not _has_ball(cell):
            face, hatch, text = "white", None, "–"
        elif value is None:
            face, hatch, text = "#eeeeee", "..", ""
        else:
            face, hatch, text = colours(normaliser(value)), None, f"{100 * value:.0f}"
        ax.add_patch(Rectangle((ylo, tlo), yhi - ylo, thi - tlo, facecolor=face,
                               edgecolor="#999999", linewidth=0.4, hatch=hatch))
        if annotate and text:
            dark = value is not None and _has_ball(cell) and value > 0.6
            ax.text(0.5 * (ylo + yhi), 0.5 * (tlo + thi), text, ha="center", va="center",
                    fontsize=6, color="white" if dark else "#333333")
    draw_level_set(ax, document)
    return finish_axes(ax, document, normaliser, colours)


OUTSIDE_FACE = "#dde6f0"
"""Fill of cells outside the invariant set (sublevel form)."""


def _outside_invariant(cell: dict[str, Any]) -> bool:
    return (cell.get("invariant_set") or {}).get("status") == "outside"


def draw_level_set(ax: Any, document: dict[str, Any], grid: int = 201) -> None:
    """The level set V(m*(x)) = c of a sublevel-form document, dashed (nothing otherwise)."""
    from explorer.abstraction.invariant_form import form_from_json
    from explorer.systems import get_system

    form = form_from_json(document)
    if not form.sublevel:
        return
    system = get_system(document["system"])
    (ylo, yhi), (tlo, thi) = document["partition"]["domain"]["y"], \
        document["partition"]["domain"]["theta"]
    ys, ts = np.meshgrid(np.linspace(ylo, yhi, grid), np.linspace(tlo, thi, grid))
    states = np.stack([np.zeros(ys.size), ys.ravel(), ts.ravel()], axis=-1)
    v = system.tracking_error(document["invariant"], system.ground_truth(states))
    ax.contour(ys, np.degrees(ts), v.reshape(ys.shape), levels=[form.level],
               colors="#1f4e99", linestyles="--", linewidths=1.0)


def finish_axes(ax: Any, document: dict[str, Any], normaliser: Any, colours: Any) -> Any:
    """Limits and labels of a per-cell map over the partition's domain (y in m, theta in
    degrees); returns the ScalarMappable for its colour bar."""
    import matplotlib as mpl

    (ylo, yhi), (tlo, thi) = document["partition"]["domain"]["y"], \
        document["partition"]["domain"]["theta"]
    ax.set_xlim(ylo, yhi)
    ax.set_ylim(math.degrees(tlo), math.degrees(thi))
    ax.set_xlabel("y: lateral offset (m)")
    ax.set_ylabel("θ: heading (deg)")
    mappable = mpl.cm.ScalarMappable(norm=normaliser, cmap=colours)
    mappable.set_array(np.array([]))
    return mappable


def heatmap_title(document: dict[str, Any], name: str) -> str:
    meta = document.get("precision", {}).get(name, {})
    overall = meta.get("value")
    env = meta.get("env")
    parts = [
        f"{document['system']} {document['partition']['name']}"
        f"{'' if document['partition'].get('uniform', True) else ' (refined)'}",
        f"invariant {document['invariant']}{_form_label(document)}, {document['norm']} ball",
        f"test set {name}" + (f" ({env})" if env else ""),
    ]
    title = " · ".join(parts)
    if overall is not None:
        title += f"\noverall precision {100 * overall:.1f} % of {meta.get('n', 0)} test pairs"
    return title


def _form_label(document: dict[str, Any]) -> str:
    form = document.get("invariant_form") or {"form": "decrease"}
    return "" if form["form"] == "decrease" else f" sublevel c = {form['level']:.4g}"


def write_heatmap(document: dict[str, Any], name: str, path: str | os.PathLike, *,
                  dpi: int = 150) -> Path:
    """Write the heatmap of test set ``name`` as a PNG (atomically).

    Uses a bare Agg canvas (no pyplot), so a notebook's interactive backend is left alone.
    """
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from explorer.samples import atomic_write_bytes

    path = Path(path)
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    mappable = draw_heatmap(ax, document, name)
    bar = fig.colorbar(mappable, ax=ax)
    bar.set_label("precision: share of test percepts inside the safe ball")
    ax.set_title(heatmap_title(document, name), fontsize=8)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    atomic_write_bytes(path, buffer.getvalue())
    return path
