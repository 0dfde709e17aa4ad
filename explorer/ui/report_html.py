"""A self-contained HTML report for people without Jupyter.

One file, no network: figures as inline PNG (base64), tables as HTML, and the 3D scene of
a cell as viser's static export (``scene.as_html()``) inside an ``<iframe srcdoc>``.

    >>> write_report(explorer, "out/report.html", figures={"Figure 8": fig8})
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table.cells { border-collapse: collapse; font-size: 0.8em; }
table.cells td, table.cells th { border: 1px solid #ddd; padding: 2px 6px; text-align: right; }
table.cells th { background: #f4f4f4; }
.explorer-cell table { font-size: 0.85em; }
.images img { margin: 2px; border: 1px solid #ccc; }
.note { color: #666; font-size: 0.85em; }
iframe.scene { width: 100%; height: 560px; border: 1px solid #ccc; }
"""


def _png(figure: Any, dpi: int = 100) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _image_tag(image: np.ndarray, title: str = "") -> str:
    import cv2

    _ok, data = cv2.imencode(
        ".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 85]
    )
    encoded = base64.b64encode(data.tobytes()).decode("ascii")
    return (
        f"<img src='data:image/jpeg;base64,{encoded}' title='{html.escape(title)}' "
        f"width='{min(image.shape[1], 320)}'>"
    )


def _figure_tag(figure: Any, alt: str) -> str:
    return f"<img src='data:image/png;base64,{_png(figure)}' alt='{html.escape(alt)}'>"


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf"
        if math.isnan(value):
            return "–"
        return f"{value:.3g}"
    return html.escape(str(value))


def cells_table(explorer: Any) -> str:
    """All cells: bounds, radius, estimate, CBMC, precision per test set."""
    names = explorer.test_set_names
    head = (
        "<tr><th>cell</th><th>y (m)</th><th>theta (deg)</th><th>radius</th>"
        "<th>estimate</th><th>CBMC</th>"
        + "".join(f"<th>precision {html.escape(n)}</th>" for n in names)
        + "</tr>"
    )
    grids = {n: explorer.precision_grid(n) for n in names}
    rows = []
    for cell in explorer.abstraction.cells:
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        prec = []
        for n in names:
            v = grids[n][cell.index] if len(cell.index) == 2 else math.nan
            prec.append(f"<td>{'–' if not np.isfinite(v) else f'{100 * v:.0f} %'}</td>")
        rows.append(
            f"<tr><td>{cell.index}</td><td>[{ylo:+.2f}, {yhi:+.2f}]</td>"
            f"<td>[{math.degrees(tlo):+.1f}, {math.degrees(thi):+.1f}]</td>"
            f"<td>{_fmt(cell.radius)}</td><td>{_fmt(cell.radius_estimate)}</td>"
            f"<td>{_fmt((cell.cbmc or {}).get('result'))}</td>{''.join(prec)}</tr>"
        )
    return f"<table class='cells'>{head}{''.join(rows)}</table>"


def pick_cells(explorer: Any, count: int = 3) -> list[tuple[int, int]]:
    """Cells worth a close look: the lowest and the highest precision with samples."""
    grid = explorer.precision_grid()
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
        include_3d: embed the 3D scene of the first detailed cell (viser static export).
        viewer: a running ``Viewer3D`` to export from; default a temporary one.
    """
    import matplotlib.pyplot as plt

    from explorer.ui.heatmap_widget import plot_heatmap
    from explorer.ui.scatter import plot_percept_scatter

    a = explorer.abstraction
    title = title or f"{explorer.system.title}: abstraction {a.partition_name} {a.invariant}"
    cells = list(cells) if cells is not None else pick_cells(explorer)
    parts = [f"<h1>{html.escape(title)}</h1>"]
    synthetic = " (synthetic data: not a real study)" if a.data.get("synthetic") else ""
    parts.append(
        f"<p class='note'>system {html.escape(a.system)}; partition {a.partition_name}; "
        f"invariant {html.escape(a.invariant)}; norm {html.escape(a.norm)}; "
        f"{len(a.cells)} cells; source {html.escape(a.source or 'in memory')}{synthetic}; "
        f"written {datetime.now(UTC):%Y-%m-%d %H:%M} UTC.</p>"
    )
    if notes:
        parts.append(f"<p>{html.escape(notes)}</p>")

    # Heatmaps per test set.
    parts.append("<h2>Precision heatmaps</h2><div>")
    for name in explorer.test_set_names:
        with plt.ioff():
            fig = plt.figure(figsize=(5.0, 3.6), layout="constrained")
        plot_heatmap(
            fig.add_subplot(1, 1, 1),
            a,
            explorer.precision_grid(name),
            title=f"{a.partition_name} {a.invariant}, {name}",
        )
        parts.append(_figure_tag(fig, f"heatmap {name}"))
        plt.close(fig)
    parts.append(
        "</div><p class='note'>Darker green: a larger share of the test set's "
        "percepts lie inside the cell's proven-safe ball. Hatched: no safe ball. "
        "Grey: no test samples.</p>"
    )
    for caption, fig in (figures or {}).items():
        parts.append(f"<h2>{html.escape(caption)}</h2>{_figure_tag(fig, caption)}")

    # Cells in detail. Each is selected in turn to gather its view; the user's selection
    # (the panel, the heatmap mark) is restored afterwards, so writing a report from a
    # notebook does not move what the user is looking at.
    selected = explorer.current.index if explorer.current is not None else None
    try:
        first_view = None
        for index in cells:
            view = explorer.on_cell(*index)
            explorer.wait_trajectories()
            first_view = first_view or view
            parts.append(f"<h2>{html.escape(view.title)}</h2>")
            parts.append(view.html_table(title=False))
            if view.images:
                tags = [
                    _image_tag(
                        im.image,
                        f"{im.test_set} row {im.row}: {'in ball' if im.inside else 'outside'}",
                    )
                    for im in view.images
                ]
                parts.append("<div class='images'>" + "".join(tags) + "</div>")
                parts.append(
                    "<p class='note'>Re-rendered from the sample records. Magenta: "
                    "lines where the percept puts them; cyan: where they are.</p>"
                )
            fig = plot_percept_scatter(view, explorer.test_set)
            parts.append(_figure_tag(fig, f"percept scatter {view.index}"))
            plt.close(fig)

        if include_3d and first_view is not None:
            own = viewer is None
            if own:
                from explorer.ui.viewer3d import Viewer3D

                viewer = Viewer3D(explorer.system, port=_free_port())
            try:
                # first_view got its trajectories in place while the loop waited for them
                viewer.show(first_view)
                scene_html = viewer.as_html()
            finally:
                if own:
                    viewer.close()
            parts.append(f"<h2>3D scene of {html.escape(first_view.title)}</h2>")
            parts.append(
                "<p class='note'>Drag to orbit. Boxes: the cell's test samples "
                "(green in the ball, red outside); lines: closed-loop runs from the cell "
                "(blue perfect perception, orange CNN, purple the abstraction's worst "
                "case, red where unsafe); red strips: the unsafe set.</p>"
            )
            parts.append(
                f"<iframe class='scene' srcdoc=\"{html.escape(scene_html, quote=True)}\"></iframe>"
            )
    finally:
        if selected is not None and (explorer.current is None
                                     or explorer.current.index != selected):
            explorer.on_cell(*selected)
    parts.append("<h2>All cells</h2>" + cells_table(explorer))

    document = (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"
        + "\n".join(parts)
        + "</body></html>"
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(dir=out.parent, suffix=".html.tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(document)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
