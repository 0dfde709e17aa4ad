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


# ----------------------------------------------------------------------------- cell states
def test_a_cell_without_a_ball_says_why_and_what_would_certify_it():
    from explorer.abstraction.invariant_form import make_form
    from explorer.report.cell_states import (
        ZERO_BAND,
        ZERO_BAND_FIX,
        cell_meaning,
        cell_meanings,
        zero_band,
    )
    from explorer.systems import get_system

    radii = {(i, j): 0.1 for i in range(8) for j in range(5)}  # given: no certificate runs
    radii.update({(0, 0): None, (0, 1): None, (0, 2): None})
    doc = synthetic_abstraction("gem", "8x5", radii=radii)
    cells = {tuple(c["index"]): c for c in doc["cells"]}
    cells[(0, 0)].update(A=None, b=None, reason="too few samples: 3 usable (z*, z) pairs")
    cells[(0, 1)]["certificate"] = {"status": "centre_unsafe",
                                    "counterexample": {"y": -0.9, "theta": -0.1}}
    a = Abstraction.load(doc)
    band = zero_band(a)
    # V1 = |psi* + atan(K d* / v)| is 0 on a line through the origin: the centre cells hold
    # it, the corner cells do not
    at_origin = a.position(tuple(a.cells[int(a.locate(np.array([0.01]),
                                                       np.array([0.001]))[0])].index))
    assert band[at_origin] and not band[a.position((0, 0))] and not band[a.position((7, 4))]
    meanings = cell_meanings(a, [0.0] * len(a.cells), "t", band)
    no_fit, centre, other = (meanings[a.position((0, k))] for k in range(3))
    assert (no_fit.kind, no_fit.cause) == ("no_ball", "no_fit") and "3 usable" in no_fit.reason
    assert centre.cause == "centre_unsafe" and "theta -5.73 deg" in centre.reason
    assert other.label == "no certified ball" and other.fix
    # a band cell without a ball gets the decrease form's reason and its fix
    no_ball = Abstraction.load({**doc, "cells": [{**c, "radius": None} for c in doc["cells"]]})
    meaning = cell_meaning(no_ball.cells[at_origin], None, in_zero_band=True)
    assert (meaning.reason, meaning.fix) == (ZERO_BAND, ZERO_BAND_FIX)
    assert "0 %" not in meaning.sentence() and "outside" not in meaning.sentence()
    # a ball: precise with a number, no data without; the sublevel form has no band
    ball = next(k for k, c in enumerate(a.cells) if c.has_ball)
    assert meanings[ball].kind == "precise" and meanings[ball].reason == ""
    assert cell_meanings(a, None, "t", band)[ball].kind == "no_data"
    sublevel = {**doc, "invariant_form": make_form(get_system("gem"), "V1", "sublevel").to_json()}
    assert not zero_band(Abstraction.load(sublevel)).any()


def test_cbmc_verdict_names_the_property_and_the_replay():
    from explorer.report.cell_states import cbmc_verdict

    assert cbmc_verdict(None) == "CBMC not run"
    assert cbmc_verdict({"result": "VERIFIED", "seconds": 3.0}) == "CBMC VERIFIED"
    failed = {"result": "FAILED", "property": "decrease", "counterexample": {
        "replay": "real", "cause": "mathematics", "detail": "fails in exact arithmetic"}}
    text = cbmc_verdict(failed)
    assert text.startswith("CBMC FAILED: property decrease") and "replays real" in text
    assert "fails in exact arithmetic" in text
    failed["counterexample"]["replay"] = "artefact"
    assert "an artefact of the encoding" in cbmc_verdict(failed)


def test_run_report_summary_names_each_failed_cell_and_how_to_open_the_run(tmp_path):
    from explorer.abstraction.model import write_abstraction
    from explorer.pipeline.report import write_run_report

    doc = synthetic_abstraction("agbot", "2x2", radii={(0, 0): None, (0, 1): 0.1,
                                                        (1, 0): "inf", (1, 1): 0.2})
    doc["cells"][1]["cbmc"] = {"result": "FAILED", "property": "unsafe", "seconds": 1.0,
                               "counterexample": {"state": [0.0, 0.1, 0.0], "percept": [0.1, 0.0],
                                                  "property": "unsafe", "replay": "artefact",
                                                  "cause": "encoding"}}
    doc["cells"][3]["cbmc"] = {"result": "VERIFIED", "seconds": 1.0, "counterexample": None}
    path = write_abstraction(tmp_path / "a.json", doc)
    out = write_run_report("agbot", "tiny", [{"abstraction": str(path)}], tmp_path / "r.html",
                           run_folder=tmp_path / "runs" / "agbot-tiny")
    text = out.read_text()
    summary = text[text.index("<h2>Summary"):text.index("<h2>Abstractions")]
    assert "3 of 4 cells have a certified safe ball" in summary
    assert "1 cells have no certified ball, which says nothing about the perception" in summary
    assert "CBMC checked 2 cells: FAILED 1, VERIFIED 1" in summary
    failed = next(line for line in summary.split("<li>") if line.startswith("FAILED"))
    assert "cell (0, 1)" in failed and "property unsafe" in failed and "artefact" in failed
    assert f"explorer view {tmp_path / 'runs' / 'agbot-tiny'}" in summary
