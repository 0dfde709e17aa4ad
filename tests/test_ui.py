"""The explorer UI without a browser: click logic, heatmap clicks, scatter, viewer, report, CLI.

Synthetic studies (``explorer.ui.synthetic``) stand in for rendered datasets, so these
tests need neither PyBullet nor Ipopt; one test re-renders images through the real scene.
"""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")


from explorer.abstraction.model import Abstraction, norm_of
from explorer.errors import ExplorerError
from explorer.partition import uniform_grid
from explorer.systems import get_system
from explorer.ui.images import SchematicImages
from explorer.ui.model import as_sample_table
from explorer.ui.panel import CellExplorer
from explorer.ui.synthetic import synthetic_study

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gem_study():
    return synthetic_study("gem", (8, 5), per_cell_train=40, per_cell_test=24, seed=3)


@pytest.fixture()
def explorer(gem_study):
    doc, train, tests = gem_study
    return CellExplorer(
        doc, tests, train=train, images=SchematicImages("gem", (160, 80)), n_images=3, horizon_s=3.0
    )


def _write_csv(table, path: Path, rows: int | None = None) -> Path:
    import csv

    names = list(table.columns)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for r in range(len(table) if rows is None else rows):
            writer.writerow([table.columns[c][r] for c in names])
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- model
def test_locate_agrees_with_partition(gem_study):
    doc, _, _ = gem_study
    a = Abstraction.load(doc)
    system = get_system("gem")
    partition = uniform_grid(system.domain, "8x5")
    rng = np.random.default_rng(0)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    y = np.concatenate([rng.uniform(ylo - 0.2, yhi + 0.2, 400), np.linspace(ylo, yhi, 9)])
    t = np.concatenate([rng.uniform(tlo - 0.1, thi + 0.1, 400), np.linspace(tlo, thi, 9)])
    expected = partition.locate(y, t)
    got = a.locate(y, t)
    # The same cell index (positions coincide: both list cells row by row).
    assert np.array_equal(got, expected)


def test_sample_table_from_columns_and_csv(tmp_path, gem_study):
    _, _, tests = gem_study
    table = tests["two_lane"]
    back = as_sample_table(_write_csv(table, tmp_path / "t.csv", rows=5))
    assert len(back) == 5 and back["flag"].dtype.kind == "i"
    assert np.allclose(back.percepts(), table.percepts()[:5])


# ----------------------------------------------------------------------------- click logic
def test_on_cell_shows_that_cells_data(explorer, gem_study):
    doc, _, tests = gem_study
    for i, j in [(0, 0), (3, 2), (7, 4)]:
        view = explorer.on_cell(i, j)
        entry = next(c for c in doc["cells"] if c["index"] == [i, j])
        assert view.index == (i, j)
        assert view.bounds["y"] == tuple(entry["bounds"]["y"])
        assert np.allclose(view.A, entry["A"]) and np.allclose(view.b, entry["b"])
        for name, table in tests.items():
            s = view.precision[name]
            # Every sample shown lies in the cell, and the count is the JSON's.
            y, t = table["y"][s.rows], table["theta"][s.rows]
            assert np.all((y >= entry["bounds"]["y"][0]) & (y <= entry["bounds"]["y"][1]))
            assert np.all((t >= entry["bounds"]["theta"][0]) & (t <= entry["bounds"]["theta"][1]))
            assert s.n == entry["precision"][name]["n"]
            stored = entry["precision"][name]["value"]
            assert s.value == pytest.approx(stored)
            # Inside exactly when the residual lies in the ball.
            if isinstance(entry["radius"], float):
                dist = norm_of(s.percept - (s.truth @ view.A.T + view.b), "l2")
                assert np.array_equal(s.inside, dist <= entry["radius"])
        assert 1 <= len(view.images) <= 3
        assert all(
            im.image.shape == (80, 160, 3) and im.image.dtype == np.uint8 for im in view.images
        )
        assert set(view.trajectories) == {"perfect", "worst_case"}
        labels = dict(view.summary())
        assert labels["cell"] == f"({i}, {j})"
        assert "precision two_lane" in labels and "CBMC" in labels
        assert f"data-cell='{i}_{j}'" in view.html_table()
    assert explorer.current.index == (7, 4)


def test_listeners_and_select_image(explorer):
    seen = []
    explorer.subscribe(seen.append)
    view = explorer.on_cell(2, 1)
    assert seen == [view]
    explorer.select_image(len(view.images) - 1)
    assert seen[-1].selected_image == len(view.images) - 1
    with pytest.raises(ExplorerError):
        explorer.select_image(99)
    with pytest.raises(ExplorerError):
        explorer.on_cell(8, 0)


def test_worst_case_is_worst_on_the_boundary(gem_study):
    from explorer.abstraction.problem import unit_directions
    from explorer.ui import trajectories as T

    doc, _, _ = gem_study
    a = Abstraction.load(doc)
    system = get_system("gem")
    position = next(
        k
        for k, c in enumerate(a.cells)
        if c.radius is not None and math.isfinite(c.radius) and c.radius > 0.02
    )
    x0 = T.initial_states(a, position, 4)
    out = T.closed_loop(system, a, x0, 1, ("perfect", "worst_case"), directions=32)
    z = out["worst_case"].percepts[:, 0]
    cell = a.cells[position]
    centre = system.ground_truth(x0) @ cell.A.T + cell.b
    assert np.allclose(norm_of(z - centre, "l2"), cell.radius)
    candidates = centre[:, None, :] + cell.radius * unit_directions(32, "l2")[None]
    for k in range(len(x0)):
        margins = system.invariant_margin(
            a.invariant, np.repeat(x0[k : k + 1], 32, 0), candidates[k]
        )
        chosen = system.invariant_margin(a.invariant, x0[k], z[k])
        assert chosen <= margins.min() + 1e-12
    assert np.allclose(out["perfect"].percepts[:, 0], system.ground_truth(x0))


# ----------------------------------------------------------------------------- widgets
def test_heatmap_click_calls_on_cell(explorer):
    from explorer.ui.heatmap_widget import HeatmapView

    heat = HeatmapView(explorer)
    sent = []
    heat.widget.send = lambda content, buffers=None: sent.append(content)
    # The page finds a cell by the rectangles it is sent: each holds its cell's data.
    height = heat.size[1]
    for cell in explorer.abstraction.cells:
        left, top, right, bottom = heat.rect_of(*cell.index)
        y, theta_deg = heat.ax.transData.inverted().transform(
            ((left + right) / 2, height - (top + bottom) / 2))
        assert heat.cell_at(y, theta_deg) == cell.index
    for i, j in [(1, 1), (6, 3), (0, 4)]:
        assert heat.press(*heat.pixel_of(i, j)) == (i, j)
        assert explorer.current.index == (i, j) and heat.last_click == (i, j)
        assert heat.widget.selected == [i, j]  # the page's outline stays there
        assert sent[-1] == {"type": "done", "index": [i, j]}
    # A press outside the heatmap changes nothing.
    assert heat.press(2, 2) is None
    assert explorer.current.index == (0, 4)
    heat.close()


def test_heatmap_picture_is_drawn_at_the_pixel_ratio(explorer):
    # twice the pixels per CSS pixel (sharp on HiDPI screens), the same layout and cells
    import cv2

    from explorer.ui.heatmap_widget import PIXEL_RATIO, HeatmapView

    plain, sharp = HeatmapView(explorer, pixel_ratio=1.0), HeatmapView(explorer)
    try:
        assert PIXEL_RATIO == 2.0 and sharp.widget.pixel_ratio == PIXEL_RATIO
        assert plain.widget.pixel_ratio == 1.0
        picture = cv2.imdecode(np.frombuffer(sharp.widget.picture, np.uint8), cv2.IMREAD_COLOR)
        assert picture.shape[1::-1] == sharp.size
        assert np.allclose(sharp.size, 2 * np.array(plain.size), atol=1)
        for index in [(0, 0), (3, 2), (7, 4)]:  # the same layout (text rounds per dpi)
            fractions = [np.array(view.rect_of(*index)) / np.tile(view.size, 2)
                         for view in (sharp, plain)]
            assert np.allclose(*fractions, atol=0.01)
        assert sharp.widget.outline["width"] == pytest.approx(2 * plain.widget.outline["width"])
    finally:
        plain.close()
        sharp.close()


def test_app_click_updates_the_panel(explorer):
    from explorer.ui.scatter import INSIDE
    from explorer.ui.widgets import ExplorerApp

    app = ExplorerApp(explorer)
    try:
        before = app.numbers.value
        view = app.click(5, 2)
        assert view.index == (5, 2)
        assert app.numbers.value != before and "data-cell='5_2'" in app.numbers.value
        shown = [im for im in app.image_widgets if im.value]
        assert len(shown) >= len(view.images) > 0
        assert app.image_widgets[0].value[:2] == b"\xff\xd8"  # JPEG
        # The scatter shows the cell's samples, inside and outside told apart.
        s = view.precision[explorer.test_set]
        assert len(app.scatter._inside.get_offsets()) == int(s.inside.sum())
        assert len(app.scatter._outside.get_offsets()) == int((~s.inside).sum())
        assert matplotlib.colors.to_hex(app.scatter._inside.get_facecolor()[0]) == INSIDE
        # Switching test set redraws and re-shows the same cell for it.
        other = next(n for n in explorer.test_set_names if n != explorer.test_set)
        app.test_dropdown.value = other
        assert explorer.current.index == (5, 2) and explorer.test_set == other
        app.image_select.value = len(view.images) - 1
        assert explorer.current.selected_image == len(view.images) - 1
    finally:
        app.close()


def test_heatmap_grid_figures(gem_study):
    from explorer.ui.heatmap_widget import heatmap_grid

    doc, _, tests = gem_study
    a = Abstraction.load(doc)
    fig = heatmap_grid([a, a], list(tests))
    assert len(fig.axes) == 2 * len(tests) + 1  # + the colour bar


# ----------------------------------------------------------------------------- viewer
def test_viewer_binds_loopback_and_reports_its_port(explorer):
    from explorer.errors import ExplorerError
    from explorer.ui.viewer3d import Viewer3D

    with pytest.raises(ExplorerError):
        Viewer3D("gem", host="0.0.0.0")
    port = _free_port()
    first = Viewer3D("gem", explorer=explorer, port=port)
    second = Viewer3D("gem", port=port)  # busy: viser takes another port
    try:
        assert first.url == f"http://127.0.0.1:{first.port}/"
        assert second.port != first.port
        view = explorer.on_cell(4, 2)  # the viewer follows the explorer
        assert first.view is view
        assert {"poses", "frustum", "perfect:lines", "worst_case:lines"} <= set(first._layers)
        assert "Cell (4, 2)" in first._md.content
        assert first._cell_dropdown.value == "4,2"
        first._step_cell(+1)
        assert explorer.current.index == (4, 3)
        html = first.as_html()
        assert html.startswith("<!doctype html>") and "__VISER_EMBED_DATA__" in html
        with socket.create_connection(("127.0.0.1", first.port), timeout=5):
            pass
    finally:
        first.close()
        second.close()


def test_agbot_viewer_and_images():
    from explorer.ui.viewer3d import Viewer3D

    doc, _train, tests = synthetic_study("agbot", (5, 5), per_cell_train=30, per_cell_test=12)
    ex = CellExplorer(
        doc, tests, images=SchematicImages("agbot", (120, 90)), n_images=2, horizon_s=2.0
    )
    with Viewer3D("agbot", explorer=ex, port=_free_port()) as viewer:
        view = ex.on_cell(0, 4)
        assert viewer.view is view and view.images[0].image.shape == (90, 120, 3)


# ----------------------------------------------------------------------------- report
def test_html_report_is_self_contained(explorer, tmp_path):
    from explorer.ui.report_html import write_report

    explorer.on_cell(4, 3)  # what the user is looking at
    out = write_report(explorer, tmp_path / "report.html", cells=[(2, 1), (1, 0)])
    # the report visits its cells but gives the user's selection back
    assert explorer.current.index == (4, 3)
    text = out.read_text()
    assert "Cell (2, 1)" in text and "data:image/png;base64," in text
    assert "<iframe class='scene' loading='lazy' srcdoc=" in text and "__VISER_EMBED_DATA__" in text
    # each 3D scene holds the boxes its caption promises: the cell's test samples
    for scene in _embedded_scenes(text):
        assert b"/cell/poses" in scene and b"/map/cells" in scene
    assert "Boxes: the cell's test samples" in text
    external = set(re.findall(r"(?:src|href)=['\"](https?://[^'\"]+)", text))
    assert not external, external


def _embedded_scenes(html: str) -> list[bytes]:
    """The scene messages of each of the report's viser exports (base64 of an 8-byte size
    and a zstd stream)."""
    import base64

    import zstandard

    found = re.findall(r'__VISER_EMBED_DATA__=(?:&quot;|")([A-Za-z0-9+/=]+)', html)
    assert found
    return [zstandard.ZstdDecompressor().decompressobj().decompress(base64.b64decode(b)[8:])
            for b in found]


# ----------------------------------------------------------------------------- CLI
def _run_folder(root, doc, entries) -> None:
    """A run folder as `explorer run` writes it: run.json listing (partition, invariant)
    abstractions under steps/, the recorded paths of another machine (the run moved)."""
    listed = []
    for k, (partition, invariant) in enumerate(entries):
        path = root / "steps" / f"evaluate-{k}" / "abstraction.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps(doc))
        listed.append({"partition": partition, "invariant": invariant,
                       "abstraction": f"/elsewhere/runs/gem-small/steps/evaluate-{k}/"
                                      "abstraction.json"})
    (root / "run.json").write_text(json.dumps({"system": "gem", "abstractions": listed}))


def test_explorer_view_of_a_run_folder_picks_the_finest_v1(tmp_path, gem_study):
    from explorer.errors import ExplorerError
    from explorer.pipeline.run_index import choose, run_choices

    root = tmp_path / "gem-small"
    _run_folder(root, gem_study[0], [("8x5", "V1"), ("8x5", "V2"), ("8x20", "V2"),
                                     ("8x20", "V1"), ("4x5", "V1")])
    choices = run_choices(root)
    assert [c.label for c in choices] == [
        "8x20 V1 (decrease form)", "8x5 V1 (decrease form)", "8x5 V2 (decrease form)",
        "8x20 V2 (decrease form)", "4x5 V1 (decrease form)"]
    assert choices[0].path == root / "steps" / "evaluate-3" / "abstraction.json"
    assert choose(choices, None) is choices[0] and choose(choices, "3") is choices[2]
    assert choose(choices, "8x20 v2") is choices[3]
    with pytest.raises(ExplorerError, match="names none of the run's abstractions: 1 8x20 V1"):
        choose(choices, "9")
    with pytest.raises(ExplorerError, match="not a run folder"):
        run_choices(tmp_path)


def test_explorer_view_prints_its_url_and_stops(tmp_path, gem_study):
    doc, _, tests = gem_study
    root = tmp_path / "gem-small"  # a run folder: the viewer opens its finest V1
    _run_folder(root, doc, [("4x5", "V1"), ("8x5", "V1")])
    csv = _write_csv(tests["two_lane"], tmp_path / "two_lane.csv")
    port = _free_port()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "explorer.cli",
            "view",
            str(root),
            "--test",
            f"two_lane={csv}",
            "--port",
            str(port),
            "--images",
            "schematic",
            "--seconds",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert (f"* 1 8x5 V1 (decrease form): {root / 'steps' / 'evaluate-1' / 'abstraction.json'}"
            in proc.stdout), proc.stdout
    urls = re.findall(r"http://127\.0\.0\.1:(\d+)/", proc.stdout)
    assert urls and int(urls[0]) >= port, proc.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "explorer.cli", "view", str(tmp_path / "no.json")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        check=False,
    )
    assert bad.returncode == 2 and "no abstraction file" in bad.stderr


def test_recorded_test_sets_are_loaded(tmp_path, gem_study):
    samples_mod = pytest.importorskip("explorer.samples")
    from explorer.ui.app import build_explorer

    doc, _train, tests = gem_study
    table = tests["all_roads"]
    cols = {k: v for k, v in table.columns.items()}
    samples = samples_mod.Samples.from_columns(**cols)
    folder = tmp_path / "test_all"
    samples_mod.write_samples(folder, samples, {"system": "gem"})
    doc = json.loads(json.dumps(doc))
    doc["precision"] = {
        "all_roads": {
            "value": None,
            "n": len(table),
            "split": "test",
            "env": None,
            "samples": {"path": str(folder)},
        },
        "two_lane": {
            "value": None,
            "n": 0,
            "split": "test",
            "env": "road=2lane",
            "samples": {"path": str(folder)},
        },
    }
    path = tmp_path / "abstraction.json"
    path.write_text(json.dumps(doc))
    ex = build_explorer(path, [], images="none")
    assert set(ex.test_sets) == {"all_roads", "two_lane"}
    assert len(ex.test_sets["all_roads"]) == len(table)
    two = ex.test_sets["two_lane"]
    assert len(two) and all(e.startswith("road=2lane") for e in two["env"])


def test_scene_images_rerender_a_record(gem_study):
    """The real renderer (PyBullet) re-renders a sample with the percept drawn on it."""
    pytest.importorskip("pybullet")
    from explorer.ui.images import SceneImages, annotated_image

    source = SceneImages("gem", (128, 64))  # a broken renderer fails the test, never skips
    _, _, tests = gem_study
    record = tests["two_lane"].record(0)
    image = annotated_image(source, "gem", record)
    again = source.render(record)
    assert image.shape == (64, 128, 3) and again.shape == (64, 128, 3)
    assert np.array_equal(source.render(record), again)  # exact re-render
    assert (image != again).any(axis=2).sum() > 50  # the overlay is drawn


def test_render_process_renders_the_same_images_and_ends_on_close(gem_study):
    """Scene images come from a worker process (PyBullet holds the GIL while it renders):
    pixel for pixel the kernel's own; ``close`` ends the process, and later renders happen
    in this process."""
    pytest.importorskip("pybullet")
    import os

    from explorer.ui.images import SceneImages
    from explorer.ui.render_process import ProcessImages

    doc, _, tests = gem_study
    record = tests["two_lane"].record(0)
    local = SceneImages("gem", (128, 64))
    ex = CellExplorer(doc, tests, images=SceneImages("gem", (128, 64)), trajectory_mode="off")
    assert isinstance(ex.images, ProcessImages) and ex.images.process is None  # (lazy)
    try:
        assert np.array_equal(ex.images.render(record), local.render(record))
        worker = ex.images.process
        assert worker.poll() is None and worker.pid != os.getpid()
    finally:
        ex.close()
    assert worker.returncode == 0
    assert np.array_equal(ex.images.render(record), local.render(record))
    kept = CellExplorer(doc, tests, images=local, render_process=False)
    assert kept.images is local


def test_render_process_that_cannot_render_hands_over_to_the_kernel(gem_study):
    """A record the worker cannot render (here an unknown environment; in a notebook, e.g.
    a system only this kernel knows) is rendered in this process from then on: the user sees
    the real error with its own type, not the worker's message wrapped in a RuntimeError."""
    pytest.importorskip("pybullet")
    from explorer.errors import ExplorerError
    from explorer.ui.images import SceneImages
    from explorer.ui.render_process import ProcessImages

    _, _, tests = gem_study
    record = dict(tests["two_lane"].record(0), env="road=9lane,light=day")
    images = ProcessImages(SceneImages("gem", (128, 64)))
    try:
        with pytest.raises(ExplorerError, match="unknown value road='9lane'"):
            images.render(record)
        assert images.process is not None and images._local  # the worker did answer first
    finally:
        images.close()


def test_render_process_that_died_is_closed_and_rendered_here(gem_study):
    """A worker killed from outside: the next render happens in this process, and
    ``close()`` still closes the dead worker's pipes."""
    pytest.importorskip("pybullet")
    from explorer.ui.images import SceneImages
    from explorer.ui.render_process import ProcessImages

    _, _, tests = gem_study
    record = tests["two_lane"].record(0)
    local = SceneImages("gem", (128, 64))
    images = ProcessImages(SceneImages("gem", (128, 64)))
    try:
        images.render(record)
        worker = images.process
        worker.kill()
        worker.wait(30)
        assert np.array_equal(images.render(record), local.render(record))
        assert images._local
    finally:
        images.close()
    assert worker.stdin.closed and worker.stdout.closed


def test_render_process_leaves_a_script_without_main_guard_alone(tmp_path):
    """A plain script (no ``if __name__ == "__main__"``) that opens an explorer is not run a
    second time by the render worker (multiprocessing's "spawn" did: the child re-ran the
    script's top level, then died with a bootstrapping RuntimeError), and gets the worker's
    images."""
    pytest.importorskip("pybullet")
    script = tmp_path / "user_script.py"
    marker = tmp_path / "runs.txt"
    script.write_text(f"""
import numpy as np
from explorer.ui.images import SceneImages
from explorer.ui.render_process import ProcessImages
from explorer.ui.synthetic import synthetic_samples

with open({str(marker)!r}, "a") as f:
    f.write("run\\n")
record = synthetic_samples("gem", (2, 2), 1, split="test", seed=1).record(0)
images = ProcessImages(SceneImages("gem", (64, 32)))
image = images.render(record)
assert not images._local and images.process.poll() is None, "the worker did not render"
images.close()
print("ok", image.shape)
""")
    done = subprocess.run([sys.executable, str(script)], check=False, capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok", "(32,", "64,", "3)"]
    assert marker.read_text().splitlines() == ["run"]  # the script ran once
    assert "RuntimeError" not in done.stderr


def test_a_left_cells_background_runs_stop(gem_study, monkeypatch):
    """A second click stops the first cell's closed-loop runs (their results would be
    dropped; running on they held the GIL against the new click's panel)."""
    from explorer.ui import trajectories as T

    results = []
    real = T.closed_loop
    monkeypatch.setattr(T, "closed_loop",
                        lambda *a, **k: results.append(real(*a, **k)) or results[-1])
    doc, _train, tests = gem_study
    ex = CellExplorer(doc, tests, images=False, horizon_s=40.0, trajectory_mode="background")
    ex.on_cell(3, 3)
    first = ex._thread
    ex.on_cell(1, 1)
    first.join(60)
    ex.wait_trajectories(60)
    assert results[0] == {}  # stopped on the way
    assert set(ex.current.trajectories) == {"perfect", "worst_case"}
    assert ex.current.trajectories["perfect"].states.shape[1] == ex.steps + 1
    ex.close()


def test_background_trajectories_follow_the_panel(gem_study):
    from explorer.ui.viewer3d import Viewer3D

    doc, _train, tests = gem_study
    ex = CellExplorer(doc, tests, images=False, horizon_s=2.0, trajectory_mode="background")
    with Viewer3D("gem", explorer=ex, port=_free_port()) as viewer:
        seen = []
        ex.subscribe_trajectories(seen.append)
        view = ex.on_cell(3, 3)
        assert viewer.view is view  # the panel and the viewer have the cell at once
        ex.wait_trajectories(30)
        assert view.trajectories_ready and set(view.trajectories) == {"perfect", "worst_case"}
        assert seen == [view]
        assert {"perfect:lines", "worst_case:lines"} <= set(viewer._layers)
        # A second click before the first finishes drops the stale runs.
        ex.on_cell(0, 0)
        last = ex.on_cell(1, 1)
        ex.wait_trajectories(30)
        assert seen[-1] is last and ex.current is last


def test_detected_lane_lines_are_drawn(gem_study):
    """The lane pipeline's fitted boundaries (vehicle frame) land on the rendered markings."""
    pytest.importorskip("pybullet")
    from explorer.perception import LaneFit
    from explorer.ui.images import DETECTED, DetectedLinesImages

    _, _, tests = gem_study
    record = tests["two_lane"].record(3)

    class FakePipeline:  # what LanePipeline.perceive_detailed returns, for the true lane
        def perceive_detailed(self, images):
            y, theta = record["y"], record["theta"]
            # boundaries y_w = +-2.1 seen from the vehicle: y_v = (y_w - y) / cos - x tan
            lines = [(-math.tan(theta), (yw - y) / math.cos(theta)) for yw in (2.1, -2.1)]
            fit = LaneFit(-y, -theta, 0, "ok", left=lines[0], right=lines[1])
            return None, None, [fit], None

    source = DetectedLinesImages("gem", FakePipeline(), (256, 128))
    image = source.render(record)
    assert image.shape == (128, 256, 3)
    orange = (np.abs(image.astype(int) - np.array(DETECTED)).sum(axis=2) < 90).sum()
    assert orange > 40, orange


def test_refined_cells_can_be_clicked(gem_study):
    """A refined partition (cells split in four) is drawn and clicked by its full index."""
    from explorer.ui.heatmap_widget import HeatmapView

    doc, _, tests = gem_study
    doc = json.loads(json.dumps(doc))
    parent = next(c for c in doc["cells"] if c["index"] == [3, 2])
    doc["cells"].remove(parent)
    (ylo, yhi), (tlo, thi) = parent["bounds"]["y"], parent["bounds"]["theta"]
    ym, tm = (ylo + yhi) / 2, (tlo + thi) / 2
    for a, (y0, y1) in enumerate(((ylo, ym), (ym, yhi))):
        for b, (t0, t1) in enumerate(((tlo, tm), (tm, thi))):
            doc["cells"].append(
                {**parent, "index": [3, 2, a, b], "bounds": {"y": [y0, y1], "theta": [t0, t1]}}
            )
    ex = CellExplorer(doc, tests, images=False, horizon_s=1.0)
    heat = HeatmapView(ex)
    yc, tc = (ym + yhi) / 2, (tlo + tm) / 2  # the child (1, 0)
    x, y = heat.ax.transData.transform((yc, math.degrees(tc)))
    assert heat.press(x, heat.size[1] - y) == (3, 2, 1, 0)
    assert ex.current.index == (3, 2, 1, 0) and heat.widget.selected == [3, 2, 1, 0]
    assert len(heat.widget.cells) == len(doc["cells"])
    assert set(ex.precision_by_cell()) == {tuple(c["index"]) for c in doc["cells"]}
    heat.close()


def test_trajectory_updates_go_to_the_kernel_main_thread(monkeypatch):
    """A background thread's widget update is handed to the kernel's IOLoop (messages from
    two threads can reach the browser out of order); on the main thread it runs at once."""
    import threading
    import types

    import IPython

    from explorer.ui import widgets

    scheduled, ran = [], []
    loop = types.SimpleNamespace(add_callback=scheduled.append)
    shell = types.SimpleNamespace(kernel=types.SimpleNamespace(io_loop=loop))
    monkeypatch.setattr(IPython, "get_ipython", lambda: shell)
    widgets._on_main_thread(lambda: ran.append("main"))
    assert ran == ["main"] and scheduled == []
    worker = threading.Thread(target=widgets._on_main_thread, args=(lambda: ran.append("bg"),))
    worker.start()
    worker.join()
    assert ran == ["main"] and len(scheduled) == 1
    scheduled[0]()
    assert ran == ["main", "bg"]


def test_abstraction_load_names_a_bad_file(tmp_path, gem_study):
    with pytest.raises(ExplorerError, match="no abstraction file"):
        Abstraction.load(tmp_path / "missing.json")
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ExplorerError, match="unreadable or corrupt"):
        Abstraction.load(broken)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"schema": "someone.else/1"}))
    with pytest.raises(ExplorerError, match="not an explorer abstraction"):
        Abstraction.load(other)
    # A document the study wrote reads back with the same cells.
    doc = gem_study[0]
    path = tmp_path / "a.json"
    path.write_text(json.dumps(doc))
    loaded = Abstraction.load(path)
    assert loaded.source == str(path)
    assert [list(c.index) for c in loaded.cells] == [c["index"] for c in doc["cells"]]
