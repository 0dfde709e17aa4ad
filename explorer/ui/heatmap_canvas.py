"""The heatmap's page side: a picture, every cell's rectangle and hover text, the selection.

``HeatmapCanvas`` is an anywidget: its script (``heatmap_widget.js``) draws the picture on a
canvas and, on a mouse press, finds the cell under the pointer, outlines it at once and
sends ``{"type": "click", "index": [...]}`` to the kernel; hovering shows the cell's text.
Neither waits for the kernel. The kernel answers each click with ``{"type": "done",
"index": [...]}`` after setting ``selected``; until then the page keeps its own outline
(a ``selected`` of an earlier click would move it back for a moment). ``explorer.ui.
heatmap_widget.HeatmapView`` fills the traits from a ``CellExplorer``.
"""

from __future__ import annotations

from pathlib import Path

import anywidget
import traitlets


class HeatmapCanvas(anywidget.AnyWidget):
    """Traits (all synced):

    * ``picture``: the heatmap as PNG bytes;
    * ``pixel_ratio``: the picture's pixels per CSS pixel (the page shows it at its pixel
      size divided by this, so a picture drawn at 2x stays sharp on a HiDPI screen);
    * ``cells``: one ``{"index": [i, j, ...], "rect": [left, top, right, bottom], "tip":
      str}`` per cell, rectangles in picture pixels from the top left (a point belongs to
      the first rectangle with ``left <= x < right`` and ``top <= y < bottom``);
    * ``selected``: the outlined cell's index (``[]``: none);
    * ``outline``: ``{"colour": "#rrggbb", "width": pixels}``.
    """

    _esm = Path(__file__).with_name("heatmap_widget.js")
    _css = """
.explorer-heatmap { position: relative; display: inline-block; line-height: 0; }
.explorer-heatmap-canvas { display: block; cursor: pointer; }
.explorer-heatmap-tip { position: absolute; display: none; pointer-events: none;
  white-space: pre; font: 11px sans-serif; line-height: 1.35; color: #222;
  background: rgba(255, 255, 255, 0.92); border: 1px solid #999; border-radius: 4px;
  padding: 2px 6px; }
"""
    picture = traitlets.Bytes(b"").tag(sync=True)
    pixel_ratio = traitlets.Float(1.0).tag(sync=True)
    cells = traitlets.List().tag(sync=True)
    selected = traitlets.List(traitlets.Int()).tag(sync=True)
    outline = traitlets.Dict().tag(sync=True)
