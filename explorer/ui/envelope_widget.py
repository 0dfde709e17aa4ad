"""The operating envelope's maps in the notebook: click a cell to inspect it, hover for its
numbers.

``EnvelopeMapView`` is the precision heatmap's widget (``heatmap_widget.HeatmapView``: one
picture, every cell's rectangle and hover text, the clicked cell outlined by the page)
showing an envelope map instead (``explorer.report.envelope_maps``): one environment's
precise / imprecise / undecided / no-ball cells with the images used written in each, or
each cell's worst environment. Hovering a cell shows its decision, images, interval and
e-values; a click calls ``CellExplorer.on_cell`` as the heatmap's does. The explorer must
hold an envelope (``CellExplorer(..., envelope=DIR)``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from explorer.errors import ExplorerError
from explorer.ui.heatmap_widget import HeatmapView

WORST = "worst environment"
"""The map choice of each cell's worst environment (the others are environment labels)."""
FIGSIZE = (6.8, 4.0)
"""Inches: wider than the precision heatmap's, for the decisions' legend under the map."""


def envelope_tip(row: Mapping[str, Any]) -> str:
    """A pair's numbers for a hover: decision, images inside of used, interval, e-values."""
    from explorer.report import units
    from explorer.ui.panel_evidence import envelope_text

    text = f"{row['environment']}: {envelope_text(row)}"
    if row.get("e_precise") is not None:
        text += (f"\ne-value precise {units.number(row['e_precise'])}, imprecise "
                 f"{units.number(row['e_imprecise'])}")
    return text


class EnvelopeMapView(HeatmapView):
    """An envelope map bound to a ``CellExplorer`` that holds an envelope.

    Args:
        explorer: the ``CellExplorer`` (``envelope=DIR`` given).
        environment: the map shown: an environment label of the envelope, or ``WORST``
            (default) for each cell's worst environment.
    """

    def __init__(self, explorer: Any, environment: str = WORST, **kwargs: Any) -> None:
        evidence = getattr(explorer, "evidence", None)
        if evidence is None or evidence.envelope is None:
            raise ExplorerError("the explorer holds no envelope: give it envelope=DIR (an "
                                "explorer envelope folder of its abstraction)")
        self.evidence = evidence
        self.environment = self._checked(environment)
        kwargs.setdefault("figsize", FIGSIZE)
        super().__init__(explorer, **kwargs)

    @property
    def choices(self) -> list[str]:
        """The maps there are: each cell's worst environment, then every environment."""
        return [WORST, *self.evidence.environments]

    def _checked(self, environment: str) -> str:
        if environment not in self.choices:
            raise ExplorerError(f"unknown environment {environment!r}; the envelope has "
                                f"{', '.join(self.choices)}")
        return environment

    def show(self, environment: str) -> None:
        """Show another map (an environment label, or ``WORST``)."""
        self.environment = self._checked(environment)
        self.redraw()

    def key(self) -> str:
        """What the numbers in the cells are, for beside the map."""
        from explorer.report.envelope_maps import worst_key

        if self.environment != WORST:
            return "Numbers in the cells: images used."
        return worst_key(self.evidence.envelope)

    def _paint(self) -> None:
        from explorer.report.envelope_maps import draw_envelope, draw_worst

        a = self.explorer.abstraction
        settings = self.evidence.envelope["settings"]
        if self.environment == WORST:
            draw_worst(self.ax, self.evidence.envelope, a)
        else:
            draw_envelope(self.ax, a, self.evidence.rows_of(self.environment))
        self.ax.set_title(f"{a.system} {a.partition_name}: envelope, {self.environment} "
                          f"(tau {settings['tau']:g}, alpha {settings['alpha']:g})",
                          fontsize=9)

    def hover_text(self, index: tuple[int, ...]) -> str:
        """The cell's envelope numbers: on the worst map its worst environment and every
        environment's decision, on an environment's map that pair's numbers."""
        from explorer.ui.panel_evidence import envelope_text, worst_text

        head = f"cell {tuple(index)}"
        rows = self.evidence.envelope_rows(index)
        if not rows:
            return f"{head}: not in the envelope"
        if self.environment == WORST:
            worst = self.evidence.worst(index)
            lines = [f"{head}: worst {worst_text(worst)}" if worst else head]
            return "\n".join(lines + [f"{r['environment']}: {envelope_text(r)}" for r in rows])
        row = next((r for r in rows if r["environment"] == self.environment), None)
        return f"{head}\n" + (envelope_tip(row) if row else "not in the envelope")
