"""The panel's, the viewer's and the heatmaps' layout and behaviour, each rule pinned by a test.

Synthetic studies (``explorer.ui.synthetic``) stand in for rendered data; no browser here
(``tests/test_browser.py`` has what only Chromium shows).
"""

from __future__ import annotations

import re
import socket
import threading

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

from explorer.report import units
from explorer.report.cell_states import ZERO_BAND
from explorer.ui.images import SchematicImages
from explorer.ui.panel import CellExplorer, note_text
from explorer.ui.synthetic import synthetic_study

HIGHLIGHT = (230, 0, 126)  # the heatmap outline's colour, #e6007e


@pytest.fixture(scope="module")
def gem_study():
    return synthetic_study("gem", (8, 5), per_cell_train=30, per_cell_test=16, seed=5)


@pytest.fixture()
def explorer(gem_study):
    doc, train, tests = gem_study
    return CellExplorer(doc, tests, train=train, images=SchematicImages("gem", (160, 80)),
                        n_images=3, horizon_s=2.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- wording
def test_units_module_writes_lengths_angles_shares():
    assert units.interval(-0.5, 0.25, "m") == "[-0.500, +0.250] m"
    assert units.interval(-0.1, 0.1, "deg") == "[-5.73, +5.73] deg"
    assert units.percent(0.553) == "55.3 %" and units.percent(None) == "n/a"
    assert units.radius(None, rigorous=False) == "none (no safe ball)"
    assert units.radius(0.123456, rigorous=False) == "0.1235, not rigorous"
    assert units.percept_error([0.0123, 0.01]) == "d 0.012 m, psi 0.57 deg"
    # percepts without a lane (NaN) are counted, not averaged into "nan"
    errors = np.array([[0.0123, -0.01], [np.nan, np.nan]])
    assert units.mean_percept_error(errors) == (
        "d 0.012 m, psi 0.57 deg (1 of 2 percepts found no lane)")


def test_panel_rows_have_units_and_no_raw_numbers(explorer):
    no_ball = next(c for c in explorer.abstraction.cells if c.radius is None)
    rows = dict(explorer.on_cell(*no_ball.index).summary())
    assert rows["radius (certified)"] == "none (no safe ball)"  # not "... (not rigorous)"
    assert rows["theta"].endswith(" deg") and rows["y"].endswith(" m")
    for cell in explorer.abstraction.cells[:12]:
        for label, value in explorer.on_cell(*cell.index).summary():
            assert not re.search(r"\d\.\d{6,}", value), (label, value)  # no 17-digit floats
            assert "{" not in value and "'" not in value, (label, value)  # no raw dicts
            if label.startswith("precision"):  # a cell without a ball has no "0 %"
                assert ("%" in value or value == "no samples") == cell.has_ball, value


def test_notes_give_theta_in_degrees():
    note = "the centre percept itself breaks the invariant at state y=0.25, theta=-0.1 of the cell"
    assert note_text(note) == ("the centre percept itself breaks the invariant at state "
                               "y=0.25, theta=-5.73 deg of the cell")


# ----------------------------------------------------------------------------- heatmaps
def test_heatmap_numbers_and_colour_bar_are_percent(explorer):
    from explorer.ui.heatmap_widget import HeatmapView

    heat = HeatmapView(explorer)
    try:
        ax = heat.ax
        numbers = [t.get_text() for t in ax.texts if re.fullmatch(r"\d+%", t.get_text())]
        assert numbers, [t.get_text() for t in ax.texts]
        bar = heat.colorbar
        ticks = [bar.ax.yaxis.get_major_formatter()(v) for v in (0.0, 0.5, 1.0)]
        assert ticks == ["0%", "50%", "100%"]
    finally:
        heat.close()


def _outline_pixels(png: bytes) -> int:
    """Pixels of the outline colour in a PNG."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    return int((np.abs(image.astype(int) - np.array(HIGHLIGHT)).sum(axis=-1) < 60).sum())


def test_outline_moves_after_a_test_set_change(explorer):
    # click (3, 1), switch the test set, click (0, 0): only (0, 0) stays outlined. The page
    # draws the outline of ``selected`` over a picture that never holds one (the stale
    # outline was a picture that kept it).
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(3, 1))
    try:
        widget = app.heatmap.widget
        assert widget.selected == [3, 1] and _outline_pixels(widget.picture) == 0
        before = widget.picture
        app.test_dropdown.value = next(n for n in explorer.test_set_names
                                       if n != explorer.test_set)
        assert widget.picture != before and _outline_pixels(widget.picture) == 0
        assert widget.selected == [3, 1]
        app.click(0, 0)
        assert widget.selected == [0, 0]
    finally:
        app.close()


def test_selected_follows_every_route_to_a_cell(explorer):
    """The page moves the outline to ``selected``: code, the viewer's Next cell and a
    click set it; a click sends the page no picture (only the selection)."""
    from explorer.ui.viewer3d import Viewer3D
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(3, 1))
    widget = app.heatmap.widget
    changes = []
    widget.observe(lambda change: changes.append(change["name"]),
                   names=["picture", "cells", "selected"])
    viewer = Viewer3D("gem", explorer=explorer, port=_free_port())
    try:
        explorer.on_cell(2, 2)
        assert widget.selected == [2, 2]
        viewer._step_cell(+1)
        assert widget.selected == list(explorer.current.index) != [2, 2]
        app.click(5, 1)
        assert widget.selected == [5, 1]
        assert changes == ["selected"] * 3
    finally:
        viewer.close()
        app.close()


# ----------------------------------------------------------------------------- the panel
def test_panel_has_no_timing_line_and_numbers_images_from_one(explorer):
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer)
    try:
        app.click(2, 2)
        assert "ms" not in app.status.value
        assert [label for label, _ in app.image_select.options] == ["image 1", "image 2",
                                                                   "image 3"]
        assert "<b>image 1</b>" in app.captions[0].value
        assert app.image_select.style.button_width == "auto"  # labels are not cut
        for box in app.image_row.children:  # each image stays inside its column
            assert box.layout.overflow == "hidden"
        assert all(im.layout.width == "100%" and im.layout.margin == "0px"
                   for im in app.image_widgets)
    finally:
        app.close()


def test_cnn_button_is_busy_while_the_loop_runs(gem_study):
    from explorer.ui.widgets import ExplorerApp

    doc, train, tests = gem_study
    release = threading.Event()
    calls = []

    def perceive(states):  # perfect perception, held up until the test lets it go
        release.wait(30)
        calls.append(len(states))
        return np.column_stack([-states[:, 1], -states[:, 2]])

    ex = CellExplorer(doc, tests, train=train, images=False, perceive=perceive, horizon_s=0.5)
    app = ExplorerApp(ex, start=(4, 2))
    try:
        app.run_cnn()
        assert app.cnn_button.disabled and app.cnn_progress.layout.visibility == "visible"
        assert "running" in app.status.value
        release.set()
        app._cnn_thread.join(30)
        assert not app.cnn_button.disabled and app.cnn_progress.layout.visibility == "hidden"
        assert app.cnn_progress.value == app.cnn_progress.max == ex.steps == len(calls)
        assert "cnn" in ex.current.trajectories
    finally:
        release.set()
        app.close()


def test_the_scatter_draws_on_an_agg_canvas(explorer):
    """The scatter, sent as a PNG, draws on a plain Agg canvas whatever the backend: an
    interactive canvas would send the page every draw as well."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(3, 1))
    try:
        assert type(app.scatter.figure.canvas) is FigureCanvasAgg
        app.click(1, 2)
        assert explorer.current.index == (1, 2) and app.scatter_image.value[:4] == b"\x89PNG"
    finally:
        app.close()


def test_viewer_legend_time_slider_camera_and_test_sets(explorer):
    from explorer.ui.viewer3d import COLOURS, Viewer3D, legend_html

    with Viewer3D("gem", explorer=explorer, port=_free_port()) as viewer:
        view = explorer.on_cell(4, 2)
        assert "cnn" not in viewer._toggles  # no perception in the loop: no toggle for it
        assert max(COLOURS["cnn"][1:]) < 100  # orange, not the yellow of the centre line
        legend = legend_html()
        for rgb in (COLOURS["perfect"], COLOURS["cnn"], COLOURS["worst_case"]):
            assert f"rgb{tuple(rgb)}" in legend
        # the level set only where there is one (sublevel form), not for the paper's form
        assert "level set" not in legend and "level set" not in viewer._legend.content
        # the status line first; a no-ball cell's poses are grey, not red "outside"
        assert viewer._md.content.startswith("**Cell (4, 2)**")
        assert "no certified ball" in viewer._md.content and "| A |" in viewer._details.content
        colours = viewer._layers["poses"].batched_colors
        assert (np.asarray(colours) == COLOURS["no_ball"]).all()
        assert viewer._sample.value == 1  # images numbered from 1, as in the notebook
        full = len(viewer._layers["perfect:lines"].points)
        viewer._time.value = viewer._time.max / 2
        viewer._show_trajectories(view)
        assert 0 < len(viewer._layers["perfect:lines"].points) < full
        position, look_at = viewer.cell_camera(view)
        assert position[2] > 0 and abs(look_at[1] - np.mean(view.bounds["y"])) < 1.0
        picture = viewer._heatmap.image
        assert picture.ndim == 3 and (np.abs(picture.astype(int) - HIGHLIGHT).sum(-1) < 30).any()
        other = next(n for n in explorer.test_set_names if n != explorer.test_set)
        viewer.choose_test_set(other)
        assert explorer.test_set == other and explorer.current.index == (4, 2)
        assert set(viewer._heatmaps) == set(explorer.test_set_names)


def test_viewer_next_cell_updates_its_scene_nodes_in_place_text_first(explorer):
    """Next cell moves the poses, trajectories, frustum and map outline of the nodes it
    has (property updates), adds and removes none, and sends the cell's text in a window
    of its own before the scene changes (in the browser those cost frames)."""
    from viser import _messages

    from explorer.ui.viewer3d import Viewer3D

    with Viewer3D("gem", explorer=explorer, port=_free_port()) as viewer:
        explorer.on_cell(4, 2)
        sent = []
        interface = viewer.server.scene._websock_interface
        queue, flush = interface.queue_message, interface.flush
        interface.queue_message = lambda message: (sent.append(message), queue(message))
        interface.flush = lambda: (sent.append("flush"), flush())
        viewer._step_cell(+1)
        assert explorer.current.index == (4, 3) and viewer.shown("frustum")
        created = [type(m).__name__ for m in sent
                   if isinstance(m, (_messages._CreateSceneNodeMessage,
                                     _messages.RemoveSceneNodeMessage))]
        assert created == []
        updated = {m.name for m in sent if isinstance(m, _messages.SceneNodeUpdateMessage)}
        assert {"/cell/poses", "/cell/camera", "/map/cell"} <= updated
        text = next(k for k, m in enumerate(sent) if isinstance(m, _messages.GuiUpdateMessage)
                    and "Cell (4, 3)" in str(m.updates))
        scene = next(k for k, m in enumerate(sent) if isinstance(m, _messages.SceneNodeUpdateMessage))
        assert text < sent.index("flush") < scene


def test_viewer_world_lights_maps_cells_on_a_board_and_embeds_narrow(explorer, monkeypatch):
    """The world has no environment map (in software WebGL it costs every pixel of every
    frame) but an ambient light; the partition map is a board above the road with blue
    cell lines on it, not grey lines on the asphalt (which read as a crosswalk). Embedded
    in a notebook (``iframe``), the panel narrows to EMBEDDED_PANEL_PX (at its usual width
    it covered a third of the scene) in a 600 px frame (ExplorerApp's too)."""
    import inspect

    from viser import _messages
    from viser.infra._infra import WebsockServer

    from explorer.ui.viewer3d import EMBEDDED_PANEL_PX, Viewer3D
    from explorer.ui.viewer_world import MAP_LINE_RGB, cell_outline
    from explorer.ui.widgets import ExplorerApp

    sent = []
    queue = WebsockServer.queue_message
    monkeypatch.setattr(WebsockServer, "queue_message",
                        lambda self, message: (sent.append(message), queue(self, message)))
    with Viewer3D("gem", explorer=explorer, port=_free_port()) as viewer:
        maps = [m for m in sent if isinstance(m, _messages.EnvironmentMapMessage)]
        assert maps and maps[-1].hdri_data is None
        assert any(isinstance(m, _messages.AmbientLightMessage) and m.props.intensity > 0
                   for m in sent)
        named = {getattr(m, "name", None): m for m in sent
                 if isinstance(m, (_messages.BoxMessage, _messages.LineSegmentsMessage))}
        board, cells = named["/map/board"], named["/map/cells"]
        assert tuple(cells.props.colors.reshape(-1, 3)[0]) == MAP_LINE_RGB
        placed = {m.name: m.position for m in sent
                  if isinstance(m, _messages.SetPositionMessage)}
        road_top = max(z for name, (_, _, z) in placed.items()
                       if name.startswith("/world/marking"))
        points = np.concatenate([cell_outline(explorer.abstraction, c, 0.0)
                                 for c in explorer.abstraction.cells]).reshape(-1, 3)
        half = np.array(board.props.dimensions[:2]) / 2
        position = placed["/map/board"]
        assert road_top < position[2] < cells.props.points[..., 2].min()
        assert (np.abs(points[:, :2] - np.array(position[:2])) <= half).all()

        def widths() -> list[float]:  # None: viser's own reset to its default width
            return [m.width for m in sent if isinstance(m, _messages.GuiSetPanelWidthMessage)
                    and m.width is not None]

        assert widths() == []
        frame = viewer.iframe().value
        assert widths() == [EMBEDDED_PANEL_PX] and EMBEDDED_PANEL_PX <= 250
        assert "height:600px" in frame and viewer.url in frame
    assert inspect.signature(ExplorerApp).parameters["iframe_height"].default == 600


# ----------------------------------------------------------------------------- scatter
def test_scatter_labels_psi_in_degrees_at_round_values(explorer):
    """psi is in degrees in the scatter as everywhere else: the axis label says deg and the
    tick labels are round degree values at their place in radians (the data's units)."""
    from explorer.ui.scatter import PerceptScatter

    scatter = PerceptScatter(test_set=explorer.test_set)
    scatter.update(explorer.on_cell(4, 2))
    scatter.figure.canvas.draw()
    for ax in (scatter.ax_percept, scatter.ax_residual):
        assert ax.get_ylabel() == "psi (deg)" and ax.get_xlabel() == "d (m)"
        lo, hi = ax.get_ylim()
        ticks = [t for t in ax.get_yticks() if lo <= t <= hi]
        labels = [t.get_text().replace("\u2212", "-") for t in ax.get_yticklabels()
                  if lo <= t.get_position()[1] <= hi]
        assert 2 <= len(ticks) <= 5 and len(labels) == len(ticks)
        degrees = np.degrees(ticks)
        step = np.diff(degrees)[0]
        assert np.allclose(degrees / step, np.round(degrees / step), atol=1e-6)  # round
        assert [float(text) for text in labels] == pytest.approx(degrees, abs=1e-6)
        assert max(abs(d) for d in degrees) > abs(hi - lo) * 5  # degrees, not radians


def test_scatter_draws_the_ball_of_the_shown_sample(explorer):
    from explorer.abstraction.model import norm_of
    from explorer.ui.scatter import PerceptScatter

    cell = next(c for c in explorer.abstraction.cells
                if c.radius is not None and np.isfinite(c.radius)
                and explorer.cell_samples(explorer.test_set,
                                          explorer.abstraction.position(c.index)).n >= 3)
    view = explorer.on_cell(*cell.index)
    scatter = PerceptScatter(test_set=explorer.test_set)
    samples = view.precision[explorer.test_set]
    for k in range(len(view.images)):
        view.selected_image = k
        scatter.update(view)
        row = np.flatnonzero(samples.rows == view.images[k].row)[0]
        ball = np.array(scatter._ball.get_xydata())
        # the bold ball is the selected sample's: centred on its A z* + b, radius r
        assert norm_of(ball - samples.centre[row], view.norm) == pytest.approx(cell.radius,
                                                                              rel=1e-6)
        inside_bold = norm_of(samples.percept[row] - samples.centre[row], view.norm) <= cell.radius
        assert inside_bold == view.images[k].inside
    # every "in ball" percept lies inside one of the drawn balls (its own)
    centres = np.array([np.mean(seg[:-1], axis=0) for seg in scatter._balls.get_segments()])
    assert len(centres) == samples.n
    for p in samples.percept[samples.inside]:
        assert (norm_of(p - centres, view.norm) <= cell.radius * (1 + 1e-3)).any()


# ----------------------------------------------------------------------------- report
def test_report_names_its_source_and_has_a_section_per_test_set(gem_study, tmp_path):
    import json

    from explorer.ui.report_html import write_report

    doc, train, tests = gem_study
    source = tmp_path / "abstraction.json"
    source.write_text(json.dumps(doc))
    ex = CellExplorer(source, tests, train=train, images=SchematicImages("gem", (120, 60)),
                      n_images=2, horizon_s=1.0)
    cells = [(1, 1), (4, 2), (6, 3)]
    page = write_report(ex, tmp_path / "report.html", cells=cells).read_text()
    assert f"source {source}" in page and "in memory" not in page
    for name in ex.test_set_names:
        assert page.count(f"Precision heatmap, test set {name}<") == 1
    assert page.count("<iframe class='scene'") == len(cells)  # a 3D scene per detailed cell
    for index in cells:
        assert f"3D scene of Cell {index}" in page


# ----------------------------------------------------------------------------- logs
def test_the_data_manifest_versions_print_no_pybullet_banner():
    # `explorer data` records the renderer's version in its own process, which renders
    # nothing itself when workers do: that import printed "pybullet build time" too
    import subprocess
    import sys

    code = ("from explorer.data._generate import _versions\n"
            "print('versions', sorted(_versions()))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300, check=True)
    assert "versions" in result.stdout
    assert "pybullet build time" not in result.stdout + result.stderr


def test_progress_bars_are_tqdm_auto():
    # one style everywhere: tqdm.auto (notebook bars in Jupyter, text bars in a terminal)
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "explorer"
    plain = [str(p.relative_to(root)) for p in root.rglob("*.py")
             if re.search(r"^\s*from tqdm import", p.read_text(), re.MULTILINE)]
    assert plain == []


def test_viewer_draws_the_sublevel_level_set_on_the_partition_map(gem_study):
    """V1's level set and a certificate's: drawn on the 3D view's map and dashed on the
    heatmap, named in the legend (a certificate's with its formula) and in the panel."""
    from explorer.abstraction.invariant_form import certificate_form, make_form
    from explorer.abstraction.model import Abstraction
    from explorer.report.figures import agg_figure
    from explorer.report.precision_maps import draw_precision
    from explorer.report.summary import certificate_items
    from explorer.systems import get_system
    from explorer.ui.viewer3d import Viewer3D

    doc, train, tests = gem_study
    system = get_system("gem")
    domain = {k: list(v) for k, v in system.domain.items()}
    certificate = {"expression": "((y * 0.8333333333333334) ** 2) + "
                                 "((theta * 3.819718634205488) ** 2)",
                   "level": 0.5, "template": "quadratic", "domain": domain,
                   "share_of_domain": 0.5, "proof": {"boxes": 12, "seconds": 0.01}}
    forms = {"V1(m*(x)) = c (sublevel form, c = 0.2)":  # inside D: a curve across the map
             make_form(system, "V1", "sublevel", 0.2),
             "V = c (certificate quadratic, c = 0.5), V = u^2 + t^2, where u = y / 1.2; "
             "t = theta / 0.2618": certificate_form(system, certificate)}
    for legend, form in forms.items():
        sublevel = {**doc, "invariant_form": form.to_json()}
        ex = CellExplorer(sublevel, tests, train=train, images=False, horizon_s=1.0)
        with Viewer3D("gem", explorer=ex, port=_free_port()) as viewer:
            assert f"level set {legend}" in viewer._legend.content
            points = viewer._layers["level_set"].points.reshape(-1, 3)
            assert len(points) > 10
            # back from the ground to (y, theta): V there is the level c
            (tlo, thi), (ylo, yhi) = ex.abstraction.domain["theta"], ex.abstraction.domain["y"]
            start = viewer.map_point(np.array([0.0]), np.array([tlo]))[0, 0]
            end = viewer.map_point(np.array([0.0]), np.array([thi]))[0, 0]
            theta = tlo + (points[:, 0] - start) / (end - start) * (thi - tlo)
            states = np.column_stack([np.zeros(len(points)), points[:, 1], theta])
            v = form.values(system, "V1", states)
            assert np.abs(v - form.level).max() < 0.02 * max(1.0, form.level)
            assert ((points[:, 1] >= ylo - 1e-6) & (points[:, 1] <= yhi + 1e-6)).all()
            view = ex.on_cell(2, 3)
            assert "map_cell" in viewer._layers
            rows = dict(view.summary())
            assert rows["invariant / norm"].startswith(f"V1 {form.label()} /")
            assert (rows.get("invariant set", "").endswith(legend.split("), ")[-1])
                    == bool(form.terms))
        # the report's summary says what the certificate is and how it was proven
        items = certificate_items(sublevel)
        assert len(items) == bool(form.terms)
        assert all("<code>V = u^2 + t^2</code>" in i and "(12 boxes, 0.01 s)" in i and
                   "50.0 % of D" in i for i in items)
        ax = agg_figure(4.0, 3.0).add_subplot()
        draw_precision(ax, Abstraction.load(sublevel), ex.test_set_names[0])
        assert any(line.get_linestyle() == "--" for line in ax.lines)  # the dashed level set
    with Viewer3D("gem", explorer=CellExplorer(doc, tests, images=False), port=_free_port()) as v:
        assert "level_set" not in v._layers  # the paper's form has no level set


def test_explorer_view_offers_the_cnn_run_and_the_viewer_runs_it(gem_study, tmp_path):
    import json

    from explorer.ui.app import build_explorer
    from explorer.ui.viewer3d import Viewer3D

    doc, train, tests = gem_study
    path = tmp_path / "abstraction.json"
    path.write_text(json.dumps(doc))
    served = build_explorer(path, [], images="schematic")
    assert served.perceive is not None and "CNN in the loop" in served.perceive_label
    # the viewer's run, with a stand-in for render + CNN (perfect perception)
    ex = CellExplorer(doc, tests, train=train, images=False, horizon_s=0.5,
                      perceive=lambda s: np.column_stack([-s[:, 1], -s[:, 2]]))
    with Viewer3D("gem", explorer=ex, port=_free_port()) as viewer:
        ex.on_cell(3, 2)
        assert "cnn" in viewer._toggles
        seen = []
        viewer.run_cnn()
        seen.append(viewer._cnn_progress.value)
        assert "cnn:lines" in viewer._layers and "cnn" in ex.current.trajectories
        assert not viewer._cnn_button.disabled and not viewer._cnn_progress.visible
        assert seen == [100.0]


def test_hovering_a_heatmap_cell_shows_its_radius_and_precision(explorer):
    # the page shows each cell's tip from what it was sent (no kernel round trip)
    from explorer.ui.heatmap_widget import HeatmapView

    heat = HeatmapView(explorer)
    try:
        tips = {tuple(c["index"]): c["tip"] for c in heat.widget.cells}
        assert set(tips) == {c.index for c in explorer.abstraction.cells}
        # a cell without a ball: its state and reason, no precision (never "0 %")
        assert not explorer.abstraction.cell(2, 3).has_ball
        assert tips[(2, 3)] == heat.hover_text((2, 3)) == (
            f"cell (2, 3): no certified ball\n{ZERO_BAND}")
        ball = next(c for c in explorer.abstraction.cells if c.has_ball)
        text = tips[ball.index]
        assert text.startswith(f"cell {ball.index}: radius ")
        assert units.radius(ball.radius) in text
        value = explorer.cell_samples(explorer.test_set,
                                      explorer.abstraction.position(ball.index)).value
        assert f"precision {explorer.test_set}: {units.percent(value)}" in text
        other = next(n for n in explorer.test_set_names if n != explorer.test_set)
        heat.redraw(other)  # another test set: its precision in the tips
        assert f"precision {other}: " in heat.widget.cells[
            explorer.abstraction.position(ball.index)]["tip"]
    finally:
        heat.close()


def test_a_revisit_draws_no_scatter_again(explorer, monkeypatch):
    # the scatter is most of a click's cost: kept per (cell, test set, selected image)
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(1, 1))
    try:
        app.click(2, 2)
        first = app.scatter_image.value
        drawn = []
        monkeypatch.setattr(app.scatter, "update", lambda *a, **k: drawn.append(a))
        app.click(1, 1)
        app.click(2, 2)
        assert drawn == [] and app.scatter_image.value == first
        app.image_select.value = 1  # another image: its sample's ball, drawn anew
        assert len(drawn) == 1
    finally:
        app.close()


def test_a_first_visit_shows_the_numbers_and_outline_before_rendering_images(explorer):
    # a first visit's images are most of a click: the table and the outline come first
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(1, 1))
    seen = []
    render = explorer._render

    def watching(record):
        seen.append((app.numbers.value, list(app.heatmap.widget.selected)))
        return render(record)

    explorer._render = watching
    try:
        explorer.clear_image_cache()
        app.click(3, 2)
        assert seen, "the click rendered no image"
        table, outline = seen[0]
        assert 'data-cell="3_2"' in table or "data-cell='3_2'" in table
        assert outline == [3, 2]
        assert app.numbers_shown_at is not None
        assert app.image_widgets[0].value  # the full update followed with the images
    finally:
        explorer._render = render
        app.close()


def test_viewer_next_cell_draws_the_cell_before_its_images(explorer):
    # "Next cell": poses and numbers go out before a first visit's images are rendered,
    # then the frustum of the selected image is added to the same cell
    from explorer.ui.viewer3d import Viewer3D

    with Viewer3D("gem", explorer=explorer, port=_free_port()) as viewer:
        explorer.on_cell(1, 1)
        explorer.clear_image_cache()
        seen = []
        render = explorer._render

        def watching(record):
            seen.append((viewer.view.index, viewer._md.content, viewer.shown("frustum")))
            return render(record)

        explorer._render = watching
        try:
            viewer._step_cell(+1)
        finally:
            explorer._render = render
        index = explorer.current.index
        assert index != (1, 1) and seen
        shown, markdown, frustum = seen[0]
        assert shown == index and str(index) in markdown and not frustum
        assert viewer.view is explorer.current and viewer.shown("frustum")
        assert "poses" in viewer._layers


def test_the_live_scatter_titles_are_html_and_the_report_figure_keeps_them(explorer):
    # text is most of a scatter draw: the panel writes the changing titles as HTML
    from explorer.ui.scatter import plot_percept_scatter
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer, start=(2, 3))
    try:
        assert app.scatter.ax_percept.get_title() == app.scatter.ax_residual.get_title() == ""
        caption = app.scatter_caption.value
        # (2, 3) has no ball: no radius and no share inside to show ("0 % inside")
        assert "cell (2, 3): percepts, no certified ball" in caption
        assert "% inside" not in caption
        figure = plot_percept_scatter(explorer.current, explorer.test_set)
        assert figure.axes[0].get_title().startswith("cell (2, 3): percepts")
    finally:
        app.close()


def test_likely_next_cells_are_the_viewer_steps_then_the_neighbours(explorer):
    at = explorer.abstraction.position((3, 2))
    near = [explorer.abstraction.cells[p].index for p in explorer.likely_next(at)]
    cells = explorer.abstraction.cells
    assert near[:2] == [cells[at + 1].index, cells[at - 1].index]
    assert {(4, 2), (2, 2), (3, 3), (3, 1)} <= set(near) and (3, 2) not in near
    corner = explorer.likely_next(0)  # off-grid neighbours are left out, the wrap stays
    assert cells[-1].index == explorer.abstraction.cells[corner[1]].index


def test_prefetch_renders_the_next_cells_so_their_first_visit_renders_nothing(gem_study):
    doc, train, tests = gem_study
    ex = CellExplorer(doc, tests, train=train, images=SchematicImages("gem", (160, 80)),
                      n_images=3, horizon_s=2.0, prefetch=4)
    rendered = []
    render = ex._render

    def counting(record):
        rendered.append(threading.current_thread().name)
        return render(record)

    ex._render = counting
    view = ex.on_cell(3, 2)
    ex.wait_prefetch()
    assert "explorer-prefetch" in rendered  # the neighbours were rendered in the thread
    rendered.clear()
    for position in ex.likely_next(view.position)[:4]:
        ex.on_cell(*ex.abstraction.cells[position].index)
        ex.wait_prefetch()
    # the four cells found their images; only their own neighbours were rendered, in the thread
    assert set(rendered) <= {"explorer-prefetch"}
    # the prefetched images are the ones a click shows
    again = ex.on_cell(*ex.abstraction.cells[view.position + 1].index)
    assert [im.row for im in again.images] == [
        int(again.precision[ex.test_set].rows[k])
        for k in ex._image_rows(again.precision[ex.test_set])
    ]


def _prefetch_held_in_its_first_image(gem_study):
    """An explorer clicked at (3, 2) whose prefetch thread is inside its first render until
    ``release`` is set; ``rendered`` names the thread of every render."""
    doc, train, tests = gem_study
    ex = CellExplorer(doc, tests, train=train, images=SchematicImages("gem", (160, 80)),
                      n_images=3, horizon_s=2.0, prefetch=6)
    started, release = threading.Event(), threading.Event()
    rendered = []
    render = ex._render

    def slow(record):
        if threading.current_thread().name == "explorer-prefetch":
            started.set()
            release.wait(5)
        rendered.append(threading.current_thread().name)
        return render(record)

    ex._render = slow
    ex.on_cell(3, 2)
    assert started.wait(5)
    return ex, release, rendered


def test_a_new_click_stops_the_prefetch_of_the_previous_one(gem_study):
    ex, release, rendered = _prefetch_held_in_its_first_image(gem_study)
    ex._generation += 1  # what a new click does first
    release.set()
    ex.wait_prefetch()
    assert rendered.count("explorer-prefetch") == 1  # the image under way, then it stopped


def test_a_click_stops_the_previous_prefetch_before_rendering_its_own_images(gem_study):
    """The prefetch of (3, 2)'s neighbours renders nothing after the image under way once a
    click on (0, 0) came: it used to go on (taking the renderer, and with pybullet the GIL)
    until that click had rendered its own images."""
    ex, release, rendered = _prefetch_held_in_its_first_image(gem_study)
    cells = []
    render = ex._render

    def located(record):
        position = int(ex.abstraction.locate(np.array([record["y"]]),
                                             np.array([record["theta"]]))[0])
        cells.append((threading.current_thread().name, position))
        return render(record)

    ex._render = located
    old = set(ex.likely_next(ex.abstraction.position((3, 2))))
    threading.Timer(0.2, release.set).start()
    ex.on_cell(0, 0)
    ex.close()
    stale = old - set(ex.likely_next(ex.abstraction.position((0, 0))))
    assert [c for c in cells if c[0] == "explorer-prefetch" and c[1] in stale] == []
    assert rendered.count("explorer-prefetch") >= 1  # the image under way was finished


def test_close_waits_for_the_image_under_way_and_ends_the_prefetch_thread(gem_study):
    """``close`` (``explorer view`` on exit, and at interpreter exit) stops the prefetch
    after the image being rendered and joins its thread: a process that exits while a
    thread is inside the renderer is aborted by the C++ runtime."""
    ex, release, rendered = _prefetch_held_in_its_first_image(gem_study)
    threading.Timer(0.2, release.set).start()
    ex.close()
    assert not ex._prefetch_worker.is_alive()
    assert rendered.count("explorer-prefetch") == 1  # the image under way, then it ended


def test_warm_images_renders_one_image_per_environment(explorer):
    seen = []
    render = explorer.images.render
    explorer.images.render = lambda record: seen.append(record["env"]) or render(record)
    try:
        explorer.warm_images()
    finally:
        explorer.images.render = render
    per_set = [set(t["env"].tolist()) for t in explorer.test_sets.values()]
    assert len(seen) == sum(len(envs) for envs in per_set)  # one each, every test set
    assert set(seen) == set().union(*per_set)
