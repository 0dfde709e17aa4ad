"""The report layer: one painter and one look per cell state for every per-cell map, and
the one HTML page builder."""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from explorer.abstraction.model import Abstraction
from explorer.report.figures import agg_figure
from explorer.report.heatmap import CELL_STATES, STYLES, CellPaint, paint_cells
from explorer.report.html import HtmlPage, fmt, table
from explorer.report.loop_figures import draw_safety
from explorer.report.precision_maps import draw_precision, precision_paint
from explorer.verify._synthetic import synthetic_abstraction


@pytest.fixture(scope="module")
def abstraction():
    """AgBot 2x2: (0, 0) without a ball, (1, 1) without test pairs, two with precision."""
    radii = {(0, 0): None, (0, 1): 0.1, (1, 0): "inf", (1, 1): 0.2}
    doc = synthetic_abstraction("agbot", "2x2", radii=radii)
    numbers = {(0, 0): 0.0, (0, 1): 0.5, (1, 0): 0.9}
    for cell in doc["cells"]:
        value = numbers.get(tuple(cell["index"]))
        if value is not None:
            cell["precision"] = {"t": {"value": value, "n": 10, "inside": int(10 * value)}}
    return Abstraction.load(doc)


def hatches(ax) -> dict[str, int]:
    """How many patches carry each hatch."""
    out: dict[str, int] = {}
    for patch in ax.patches:
        if patch.get_hatch():
            out[patch.get_hatch()] = out.get(patch.get_hatch(), 0) + 1
    return out


def legend_labels(ax) -> list[str]:
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


def test_precision_map_states(abstraction):
    paint = precision_paint(abstraction, "t")
    assert [(p.state, p.value) for p in paint] == [
        ("no_ball", None), ("value", 0.5), ("value", 0.9), ("no_data", None)]
    ax = agg_figure(4, 3).add_subplot()
    draw_precision(ax, abstraction, "t")
    assert hatches(ax) == {STYLES["no_ball"].hatch: 1, STYLES["no_data"].hatch: 1}
    assert legend_labels(ax) == [STYLES["no_ball"].label, STYLES["no_data"].label]
    texts = sorted(t.get_text() for t in ax.texts)
    # numbers carry their unit; the no-ball cell has no precision to write (never "0%")
    assert texts == ["50%", "90%", STYLES["no_ball"].text]
    assert ax.get_xlim() == pytest.approx(abstraction.domain["y"])


def test_loop_map_and_widget_use_the_same_convention(abstraction):
    from explorer.ui.heatmap_widget import plot_heatmap

    # closed loop: every cell has runs, the no-ball cell keeps its rate under the hatch
    entries = [{"key": c.key, "certified": c.has_ball, "safe": {"rate": 0.25 + 0.25 * k}}
               for k, c in enumerate(abstraction.cells)]
    ax = agg_figure(4, 3).add_subplot()
    draw_safety(ax, abstraction, entries)
    assert hatches(ax) == {STYLES["no_ball"].hatch: 1}
    assert legend_labels(ax) == [STYLES["no_ball"].label]
    assert "25%" in [t.get_text() for t in ax.texts]
    # the notebook widget: precision from a grid, NaN where no samples
    ax = agg_figure(4, 3).add_subplot()
    grid = np.array([[0.0, 0.5], [0.9, np.nan]])
    plot_heatmap(ax, abstraction, grid, colorbar=False)
    assert hatches(ax) == {STYLES["no_ball"].hatch: 1, STYLES["no_data"].hatch: 1}
    assert legend_labels(ax) == [STYLES["no_ball"].label, STYLES["no_data"].label]


def test_outside_the_domain_and_unknown_states(abstraction):
    ax = agg_figure(4, 3).add_subplot()
    wide = {"y": (-0.5, 0.5), "theta": abstraction.domain["theta"]}
    cells = [CellPaint(c.bounds, 0.5, "value") for c in abstraction.cells]
    paint_cells(ax, cells, abstraction.domain, extent=wide)
    assert hatches(ax) == {STYLES["outside_domain"].hatch: 1}
    assert legend_labels(ax) == [STYLES["outside_domain"].label]
    assert ax.get_xlim() == pytest.approx((-0.5, 0.5))
    with pytest.raises(ValueError, match="unknown cell state"):
        paint_cells(ax, [CellPaint(abstraction.cells[0].bounds, None, "nowhere")],
                    abstraction.domain)
    assert set(STYLES) == set(CELL_STATES)


def test_html_page_escapes_and_writes_atomically(tmp_path):
    fig = agg_figure(2, 2)
    fig.add_subplot().plot([0, 1], [0, 1])
    page = HtmlPage("a <b> & c").heading("Numbers").note("x < y")
    page.raw(table(["cell", "radius"], [["(0, 0)", fmt(math.inf)], ["(0, 1)", fmt(None)]]))
    page.figure(fig, "a line")
    out = page.write(tmp_path / "sub" / "report.html")
    text = out.read_text()
    assert "<h1>a &lt;b&gt; &amp; c</h1>" in text and "x &lt; y" in text
    assert "<td>inf</td>" in text and "<td>–</td>" in text
    assert "data:image/png;base64," in text and "alt='a line'" in text
    assert [p.name for p in out.parent.iterdir()] == ["report.html"]


def test_run_report_reads_the_abstractions_through_the_model(abstraction, tmp_path):
    from explorer.abstraction.model import write_abstraction
    from explorer.pipeline.report import write_run_report

    doc = dict(abstraction.data)
    doc["precision"] = {"t": {"value": 0.6, "n": 30}}
    path = write_abstraction(tmp_path / "a.json", doc)
    out = write_run_report("agbot", "tiny", [{"abstraction": str(path)}], tmp_path / "r.html")
    text = out.read_text()
    assert "<title>explorer: " in text and "(tiny)</title>" in text
    # cells 4: r > 0 two (0.1, 0.2), inf one, none one
    assert ("<td>2x2</td><td>V1</td><td class='l'>decrease</td><td>4</td><td>2</td><td>0</td>"
            "<td>1</td><td>1</td>") in text
    assert "Precision heatmaps, V1" in text and text.count("data:image/png") == 1
