"""The operating envelope's pictures: per environment, the map of precise / imprecise /
undecided / no-ball cells (``explorer.envelope``), each cell with the images it used, and the
map's guarantee in one sentence beside it; and the map of each cell's worst environment."""

from __future__ import annotations

import math
import os
import re
import textwrap
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from explorer.abstraction.model import Abstraction
from explorer.envelope.worst import worst_cells
from explorer.report.figures import agg_figure, write_png
from explorer.report.heatmap import CellPaint, CellState, paint_cells

_STATE: dict[str, CellState] = {"precise": "precise", "imprecise": "imprecise",
                                "undecided": "undecided", "no ball": "no_ball"}


def images_used(row: Mapping[str, Any]) -> str:
    return str(row["images"])


def envelope_paint(abstraction: Abstraction, rows: list[Mapping[str, Any]],
                   label: Callable[[Mapping[str, Any]], str] = images_used
                   ) -> tuple[list[CellPaint], list[tuple[Mapping[str, Any], str]]]:
    """The cells of one environment's map and the text written in each (``label`` of its
    row: the images used)."""
    by_cell = {row["cell"]: row for row in rows}
    paints, texts = [], []
    for cell in abstraction.cells:
        row = by_cell.get(",".join(str(i) for i in cell.index))
        if row is None:
            paints.append(CellPaint(cell.bounds, None, "no_data"))
            continue
        paints.append(CellPaint(cell.bounds, None, _STATE[row["decision"]]))
        if row["decision"] != "no ball":
            texts.append((cell.bounds, label(row)))
    return paints, texts


def draw_envelope(ax: Any, abstraction: Abstraction, rows: list[Mapping[str, Any]], *,
                  annotate: bool | None = None,
                  label: Callable[[Mapping[str, Any]], str] = images_used) -> None:
    """One environment's decisions on ``ax``; ``label`` of each row (the images used)
    written in its cell (by default for 100 cells or fewer)."""
    paints, texts = envelope_paint(abstraction, rows, label)
    paint_cells(ax, paints, abstraction.domain, annotate=False)
    if annotate if annotate is not None else len(paints) <= 100:
        for bounds, text in texts:
            (ylo, yhi), (tlo, thi) = bounds["y"], bounds["theta"]
            ax.text(0.5 * (ylo + yhi), math.degrees(0.5 * (tlo + thi)), text, ha="center",
                    va="center", fontsize=6, color="#333333", zorder=3)


def env_file_name(position: int, env: str) -> str:
    """``envelope_<k>_<label>.png``: the k-th environment, its label made file-safe."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", env).strip("_")[:60] or "env"
    return f"envelope_{position}_{slug}.png"


WORST_FILE = "envelope_worst.png"


def envelope_figure(document: Mapping[str, Any], abstraction: Abstraction, env: str) -> Any:
    """One environment's map (an Agg figure) with the guarantee beside it."""
    settings = document["settings"]
    rows = [row for row in document["pairs"] if row["environment"] == env]
    counts = {d: sum(1 for r in rows if r["decision"] == d) for d in _STATE}
    fig, ax = _map_and_side(document["guarantee"] + " Numbers in the cells: images used.")
    draw_envelope(ax, abstraction, rows)
    ax.set_title(f"{abstraction.system} {abstraction.partition_name} · {env}\n"
                 f"tau = {settings['tau']:g}, alpha = {settings['alpha']:g}, "
                 f"{settings['rule']}: " + ", ".join(f"{v} {k}" for k, v in counts.items())
                 + f"; {sum(r['images'] for r in rows)} images", fontsize=8)
    return fig


def worst_figure(document: Mapping[str, Any], abstraction: Abstraction) -> Any:
    """Per cell its worst environment (``explorer.envelope.worst``): coloured by that
    environment's decision, numbered by the environment (the key beside the map)."""
    fig, ax = _map_and_side(f"{worst_key(document)} {document['guarantee']}")
    cells = draw_worst(ax, document, abstraction)
    counts = {d: sum(1 for c in cells if c["decision"] == d) for d in _STATE}
    ax.set_title(f"{abstraction.system} {abstraction.partition_name} · the worst environment "
                 "per cell\n" + ", ".join(f"{v} {k}" for k, v in counts.items() if v),
                 fontsize=8)
    return fig


def draw_worst(ax: Any, document: Mapping[str, Any], abstraction: Abstraction
               ) -> list[dict[str, Any]]:
    """Each cell's worst environment on ``ax``: its decision's colour, the environment's
    number (``worst_key``) written in the cell; returns the cells drawn."""
    envs = list(document["environments"])
    cells = worst_cells(document)
    draw_envelope(ax, abstraction, cells,
                  label=lambda c: str(envs.index(c["environment"]) + 1)
                  if c["environment"] else "")
    return cells


def worst_key(document: Mapping[str, Any]) -> str:
    """What the numbers of the worst-environment map stand for."""
    key = "; ".join(f"{k + 1}: {env}" for k, env in enumerate(document["environments"]))
    return f"Numbers in the cells: the worst environment ({key})."


def _map_and_side(words: str) -> tuple[Any, Any]:
    fig = agg_figure(8.0, 4.4)
    grid = fig.add_gridspec(1, 2, width_ratios=(5, 2))
    ax = fig.add_subplot(grid[0, 0])
    side = fig.add_subplot(grid[0, 1])
    side.axis("off")
    side.text(0.0, 0.5, textwrap.fill(words, 40), fontsize=7.5, va="center", ha="left",
              transform=side.transAxes)
    return fig, ax


def write_envelope_maps(document: Mapping[str, Any], abstraction: Abstraction,
                        folder: str | os.PathLike, *, dpi: int = 150) -> list[Path]:
    """One PNG per environment of an envelope.json document, then the worst environment
    per cell's (``envelope_worst.png``), into ``folder``."""
    paths = [write_png(envelope_figure(document, abstraction, env),
                       Path(folder) / env_file_name(position, env), dpi)
             for position, env in enumerate(document["environments"])]
    paths.append(write_png(worst_figure(document, abstraction), Path(folder) / WORST_FILE, dpi))
    return paths
