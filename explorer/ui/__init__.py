"""The interactive explorer: click a heatmap cell and see why it fails.

    >>> from explorer.ui import CellExplorer, ExplorerApp
    >>> explorer = CellExplorer("abstraction.json", test_sets={"two_lane": "data/test2"})
    >>> view = explorer.on_cell(3, 4)          # plain data: numbers, images, trajectories
    >>> ExplorerApp(explorer, viewer=True)     # in JupyterLab

Parts:
    ``CellExplorer`` / ``CellView``    the click logic (``panel``), what it shows (``panel_model``)
    ``HeatmapView``                    click-to-inspect precision heatmap (``heatmap_widget``)
    ``EnvelopeMapView``                the same for an envelope's maps (``envelope_widget``)
    ``Evidence``                       an envelope's and a corner search's rows per cell
                                       (``evidence``; ``CellExplorer(envelope=, corners=)``)
    ``PerceptScatter``                 the paper's Figure 7 for a cell (``scatter``)
    ``Viewer3D``                       viser scene: road/field, poses, frustum, trajectories
    ``ExplorerApp``                    the ipywidgets layout tying them together (``widgets``)
    ``write_report``                   a self-contained HTML report (``report_html``)
    ``synthetic_study``                made-up samples and abstraction for tests and demos
    ``Study``                          a case study end to end for the notebooks (``study``)

Names are imported on first use, so ``import explorer.ui`` stays light (the command line
imports it to build its parser).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Abstraction": "explorer.abstraction.model",
    "SampleTable": "explorer.ui.model",
    "as_sample_table": "explorer.ui.model",
    "CellExplorer": "explorer.ui.panel",
    "CellView": "explorer.ui.panel_model",
    "CellSamples": "explorer.ui.panel_model",
    "CellImage": "explorer.ui.panel_model",
    "HeatmapView": "explorer.ui.heatmap_widget",
    "EnvelopeMapView": "explorer.ui.envelope_widget",
    "Evidence": "explorer.ui.evidence",
    "plot_heatmap": "explorer.ui.heatmap_widget",
    "heatmap_grid": "explorer.ui.heatmap_widget",
    "PerceptScatter": "explorer.ui.scatter",
    "plot_percept_scatter": "explorer.ui.scatter",
    "Viewer3D": "explorer.ui.viewer3d",
    "ExplorerApp": "explorer.ui.widgets",
    "write_report": "explorer.ui.report_html",
    "synthetic_study": "explorer.ui.synthetic",
    "Study": "explorer.ui.study",
    "notebook_scale": "explorer.ui.study",
    "SchematicImages": "explorer.ui.images",
    "default_images": "explorer.ui.images",
}

__all__ = [
    "Abstraction",
    "CellExplorer",
    "CellImage",
    "CellSamples",
    "CellView",
    "EnvelopeMapView",
    "Evidence",
    "ExplorerApp",
    "HeatmapView",
    "PerceptScatter",
    "SampleTable",
    "SchematicImages",
    "Study",
    "Viewer3D",
    "as_sample_table",
    "default_images",
    "heatmap_grid",
    "notebook_scale",
    "plot_heatmap",
    "plot_percept_scatter",
    "synthetic_study",
    "write_report",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'explorer.ui' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
