"""The 3D viewer's controls in viser's side panel: the cell picker and its buttons, the test
set and its precision heatmap, the image and time sliders, the layer toggles, the
perception-in-the-loop button, the cell's numbers and the legend.

``ViewerGui`` is a part of ``Viewer3D`` (``viewer3d``): it builds the controls and answers
them; the scene's per-cell layers are ``viewer_layers.CellLayers``.
"""

from __future__ import annotations

import html
import math
from typing import Any

import numpy as np

from explorer.report.heatmap import OUTLINE_RGB
from explorer.report.precision_maps import level_set_label
from explorer.ui.trajectories import LABELS
from explorer.ui.viewer_world import COLOURS, MAP_LINE_RGB, _rgb


class ViewerGui:
    """The side panel of a ``Viewer3D``: it reads the viewer's ``server``, ``system``,
    ``explorer``, ``look``, ``view`` and ``_lock``, and calls its layers
    (``_show_trajectories``, ``_apply_visibility``)."""

    def _build_gui(self) -> None:
        """Every control, each wired to its action."""
        gui = self.server.gui
        # The verdict first, then the navigation, the test set and its heatmap: at 1280x800
        # they are all above the fold; the cell's numbers follow in a folder.
        self._md = gui.add_markdown("Pick a cell (heatmap in the notebook, or below).")
        self._cell_dropdown = self._test_dropdown = self._heatmap = None
        if self.explorer is not None:
            cells = [",".join(str(k) for k in c.index) for c in self.explorer.abstraction.cells]
            self._cell_dropdown = gui.add_dropdown("cell (i, j)", cells, initial_value=cells[0])
            self._prev = gui.add_button("Previous cell")
            self._next = gui.add_button("Next cell")

            @self._cell_dropdown.on_update
            def _(_event: Any) -> None:
                value = self._cell_dropdown.value
                index = tuple(int(k) for k in value.split(","))
                if self.view is None or tuple(self.view.index) != index:
                    self.explorer.on_cell(*index)

            @self._prev.on_click
            def _(_event: Any) -> None:
                self._step_cell(-1)

            @self._next.on_click
            def _(_event: Any) -> None:
                self._step_cell(+1)

            if self.explorer.test_set_names:  # no test samples: no precision to choose or map
                self._test_dropdown = gui.add_dropdown(
                    "test set", self.explorer.test_set_names,
                    initial_value=self.explorer.test_set or self.explorer.test_set_names[0])

                @self._test_dropdown.on_update
                def _(_event: Any) -> None:
                    self.choose_test_set(self._test_dropdown.value)

                self._heatmap = gui.add_image(np.zeros((8, 16, 3), np.uint8),
                                              label="precision heatmap (outline: the cell)")
            self._go = gui.add_button("Go to cell")

            @self._go.on_click
            def _(_event: Any) -> None:
                self.go_to_cell()

        self._build_evidence()
        with gui.add_folder("cell details", expand_by_default=False):
            self._details = gui.add_markdown("")

        # numbered as in the notebook (explorer.ui.images.image_label): 1..n; shown only
        # where there are camera images (a system without a scene has none)
        has_images = bool(getattr(self.explorer, "images", None))
        self._sample = gui.add_slider("image", min=1, max=2, step=1, initial_value=1,
                                      disabled=True, visible=has_images)

        @self._sample.on_update
        def _(_event: Any) -> None:
            if self.view is not None and self.view.images and self.explorer is not None:
                k = int(self._sample.value) - 1
                if k != self.view.selected_image and 0 <= k < len(self.view.images):
                    self.explorer.select_image(k)

        horizon = self._horizon_s()
        self._time = gui.add_slider("time (s)", min=0.0, max=horizon, step=self._dt(),
                                    initial_value=horizon)

        @self._time.on_update
        def _(_event: Any) -> None:
            if self.view is not None:
                with self._lock, self.server.atomic():
                    self._show_trajectories(self.view)

        self._toggles = {}
        perceives = self.explorer is not None and getattr(self.explorer, "perceive", None)
        for key, label in (
            ("poses", "sample poses"),
            ("perfect", LABELS["perfect"]),
            *((("cnn", LABELS["cnn"]),) if perceives else ()),  # only when it can be run
            ("worst_case", LABELS["worst_case"]),
        ):
            box = gui.add_checkbox(label, True)
            self._toggles[key] = box

            @box.on_update
            def _(_event: Any, key: str = key) -> None:
                self._apply_visibility()

        if self.explorer is not None and getattr(self.explorer, "perceive", None) is not None:
            self._cnn_button = gui.add_button(
                f"Run {getattr(self.explorer, 'perceive_label', LABELS['cnn'])}"
            )

            self._cnn_progress = gui.add_progress_bar(0.0, visible=False)

            @self._cnn_button.on_click
            def _(_event: Any) -> None:
                self.run_cnn()

        self._image = gui.add_image(np.zeros((8, 16, 3), np.uint8), label="selected image",
                                    visible=has_images)
        document = self.explorer.abstraction.data if self.explorer is not None else {}
        self._legend = gui.add_html(legend_html(
            getattr(self.explorer, "perceive_label", LABELS["cnn"]),
            level_set=level_set_label(document) if document else ""))

    def _build_evidence(self) -> None:
        """For an explorer with an envelope or corner witnesses: their folder (the cell's
        witnesses first, with the first one's image, then its envelope rows)."""
        self._evidence_md = self._witness_image = None
        self._evidence_of: tuple[int, ...] | None = None  # the cell whose evidence is shown
        if getattr(self.explorer, "evidence", None) is None:
            return
        gui = self.server.gui
        with gui.add_folder("envelope and corner witnesses", expand_by_default=True):
            self._evidence_md = gui.add_markdown("")
            self._witness_image = gui.add_image(np.zeros((8, 16, 3), np.uint8),
                                                label="corner witness 1 (targeted search)",
                                                visible=False)

    def _show_evidence(self, view: Any) -> None:
        from explorer.ui.panel_evidence import evidence_markdown

        if self._evidence_md is None or self._evidence_of == tuple(view.index):
            return  # (the text is shown again with every trajectory update: nothing new)
        self._evidence_of = tuple(view.index)
        evidence = view.evidence
        self._evidence_md.content = (evidence_markdown(evidence)
                                     or "No envelope rows or corner witnesses for this cell.")
        image = evidence.images[0] if evidence is not None and evidence.images else None
        self._witness_image.visible = image is not None
        if image is not None:
            self._witness_image.image = image

    # ------------------------------------------------------------------ GUI actions
    def _dt(self) -> float:
        return float(self.system.constants.get("dT", 0.1))

    def _horizon_s(self) -> float:
        steps = getattr(self.explorer, "steps", None) or 80
        return round(steps * self._dt(), 6)

    def run_cnn(self) -> None:
        """The perception in the loop from the current cell; the button is disabled and the
        bar fills step by step until the trajectories arrive (viser calls this on its own
        thread, so the view stays live)."""
        if self.view is None or self._cnn_button.disabled:
            return
        self._cnn_button.disabled = True
        self._cnn_progress.value, self._cnn_progress.visible = 0.0, True

        def progress(done: int, total: int) -> None:
            self._cnn_progress.value = 100.0 * done / max(1, total)

        try:
            self.explorer.add_cnn_trajectories(progress)
        except Exception as error:  # noqa: BLE001 - shown in the panel, not lost in a thread
            self._md.content = f"**{self._cnn_button.label} failed:** {error}"
        finally:
            self._cnn_button.disabled = False
            self._cnn_progress.visible = False

    def choose_test_set(self, name: str) -> None:
        """Show the test set ``name``: its heatmap, and the current cell's samples in it."""
        if self.explorer is None or name == self.explorer.test_set:
            return
        self.explorer.test_set = name
        if self.view is not None:
            self.explorer.on_cell(*self.view.index)

    def go_to_cell(self) -> None:
        """Point every client's camera at the current cell's sample poses."""
        if self.view is None:
            return
        position, look_at = self.cell_camera(self.view)
        for client in self.server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = look_at

    def cell_camera(self, view: Any) -> tuple[tuple[float, float, float], tuple[float, ...]]:
        """(camera position, look-at point): behind and above the cell's poses."""
        samples = view.precision.get(self.explorer.test_set) if self.explorer else None
        table = self.explorer.test_sets.get(samples.name) if samples is not None else None
        if table is not None and samples.n:
            states = table.states(samples.rows)
            x, y = float(states[:, 0].mean()), float(states[:, 1].mean())
        else:
            x, y = float(self.system.initial_set.get("x", (0.0, 0.0))[0]), \
                float(np.mean(view.bounds["y"]))
        k = self.look.scale
        return (x - 8.0 * k, y, 4.0 * k), (x + 4.0 * k, y, 0.0)

    def _step_cell(self, delta: int) -> None:
        cells = self.explorer.abstraction.cells
        position = 0 if self.view is None else (self.view.position + delta) % len(cells)
        index = cells[position].index
        self.explorer.on_cell(*index)

    # ------------------------------------------------------------------ per cell
    def _show_heatmap(self, view: Any) -> None:
        """The test set's precision heatmap with the cell outlined (cached per test set)."""
        name = self.explorer.test_set
        if name not in self._heatmaps:
            self._heatmaps[name] = precision_picture(self.explorer, name)
        picture, locate = self._heatmaps[name]
        marked = picture.copy()
        (r0, r1), (c0, c1) = locate(view.cell)
        marked[r0:r1, [c0, c1 - 1]] = OUTLINE_RGB
        marked[[r0, r1 - 1], c0:c1] = OUTLINE_RGB
        self._heatmap.image = marked

    def _markdown(self, view: Any) -> str:
        """The status line (the verdict: state or radius, CBMC, precision, closed loop)."""
        return view.markdown(table=False)

    def _show_text(self, view: Any) -> None:
        """The status line at the top of the panel, the numbers in the details folder."""
        self._md.content = self._markdown(view)
        self._show_evidence(view)
        self._details.content = view.markdown()


def legend_html(cnn_label: str = LABELS["cnn"], level_set: str = "") -> str:
    """What the 3D view's colours mean (a swatch per kind of object); ``level_set``: what
    the level set is (``precision_maps.level_set_label``), only for a sublevel-form
    abstraction, which has one."""
    from explorer.report.precision_maps import LEVEL_SET_COLOUR

    def swatch(rgb: tuple[int, int, int]) -> str:
        return (f"<span style='display:inline-block;width:1.6em;height:0.7em;"
                f"background:rgb{tuple(rgb)};margin-right:0.4em'></span>")

    rows = [
        (COLOURS["perfect"], LABELS["perfect"]),
        (COLOURS["cnn"], cnn_label),
        (COLOURS["worst_case"], LABELS["worst_case"]),
        (COLOURS["unsafe"], "unsafe set; trajectory steps inside it"),
        (COLOURS["inside"], "sample pose, percept in the safe ball"),
        (COLOURS["outside"], "sample pose, percept outside the ball"),
        (COLOURS["no_ball"], "sample pose of a cell without a certified ball"),
        ((230, 0, 126), "camera of the selected image"),
        ((235, 200, 40), "centre line"),
        (MAP_LINE_RGB, "partition map before the start (y across, theta along)"),
    ]
    if level_set:
        rows.append((_rgb(LEVEL_SET_COLOUR), level_set))
    body = "".join(f"<div>{swatch(c)}{html.escape(text)}</div>" for c, text in rows)
    return f"<div class='explorer-legend' style='font-size:0.8em'><b>Legend</b>{body}</div>"



def precision_picture(explorer: Any, test_set: str, width_px: int = 320):
    """(RGB picture of ``test_set``'s precision heatmap, ``cell -> ((row0, row1), (col0,
    col1))`` pixel box of a cell in it), for the viewer's GUI."""
    from explorer.report.figures import agg_figure
    from explorer.report.precision_maps import draw_precision

    abstraction = explorer.abstraction
    fig = agg_figure(4.0, 3.0)
    fig.set_dpi(width_px / 4.0)
    ax = fig.add_subplot()
    draw_precision(ax, abstraction, test_set, values=explorer.precision_by_cell(test_set),
                   legend=False)
    ax.set_title(f"precision, {test_set}", fontsize=8)
    fig.canvas.draw()
    picture = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    height = picture.shape[0]
    transform = ax.transData

    def locate(cell: Any) -> tuple[tuple[int, int], tuple[int, int]]:
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        (x0, y0), (x1, y1) = transform.transform(
            [(ylo, math.degrees(tlo)), (yhi, math.degrees(thi))])
        rows = sorted((int(height - y0), int(height - y1)))
        cols = sorted((int(x0), int(x1)))
        return (max(0, rows[0]), min(height, rows[1] + 1)), \
            (max(0, cols[0]), min(picture.shape[1], cols[1] + 1))

    return picture, locate
