"""Pictures of ``explorer loop``: safety-rate heatmaps per mode and trajectories in (y, θ).

The heatmaps look like the precision heatmaps (``explorer.abstraction.heatmap``): cells as
rectangles on the (y, θ) plane, θ in degrees, Greens by the share of safe trajectories
started in the cell, the percentage written in small cells. Light grey dots: no runs from
the cell. Hatched: the cell has no certified radius (the abstraction promises nothing).
Figures use a bare Agg canvas, so a notebook's backend is left alone.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from explorer.closedloop.trajectories import Trajectories

COLOURS = {"real": "#1f77b4", "random": "#2ca02c", "adversarial": "#7b3fb5",
           "perfect": "#555555"}


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any, path: str | os.PathLike, dpi: int = 130) -> Path:
    from explorer.samples import atomic_write_bytes

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)


def draw_safety(ax: Any, document: dict[str, Any], cells: list[dict[str, Any]],
                what: str = "safe", cmap: str = "Greens") -> Any:
    """Draw the ``what`` rate of each start cell (entries of ``summary.json``) on ``ax``."""
    import matplotlib as mpl
    from matplotlib.patches import Rectangle

    from explorer.abstraction.heatmap import finish_axes

    colours = mpl.colormaps[cmap]
    norm = mpl.colors.Normalize(vmin=0.0, vmax=1.0)
    by_key = {c["key"]: c for c in cells}
    annotate = len(document["cells"]) <= 100
    for cell in document["cells"]:
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        tlo, thi = math.degrees(tlo), math.degrees(thi)
        key = "_".join(str(k) for k in cell["index"])
        entry = by_key.get(key)
        value = None if entry is None else entry[what]["rate"]
        if value is None:
            face, hatch, text = "#eeeeee", "..", ""
        else:
            face, hatch, text = colours(norm(value)), None, f"{100 * value:.0f}"
        ax.add_patch(Rectangle((ylo, tlo), yhi - ylo, thi - tlo, facecolor=face,
                               edgecolor="#999999", linewidth=0.4, hatch=hatch))
        if entry is not None and not entry["certified"]:
            ax.add_patch(Rectangle((ylo, tlo), yhi - ylo, thi - tlo, fill=False,
                                   edgecolor="#bbbbbb", linewidth=0.0, hatch="///"))
        if annotate and text:
            ax.text(0.5 * (ylo + yhi), 0.5 * (tlo + thi), text, ha="center", va="center",
                    fontsize=6, color="white" if value > 0.6 else "#333333")
    return finish_axes(ax, document, norm, colours)


def write_safety_heatmap(document: dict[str, Any], summary: dict[str, Any], mode: str,
                         path: str | os.PathLike) -> Path:
    """The safety-rate heatmap of one mode, as a PNG."""
    fig = _figure(6.4, 4.8)
    ax = fig.add_subplot()
    entry = summary["modes"][mode]
    mappable = draw_safety(ax, document, entry["cells"])
    fig.colorbar(mappable, ax=ax).set_label("share of trajectories that stay safe")
    overall = entry["overall"]["safe"]
    envs = summary["settings"]["environments"] if mode == "real" else []
    ax.set_title(
        f"{document['system']} {document['partition']['name']} {document['invariant']} · "
        f"closed loop: {mode}" + (f" ({len(envs)} environments)" if envs else "")
        + f"\n{summary['settings']['steps']} steps; safe {_pct(overall['rate'])} of "
        f"{overall['n']} (95 % CI {_ci(overall['ci95'])}); hatched: no certified radius",
        fontsize=8,
    )
    return _png(fig, path)


def draw_trajectories(ax: Any, system: Any, document: dict[str, Any], runs: Trajectories,
                      limit: int = 150) -> None:
    """Trajectories of one mode in the (y, θ) plane, the unsafe set shaded."""
    from matplotlib.patches import Rectangle

    (ylo, yhi), (tlo, thi) = (document["partition"]["domain"]["y"],
                              document["partition"]["domain"]["theta"])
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


def write_trajectories_plot(system: Any, document: dict[str, Any],
                            runs: dict[str, Trajectories], path: str | os.PathLike) -> Path:
    """One panel per mode: trajectories in (y, θ); red: unsafe set and unsafe runs;
    dashed: the partition's domain; dots: start states."""
    fig = _figure(4.2 * len(runs), 3.8)
    for k, t in enumerate(runs.values()):
        draw_trajectories(fig.add_subplot(1, len(runs), k + 1), system, document, t)
    fig.suptitle(f"{document['system']} {document['partition']['name']} "
                 f"{document['invariant']}: closed-loop trajectories", fontsize=9)
    return _png(fig, path)


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"


def _ci(ci: list[float] | None) -> str:
    return "n/a" if ci is None else f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"
