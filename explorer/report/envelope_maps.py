"""The operating envelope's pictures: per environment, the map of precise / imprecise /
undecided / no-ball cells (``explorer.envelope``), each cell with the images it used, and the
map's guarantee in one sentence beside it."""

from __future__ import annotations

import math
import os
import re
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from explorer.abstraction.model import Abstraction
from explorer.report.figures import agg_figure, write_png
from explorer.report.heatmap import CellPaint, CellState, paint_cells

_STATE: dict[str, CellState] = {"precise": "precise", "imprecise": "imprecise",
                                "undecided": "undecided", "no ball": "no_ball"}


def envelope_paint(abstraction: Abstraction, rows: list[Mapping[str, Any]]
                   ) -> tuple[list[CellPaint], list[tuple[Mapping[str, Any], str]]]:
    """The cells of one environment's map and the text written in each (images used)."""
    by_cell = {row["cell"]: row for row in rows}
    paints, texts = [], []
    for cell in abstraction.cells:
        row = by_cell.get(",".join(str(i) for i in cell.index))
        if row is None:
            paints.append(CellPaint(cell.bounds, None, "no_data"))
            continue
        paints.append(CellPaint(cell.bounds, None, _STATE[row["decision"]]))
        if row["decision"] != "no ball":
            texts.append((cell.bounds, str(row["images"])))
    return paints, texts


def draw_envelope(ax: Any, abstraction: Abstraction, rows: list[Mapping[str, Any]], *,
                  annotate: bool | None = None) -> None:
    """One environment's decisions on ``ax``; the images used written in each cell (by
    default for 100 cells or fewer)."""
    paints, texts = envelope_paint(abstraction, rows)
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


def write_envelope_maps(document: Mapping[str, Any], abstraction: Abstraction,
                        folder: str | os.PathLike, *, dpi: int = 150) -> list[Path]:
    """One PNG per environment of an envelope.json document, into ``folder``."""
    settings = document["settings"]
    paths = []
    for position, env in enumerate(document["environments"]):
        rows = [row for row in document["pairs"] if row["environment"] == env]
        counts = {d: sum(1 for r in rows if r["decision"] == d) for d in _STATE}
        fig = agg_figure(8.0, 4.4)
        grid = fig.add_gridspec(1, 2, width_ratios=(5, 2))
        ax = fig.add_subplot(grid[0, 0])
        draw_envelope(ax, abstraction, rows)
        ax.set_title(f"{abstraction.system} {abstraction.partition_name} · {env}\n"
                     f"tau = {settings['tau']:g}, alpha = {settings['alpha']:g}, "
                     f"{settings['rule']}: " + ", ".join(f"{v} {k}" for k, v in counts.items())
                     + f"; {sum(r['images'] for r in rows)} images", fontsize=8)
        side = fig.add_subplot(grid[0, 1])
        side.axis("off")
        words = document["guarantee"] + " Numbers in the cells: images used."
        side.text(0.0, 0.5, textwrap.fill(words, 40), fontsize=7.5, va="center", ha="left",
                  transform=side.transAxes)
        paths.append(write_png(fig, Path(folder) / env_file_name(position, env), dpi))
    return paths
