"""Precision heatmaps like the paper's Figures 8-10, one test set per map.

A cell's number is its precision (the share of its test percepts inside its safe ball);
its state (``explorer.report.cell_states``) says when there is no number to show: no
certified ball, outside the invariant, or no test pairs. A cell without a ball has no
precision at all (grey), never "0 %". Numbers come from the abstraction's stored precision or from
``values`` a caller computed (the notebook explorer computes them from samples).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction, cell_number
from explorer.report.cell_states import PAINT_STATE, cell_kind
from explorer.report.figures import agg_figure, write_png
from explorer.report.heatmap import CellPaint, paint_cells, share_colorbar

LEVEL_SET_COLOUR = "#1f4e99"  # the level set V(m*(x)) = c, in the maps and the 3D view

Values = Mapping[tuple[int, ...], float | None] | np.ndarray
"""Per-cell numbers: by cell index, or a grid of the uniform partition's shape."""


def precision_paint(abstraction: Abstraction, test_set: str | None,
                    values: Values | None = None) -> list[CellPaint]:
    """The cells of a precision map: stored precision of ``test_set`` unless ``values``."""
    out = []
    for cell in abstraction.cells:
        value = _value(abstraction, cell, test_set, values)
        kind = cell_kind(cell, value)
        out.append(CellPaint(cell.bounds, value if kind == "precise" else None,
                             PAINT_STATE[kind]))
    return out


def _value(abstraction: Abstraction, cell: Any, test_set: str | None,
           values: Values | None) -> float | None:
    if values is None:
        number = cell_number(cell, "precision", test_set)
    elif isinstance(values, np.ndarray):
        inside = len(cell.index) == 2 and values.shape == abstraction.shape
        number = float(values[cell.index]) if inside else math.nan
    else:
        number = values.get(cell.index)
    return None if number is None or not math.isfinite(number) else float(number)


def draw_precision(ax: Any, abstraction: Abstraction, test_set: str | None, *,
                   values: Values | None = None, annotate: bool | None = None,
                   legend: bool = True) -> Any:
    """Draw one precision map on ``ax``; returns the ScalarMappable for a colour bar.
    A sublevel-form abstraction also gets its level set V(m*(x)) = c, dashed."""
    mappable = paint_cells(ax, precision_paint(abstraction, test_set, values),
                           abstraction.domain, annotate=annotate, legend=legend)
    draw_level_set(ax, abstraction.data)
    return mappable


def level_set_lines(document: Mapping[str, Any], grid: int = 201) -> list[np.ndarray]:
    """The level set V(m*(x)) = c of a sublevel-form document over its partition's domain,
    as polylines of (y, theta) points (theta in rad); [] for the paper's form."""
    import contourpy

    from explorer.abstraction.invariant_form import form_from_json
    from explorer.systems import system_for_document

    form = form_from_json(document)
    if not form.sublevel:
        return []
    system = system_for_document(document)
    (ylo, yhi), (tlo, thi) = document["partition"]["domain"]["y"], \
        document["partition"]["domain"]["theta"]
    ys, ts = np.meshgrid(np.linspace(ylo, yhi, grid), np.linspace(tlo, thi, grid))
    states = np.stack([np.zeros(ys.size), ys.ravel(), ts.ravel()], axis=-1)
    v = form.values(system, document["invariant"], states)
    lines = contourpy.contour_generator(ys, ts, v.reshape(ys.shape)).lines(form.level)
    return [np.asarray(line, float) for line in lines if len(line) > 1]


def draw_level_set(ax: Any, document: Mapping[str, Any], grid: int = 201) -> None:
    """The level set V(m*(x)) = c of a sublevel-form document, dashed (nothing otherwise)."""
    for line in level_set_lines(document, grid):
        ax.plot(line[:, 0], np.degrees(line[:, 1]), color=LEVEL_SET_COLOUR, ls="--", lw=1.0,
                zorder=4)


def level_set_label(document: Mapping[str, Any]) -> str:
    """What the dashed level set is, for a legend: "level set V1(m*(x)) = c (sublevel
    form, c = 0.2)", or for a certificate "level set V = c (certificate poly4, c = 1.002),
    V = 0.9078*u^2 + ..., where u = y / 0.228; ..."; "" for the paper's form."""
    from explorer.abstraction.synthesis.readable import abstraction_formula

    form = document.get("invariant_form") or {"form": "decrease"}
    if form["form"] == "decrease":
        return ""
    level = f"c = {float(form['level']):.4g}"
    formula = abstraction_formula(document)
    if formula is None:
        return f"level set {document['invariant']}(m*(x)) = c (sublevel form, {level})"
    return f"level set V = c (certificate {form['certificate']['template']}, {level}), {formula}"


def form_label(document: Mapping[str, Any]) -> str:
    """" sublevel, c = 0.452" for a sublevel-form document (" certificate reach, c = 0.9997"
    with a synthesized V), "" for the paper's form: ``InvariantForm.label``."""
    form = form_from_json(dict(document))
    return f" {form.label()}" if form.sublevel else ""


def _invariant_name(abstraction: Abstraction) -> str:
    """The tracking error's name; none when a certificate's V replaces it."""
    form = abstraction.data.get("invariant_form") or {}
    return "set:" if "certificate" in form else abstraction.invariant


def heatmap_title(abstraction: Abstraction, test_set: str) -> str:
    meta = (abstraction.data.get("precision") or {}).get(test_set, {})
    overall, env = meta.get("value"), meta.get("env")
    refined = "" if abstraction.data["partition"].get("uniform", True) else " (refined)"
    parts = [
        f"{abstraction.system} {abstraction.partition_name}{refined}",
        (f"invariant {_invariant_name(abstraction)}{form_label(abstraction.data)}, "
         f"{abstraction.norm} ball"),
        f"test set {test_set}" + (f" ({env})" if env else ""),
    ]
    title = " · ".join(parts)
    if overall is not None:
        title += f"\noverall precision {100 * overall:.1f} % of {meta.get('n', 0)} test pairs"
    return title


def write_heatmap(document: Mapping[str, Any] | Abstraction, test_set: str,
                  path: str | os.PathLike, *, dpi: int = 150) -> Path:
    """Write the precision map of ``test_set`` as a PNG (atomically)."""
    abstraction = Abstraction.load(document)
    fig = agg_figure(6.4, 4.8)
    ax = fig.add_subplot()
    mappable = draw_precision(ax, abstraction, test_set)
    share_colorbar(fig, mappable, "precision: share of test percepts inside the safe ball", ax=ax)
    ax.set_title(heatmap_title(abstraction, test_set), fontsize=8)
    return write_png(fig, path, dpi)


def precision_grid_figure(
    abstractions: Sequence[Abstraction],
    test_sets: Sequence[str],
    *,
    values: Mapping[tuple[int, str], Values] | None = None,
    figure: Any = None,
    title: str | None = None,
) -> Any:
    """Figures 8-10: one row per test set, one column per abstraction (partition).

    ``values[(column, test_set)]`` overrides the precision stored in the abstractions.
    ``figure``: draw into this Figure (default a new Agg one).
    """
    rows, cols = len(test_sets), len(abstractions)
    if figure is None:
        figure = agg_figure(3.9 * cols + 0.6, 3.3 * rows)
    axes = np.atleast_2d(figure.subplots(rows, cols, squeeze=False))
    mappable = None
    for c, abstraction in enumerate(abstractions):
        for r, name in enumerate(test_sets):
            ax = axes[r, c]
            mappable = draw_precision(ax, abstraction, name, values=(values or {}).get((c, name)),
                                      legend=r == rows - 1)
            ax.set_title(f"{abstraction.partition_name} {abstraction.invariant}: {name}",
                         fontsize=9)
    if mappable is not None:
        share_colorbar(figure, mappable, "precision", ax=axes, shrink=0.7)
    if title:
        figure.suptitle(title, fontsize=10)
    return figure
