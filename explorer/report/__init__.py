"""The report layer: every picture and page made from an abstraction and its results.

It sits above the stages it draws (abstraction, verify, closed loop) and below the UI and
the pipeline, which use it:

    ``heatmap``          the one per-cell painter and its cell states (``CellState``, ``STYLES``)
    ``precision_maps``   precision heatmaps and the paper's grid of them (Figures 8-10)
    ``loop_figures``     closed-loop safety-rate heatmaps and (y, θ) trajectory plots
    ``html``             the one HTML page builder (inline figures, tables, atomic write)
    ``figures``          Agg figures, PNG bytes and atomic PNG files

    >>> from explorer.report import write_heatmap
    >>> write_heatmap("abstraction.json", "two_lane", "heatmap.png")
"""

from explorer.report.heatmap import CELL_STATES as CELL_STATES
from explorer.report.heatmap import STYLES as STYLES
from explorer.report.heatmap import CellPaint as CellPaint
from explorer.report.heatmap import CellState as CellState
from explorer.report.heatmap import paint_cells as paint_cells
from explorer.report.html import HtmlPage as HtmlPage
from explorer.report.loop_figures import write_loop_figures as write_loop_figures
from explorer.report.precision_maps import draw_precision as draw_precision
from explorer.report.precision_maps import precision_grid_figure as precision_grid_figure
from explorer.report.precision_maps import write_heatmap as write_heatmap

__all__ = [
    "CELL_STATES", "STYLES", "CellPaint", "CellState", "HtmlPage", "draw_precision",
    "paint_cells", "precision_grid_figure", "write_heatmap", "write_loop_figures",
]
