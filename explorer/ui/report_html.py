"""A self-contained HTML report for people without Jupyter.

One file, no network: figures as inline PNG (base64), tables as HTML, and the 3D scene of
a cell as viser's static export (``scene.as_html()``) inside an ``<iframe srcdoc>``.

    >>> write_report(explorer, "out/report.html", figures={"Figure 8": fig8})
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from explorer.report.cell_states import legend_lines
from explorer.report.html import HtmlPage, escape, figure_tag, fmt, jpeg_tag, table
from explorer.report.summary import abstraction_summary
from explorer.ui.images import image_label
from explorer.ui.panel_model import caption_mark

SCENE_NOTE = (
    "<p class='note'>Drag to orbit. Boxes: the cell's test samples "
    "(green in the ball, red outside; grey where the cell has no certified ball); lines: "
    "closed-loop runs from the cell (blue perfect perception, orange CNN, purple the "
    "abstraction's worst case, red where unsafe); red strips: the unsafe set; the blue grid "
    "before the start: the partition, the cell outlined in magenta.</p>"
)


def cells_table(explorer: Any) -> str:
    """All cells: bounds, radius, estimate, CBMC, precision per test set."""
    names = explorer.test_set_names
    header = ["cell", "y (m)", "theta (deg)", "radius", "estimate", "CBMC"]
    header += [f"precision {escape(n)}" for n in names]
    grids = {n: explorer.precision_grid(n) for n in names}
    rows = []
    for cell in explorer.abstraction.cells:
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        prec = []
        for n in names:
            v = grids[n][cell.index] if len(cell.index) == 2 else math.nan
            prec.append("–" if not np.isfinite(v) else f"{100 * v:.0f} %")
        rows.append([
            str(cell.index), f"[{ylo:+.2f}, {yhi:+.2f}]",
            f"[{math.degrees(tlo):+.1f}, {math.degrees(thi):+.1f}]",
            fmt(cell.radius), fmt(cell.radius_estimate), fmt((cell.cbmc or {}).get("result")),
            *prec,
        ])
    return table(header, rows, css="cells")


def pick_cells(explorer: Any, count: int = 3) -> list[tuple[int, int]]:
    """Cells worth a close look: the cell of the corner witness furthest outside its ball
    (where the explorer has witnesses), then the lowest and the highest precision among
    the cells with a certified ball and samples (a cell without a ball has no precision
    to be low)."""
    chosen = _precision_cells(explorer, count)
    evidence = getattr(explorer, "evidence", None)
    witnessed = [] if evidence is None else [
        tuple(int(k) for k in w.cell.split(",")) for w in evidence.all_witnesses()[:1]]
    return list(dict.fromkeys(witnessed + chosen))


def _precision_cells(explorer: Any, count: int) -> list[tuple[int, int]]:
    grid = explorer.precision_grid().copy()
    for cell in explorer.abstraction.cells:
        if len(cell.index) == 2 and not cell.has_ball:
            grid[cell.index] = np.nan
    finite = np.argwhere(np.isfinite(grid))
    if not len(finite):
        return [tuple(explorer.abstraction.cells[0].index[:2])]
    order = finite[np.argsort(grid[tuple(finite.T)])]
    low = [tuple(int(v) for v in p) for p in order[: (count + 1) // 2]]
    high = [tuple(int(v) for v in p) for p in order[::-1][: count // 2]]
    out: list[tuple[int, int]] = []
    for p in low + high:
        if p not in out:
            out.append(p)
    return out


def write_report(
    explorer: Any,
    path: str | os.PathLike,
    *,
    cells: Sequence[tuple[int, int]] | None = None,
    figures: Mapping[str, Any] | None = None,
    title: str | None = None,
    include_3d: bool = True,
    viewer: Any = None,
    notes: str = "",
) -> Path:
    """Write a self-contained HTML report of ``explorer`` to ``path`` (atomically).

    Args:
        cells: cells shown in detail (numbers, images, scatter); default ``pick_cells``.
        figures: extra figures by caption (e.g. the heatmap grids of Figures 8-10).
        include_3d: embed the 3D scene of every detailed cell (viser's static export, about
            0.85 MB each: its viewer code is most of it).
        viewer: a running ``Viewer3D`` to export from; default a temporary one.

    An explorer given an envelope (``envelope=DIR``) adds its maps and guarantee; one given
    corner witnesses (``corners=DIR``) shows them first in each detailed cell.
    """
    import matplotlib.pyplot as plt

    from explorer.ui.heatmap_widget import plot_heatmap
    from explorer.ui.scatter import plot_percept_scatter

    a = explorer.abstraction
    title = title or f"{explorer.system.title}: abstraction {a.partition_name} {a.invariant}"
    cells = list(cells) if cells is not None else pick_cells(explorer)
    page = HtmlPage(title)
    parts = page.parts
    synthetic = " (synthetic data: not a real study)" if a.data.get("synthetic") else ""
    page.note(
        f"system {a.system}; partition {a.partition_name}; invariant {a.invariant}; "
        f"norm {a.norm}; {len(a.cells)} cells; source {a.source or 'an abstraction given as data'}{synthetic}; "
        f"written {datetime.now(UTC):%Y-%m-%d %H:%M} UTC."
    )
    if notes:
        page.paragraph(notes)
    page.heading("Summary").raw("<ul>" + "".join(
        f"<li>{item}</li>" for item in abstraction_summary(a)) + "</ul>")

    # One section per test set: its heatmap (extra figures follow under their captions).
    for name in explorer.test_set_names:
        with plt.ioff():
            fig = plt.figure(figsize=(5.0, 3.6), layout="constrained")
        plot_heatmap(
            fig.add_subplot(1, 1, 1),
            a,
            explorer.precision_grid(name),
            title=f"{a.partition_name} {a.invariant}, {name}",
        )
        page.heading(f"Precision heatmap, test set {name}")
        parts.append(figure_tag(fig, f"heatmap {name}", dpi=100))
        plt.close(fig)
        parts.append(
            "<p class='note'>" + " ".join(f"{escape(line)}." for line in legend_lines(
                ("precise", "no_ball", "outside_invariant", "no_data"))) + "</p>"
        )
    for caption, fig in (figures or {}).items():
        page.heading(caption).figure(fig, caption, dpi=100)
    envelope_section(page, explorer)

    # Cells in detail, each with its 3D scene. Each is selected in turn to gather its view;
    # the user's selection (the panel, the heatmap mark) is restored afterwards, so writing
    # a report from a notebook does not move what the user is looking at.
    selected = explorer.current.index if explorer.current is not None else None
    own = include_3d and viewer is None
    if own:
        from explorer.ui.viewer3d import Viewer3D

        # with the explorer (its test samples are the scene's boxes), not following it
        viewer = Viewer3D(explorer.system, explorer=explorer, follow=False, port=_free_port())
    try:
        for index in cells:
            view = explorer.on_cell(*index)
            explorer.wait_trajectories()  # the view gets its trajectories in place
            page.heading(view.title)
            parts.append(view.html_table(title=False))
            parts.append(witness_images(view))
            if view.images:
                has_ball = view.meaning().kind not in ("no_ball", "outside_invariant")
                tags = [
                    jpeg_tag(
                        im.image,
                        f"{image_label(k)}, {im.test_set} row {im.row}: "
                        f"{caption_mark(im.inside, has_ball)[0]}",
                    )
                    for k, im in enumerate(view.images)
                ]
                parts.append("<div class='images'>" + "".join(tags) + "</div>")
                parts.append(
                    "<p class='note'>Re-rendered from the sample records. Magenta: "
                    "lines where the percept puts them; cyan: where they are.</p>"
                )
            fig = plot_percept_scatter(view, explorer.test_set)
            parts.append(figure_tag(fig, f"percept scatter {view.index}", dpi=100))
            plt.close(fig)
            if include_3d:
                viewer.show(view)
                scene_html = viewer.as_html()
                parts.append(f"<h3>3D scene of {escape(view.title)}</h3>{SCENE_NOTE}")
                parts.append(
                    f"<iframe class='scene' loading='lazy' "
                    f"srcdoc=\"{escape(scene_html, quote=True)}\"></iframe>"
                )
    finally:
        if own:
            viewer.close()
        if selected is not None and (explorer.current is None
                                     or explorer.current.index != selected):
            explorer.on_cell(*selected)
    page.heading("All cells").raw(cells_table(explorer))
    return page.write(path)


def envelope_section(page: HtmlPage, explorer: Any) -> None:
    """The explorer's envelope (``CellExplorer(..., envelope=DIR)``): its guarantee in one
    sentence, the map of each cell's worst environment, then every environment's map."""
    from explorer.report.envelope_maps import envelope_figure, worst_figure

    evidence = getattr(explorer, "evidence", None)
    if evidence is None or evidence.envelope is None:
        return
    document, a = evidence.envelope, explorer.abstraction
    settings = document["settings"]
    page.heading("Operating envelope")
    page.paragraph(evidence.guarantee)
    page.note(f"explorer envelope: tau {settings['tau']:g}, alpha {settings['alpha']:g}, "
              f"rule {settings['rule']}, at most {settings['budget']} images per cell and "
              f"environment; {document['totals']['images']} images used. "
              + str(document["interval"]) + ".")
    figures = [(worst_figure(document, a), "envelope: the worst environment per cell")]
    figures += [(envelope_figure(document, a, env), f"envelope {env}")
                for env in evidence.environments]
    for fig, alt in figures:
        page.figure(fig, alt, dpi=100)


def witness_images(view: Any) -> str:
    """The cell's corner witnesses' images with their captions ("" without)."""
    from explorer.ui.panel_evidence import TARGETED

    evidence = view.evidence
    if evidence is None or not any(image is not None for image in evidence.images):
        return ""
    tags = [jpeg_tag(image, f"corner witness {k + 1}, {w.environment}: distance / radius "
                     f"{fmt(w.objective)}")
            for k, (w, image) in enumerate(zip(evidence.witnesses, evidence.images))
            if image is not None]
    return (f"<p class='note'>Corner witnesses: {escape(TARGETED)}.</p>"
            "<div class='images'>" + "".join(tags) + "</div>")


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
