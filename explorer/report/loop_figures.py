"""Pictures of ``explorer loop``: safety-rate heatmaps per mode and trajectories in (y, θ).

The rate maps are painted like the precision maps (``explorer.report.heatmap``): Greens by
the share of safe trajectories started in the cell; "no_data": no runs from the cell;
"no_ball": the cell has no certified radius (the abstraction promises nothing there; the
rate is still shown). :func:`write_loop_figures` draws every picture of a finished
``explorer loop`` folder from its ``summary.json`` and ``trajectories.npz``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction
from explorer.closedloop.trajectories import Trajectories
from explorer.report.figures import agg_figure, write_png
from explorer.report.heatmap import CellPaint, paint_cells, share_colorbar

COLOURS = {"real": "#1f77b4", "random": "#2ca02c", "adversarial": "#7b3fb5",
           "perfect": "#555555"}


def draw_safety(ax: Any, abstraction: Abstraction, cells: list[dict[str, Any]],
                what: str = "safe") -> Any:
    """Draw the ``what`` rate of each start cell (entries of ``summary.json``) on ``ax``."""
    by_key = {c["key"]: c for c in cells}
    paint = []
    for cell in abstraction.cells:
        entry = by_key.get(cell.key)
        value = None if entry is None else entry[what]["rate"]
        if entry is None or value is None:
            state = "no_data"
        else:
            state = "value" if entry["certified"] else "no_ball"
        paint.append(CellPaint(cell.bounds, value, state))
    return paint_cells(ax, paint, abstraction.domain)


def write_safety_heatmap(abstraction: Abstraction, summary: dict[str, Any], mode: str,
                         path: str | os.PathLike) -> Path:
    """The safety-rate heatmap of one mode, as a PNG."""
    fig = agg_figure(6.4, 4.8)
    ax = fig.add_subplot()
    entry = summary["modes"][mode]
    mappable = draw_safety(ax, abstraction, entry["cells"])
    share_colorbar(fig, mappable, "share of trajectories that stay safe", ax=ax)
    overall = entry["overall"]["safe"]
    envs = summary["settings"]["environments"] if mode == "real" else []
    ax.set_title(
        f"{abstraction.system} {abstraction.partition_name} {abstraction.invariant} · "
        f"closed loop: {mode}" + (f" ({len(envs)} environments)" if envs else "")
        + f"\n{summary['settings']['steps']} steps; safe {_pct(overall['rate'])} of "
        f"{overall['n']} (95 % CI {_ci(overall['ci95'])}); hatched: no certified radius",
        fontsize=8,
    )
    return write_png(fig, path)


def draw_trajectories(ax: Any, system: Any, abstraction: Abstraction, runs: Trajectories,
                      limit: int = 150) -> None:
    """Trajectories of one mode in the (y, θ) plane, the unsafe set shaded."""
    from matplotlib.patches import Rectangle

    (ylo, yhi), (tlo, thi) = abstraction.domain["y"], abstraction.domain["theta"]
    bounds = {b.variable: b.limit for b in system.unsafe}
    ymax = 1.25 * max(bounds.get("y", 0.0), abs(ylo), abs(yhi))
    tmax = math.degrees(1.6 * max(bounds.get("theta", 0.0), abs(tlo), abs(thi)))
    if "y" in bounds:
        for sign in (-1, 1):
            ax.axvspan(sign * bounds["y"], sign * 10 * ymax, color="crimson", alpha=0.12, lw=0)
    if "theta" in bounds:
        t = math.degrees(bounds["theta"])
        for sign in (-1, 1):
            ax.axhspan(sign * t, sign * 10 * tmax, color="crimson", alpha=0.12, lw=0)
    ax.add_patch(Rectangle((ylo, math.degrees(tlo)), yhi - ylo, math.degrees(thi - tlo),
                           fill=False, edgecolor="#666666", ls="--", lw=0.8))
    rows = np.unique(np.linspace(0, len(runs) - 1, min(limit, len(runs))).astype(int)) \
        if len(runs) else []
    colour = COLOURS.get(runs.mode, "#1f77b4")
    for r in rows:
        path = runs.states[r]
        bad = bool(runs.unsafe[r])
        ax.plot(path[:, 1], np.degrees(path[:, 2]), lw=0.7, alpha=0.8 if bad else 0.35,
                color="crimson" if bad else colour, zorder=3 if bad else 2)
        ax.plot(path[0, 1], np.degrees(path[0, 2]), ".", ms=2, color="black", zorder=4)
    ax.set_xlim(-ymax, ymax)
    ax.set_ylim(-tmax, tmax)
    ax.set_xlabel("y (m)")
    ax.set_ylabel("θ (deg)")
    shown = f"{len(rows)} of {len(runs)}" if len(rows) < len(runs) else f"{len(runs)}"
    ax.set_title(f"{runs.mode}: {shown} shown, {int(runs.unsafe.sum())} of {len(runs)} unsafe",
                 fontsize=8)


def write_trajectories_plot(system: Any, abstraction: Abstraction,
                            runs: Mapping[str, Trajectories], path: str | os.PathLike) -> Path:
    """One panel per mode: trajectories in (y, θ); red: unsafe set and unsafe runs;
    dashed: the partition's domain; dots: start states."""
    fig = agg_figure(4.2 * len(runs), 3.8)
    for k, t in enumerate(runs.values()):
        draw_trajectories(fig.add_subplot(1, len(runs), k + 1), system, abstraction, t)
    fig.suptitle(f"{abstraction.system} {abstraction.partition_name} "
                 f"{abstraction.invariant}: closed-loop trajectories", fontsize=9)
    return write_png(fig, path)


def write_loop_figures(folder: str | os.PathLike,
                       abstraction: str | os.PathLike | Mapping[str, Any] | Abstraction,
                       system: Any = None) -> list[Path]:
    """Every picture ``summary.json`` of an ``explorer loop`` folder names: one safety
    heatmap per mode and the trajectories plot; returns their paths."""
    import json

    from explorer.closedloop.trajectories import read_trajectories

    folder = Path(folder)
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    abstraction = Abstraction.load(abstraction)
    if system is None:
        system = abstraction.definition()
    files = summary["files"]
    written = [write_safety_heatmap(abstraction, summary, mode, folder / name)
               for mode, name in files["heatmaps"].items()]
    runs = read_trajectories(folder / files["trajectories"])
    written.append(write_trajectories_plot(system, abstraction, runs, folder / files["plot"]))
    return written


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"


def _ci(ci: list[float] | None) -> str:
    return "n/a" if ci is None else f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"
