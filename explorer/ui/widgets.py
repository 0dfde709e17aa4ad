"""The notebook layout: heatmap, the cell's numbers, images, percept scatter, 3D view.

    from explorer.ui import CellExplorer, ExplorerApp
    app = ExplorerApp(CellExplorer("abstraction.json", test_sets=...), viewer=True)
    app                      # displays; click a heatmap cell

A click on the heatmap (``heatmap_widget.HeatmapView``: its page outlines the cell at once)
calls ``CellExplorer.on_cell``; ``app.click(i, j)`` (or ``explorer.on_cell``) does the same
from code. The scatter is a PNG drawn with Agg. All widgets update from the ``CellView``
the explorer publishes, so the logic stays in ``CellExplorer``.
"""

from __future__ import annotations

import html
import threading
import time
from typing import Any

import numpy as np

from explorer.report.figures import agg_figure
from explorer.ui.heatmap_widget import HeatmapView
from explorer.ui.images import image_label
from explorer.ui.panel_model import caption_mark
from explorer.ui.scatter import LEGEND_HTML, PerceptScatter

# The numbers table wraps its long values (matrices, notes) inside the panel's box.
NUMBERS_CSS = (
    "<style>.explorer-numbers table{table-layout:fixed;width:100%;border-collapse:collapse}"
    ".explorer-numbers th{width:38%;vertical-align:top}"
    ".explorer-numbers td{overflow-wrap:anywhere;white-space:normal}</style>"
)


def _encode(image: np.ndarray, fmt: str = "jpeg") -> bytes:
    import cv2

    ext = ".jpg" if fmt == "jpeg" else ".png"
    # PNG level 1: a third of the default's time for a plot, a few kB larger
    params = [cv2.IMWRITE_JPEG_QUALITY, 88] if fmt == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, data = cv2.imencode(ext, np.ascontiguousarray(image[..., ::-1]), params)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB
        raise RuntimeError("image encoding failed")
    return data.tobytes()


def _figure_png(figure: Any) -> bytes:
    """PNG of what the figure's Agg canvas holds (drawn first only if stale)."""
    canvas = figure.canvas
    if figure.stale or not hasattr(canvas, "buffer_rgba"):
        canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return _encode(np.ascontiguousarray(rgba[..., :3]), "png")


class ExplorerApp:
    """Heatmap + numbers + images + scatter (+ the live 3D view) for one explorer.

    Args:
        explorer: the ``CellExplorer``.
        viewer: True to start a ``Viewer3D`` (embedded as an iframe), or a Viewer3D to use.
        port: port asked for when starting the viewer.
        start: cell (i, j) to show first; default the cell with the lowest precision.
    """

    def __init__(
        self,
        explorer: Any,
        *,
        viewer: Any = False,
        port: int = 8080,
        start: tuple[int, int] | None = None,
        iframe_height: int = 600,
    ) -> None:
        import ipywidgets as widgets

        self.explorer = explorer
        self.heatmap = HeatmapView(explorer)
        # The scatter is sent as a PNG, so it draws on a plain Agg canvas.
        figure = agg_figure(8.0, 3.4)
        figure.set_dpi(80)
        self.scatter = PerceptScatter(figure, test_set=explorer.test_set, legend=False,
                                      titles=False)
        # The scatter is a picture, never clicked: drawn once per (cell, test set, selected
        # image) and kept as PNG, so a revisit costs no drawing (the draw is most of a click).
        self.scatter_image = widgets.Image(format="png")
        self.scatter_caption = widgets.HTML()  # the scatter's titles, as text
        self._scatter_pngs: dict[tuple, tuple[bytes, str]] = {}
        self._jpegs: dict[tuple, bytes] = {}  # (test set, row) -> the panel image, encoded
        names = explorer.test_set_names
        self.test_dropdown = widgets.Dropdown(
            options=names, value=explorer.test_set, description="test set"
        )
        self.test_dropdown.observe(self._on_test_set, names="value")
        # The table wraps inside its box (NUMBERS_CSS) rather than running past it.
        self.numbers = widgets.HTML(
            "<i>Click a heatmap cell.</i>",
            layout=widgets.Layout(width="420px", max_height="360px", overflow="hidden auto"),
        )
        self.numbers.add_class("explorer-numbers")
        # Each image fills its column and never more: no scrollbar under it.
        self.image_widgets = [
            widgets.Image(format="jpeg",
                          layout=widgets.Layout(width="100%", height="auto", max_width="256px",
                                                margin="0px"))  # a margin would overflow
            for _ in range(explorer.n_images)
        ]
        self.captions = [widgets.HTML() for _ in range(explorer.n_images)]
        self.image_select = widgets.ToggleButtons(
            options=[(image_label(k), k) for k in range(explorer.n_images)],
            description="3D camera",
            style={"button_width": "auto", "description_width": "initial"},
        )
        self.image_select.observe(self._on_image, names="value")
        if not explorer.images or explorer.n_images < 1:  # no camera: nothing to choose
            self.image_select.layout.display = "none"
        self.status = widgets.HTML()  # what is running, for people (never timings)
        self.cnn_button = None
        self.cnn_progress = None
        self._cnn_thread: threading.Thread | None = None
        controls = [self.test_dropdown, self.status]
        if getattr(explorer, "perceive", None) is not None:
            self.cnn_button = widgets.Button(
                description=f"Run {explorer.perceive_label}", layout=widgets.Layout(width="auto")
            )
            self.cnn_button.on_click(lambda _b: self.run_cnn())
            self.cnn_progress = widgets.IntProgress(
                value=0, min=0, max=1, layout=widgets.Layout(width="160px", visibility="hidden")
            )
            controls[1:1] = [self.cnn_button, self.cnn_progress]
        self.numbers_shown_at: float | None = None  # perf_counter() of the last table shown
        # The numbers (and the heatmap's outline) show as soon as they are known, before the
        # 3D view's and a first visit's images; images and scatter fill in after (update()).
        self._numbers_listener = explorer.subscribe_numbers(self.show_numbers)
        self.viewer = None
        if viewer is True:
            from explorer.ui.viewer3d import Viewer3D

            self.viewer = Viewer3D(explorer.system, explorer=explorer, port=port)
        elif viewer:
            self.viewer = viewer
        self._build_evidence()
        self.image_row = widgets.HBox(
            [widgets.VBox([im, cap], layout=widgets.Layout(
                width=f"{100 / max(1, explorer.n_images):.0f}%", max_width="264px",
                overflow="hidden"))
             for im, cap in zip(self.image_widgets, self.captions)],
            layout=widgets.Layout(width="100%", overflow="hidden"),
        )
        self.widget = widgets.VBox(
            [
                widgets.HTML(NUMBERS_CSS),
                widgets.HBox(controls),
                widgets.HBox([self.heatmap.widget, self.numbers]),
                self.witness_box,  # a cell's witnesses before its sample images
                self.image_row,
                self.image_select,
                self.scatter_caption,
                self.scatter_image,
                widgets.HTML(LEGEND_HTML),
                *self.envelope_section,
            ]
        )
        if self.viewer is not None:
            self.widget.children = (
                *self.widget.children,
                widgets.HTML(
                    f"3D view: <a href='{self.viewer.url}' target='_blank'>{self.viewer.url}</a>"
                ),
                self.viewer.iframe(iframe_height),
            )
        self.widget.add_class("explorer-app")
        self._listener = explorer.subscribe(self.update)
        explorer.subscribe_trajectories(self._on_trajectories)
        self.last_update_ms: float | None = None
        if start is None:
            start = self._worst_cell()
        if start is not None:
            explorer.on_cell(*start)

    # ------------------------------------------------------------------ display
    def _repr_mimebundle_(self, **kwargs: Any) -> Any:
        return self.widget._repr_mimebundle_(**kwargs)

    def _worst_cell(self) -> tuple[int, int] | None:
        grid = self.explorer.precision_grid()
        if not np.isfinite(grid).any():
            return (0, 0)
        i, j = np.unravel_index(np.nanargmin(grid), grid.shape)
        return int(i), int(j)

    # ------------------------------------------------------------------ events
    def click(self, i: int, j: int) -> Any:
        """Click the heatmap at cell (i, j)'s centre (the page's message for a mouse press)."""
        self.heatmap.press(*self.heatmap.pixel_of(i, j))
        return self.explorer.current

    def _on_test_set(self, change: Any) -> None:
        self.explorer.test_set = change["new"]
        self.scatter.test_set = change["new"]
        self.heatmap.redraw(change["new"])
        if self.explorer.current is not None:
            index = self.explorer.current.index
            self.explorer.on_cell(*index)

    def _on_image(self, change: Any) -> None:
        view = self.explorer.current
        k = change["new"]
        if view is not None and k is not None and k < len(view.images) and k != view.selected_image:
            self.explorer.select_image(k)

    def show_numbers(self, view: Any) -> None:
        """Show ``view``'s numbers table (called before its images are rendered; the
        heatmap's outline moves by itself)."""
        self.numbers.value = view.html_table()
        self.numbers_shown_at = time.perf_counter()

    def update(self, view: Any) -> None:
        """Show ``view`` in every widget (called by the explorer after each click): the
        numbers, then the images, then the scatter, each sent as soon as it is set."""
        started = time.perf_counter()
        self.numbers.value = view.html_table()
        has_ball = view.meaning().kind not in ("no_ball", "outside_invariant")
        for k, (im, cap) in enumerate(zip(self.image_widgets, self.captions)):
            if k < len(view.images):
                item = view.images[k]
                key = (item.test_set, item.row, id(item.image))
                if key not in self._jpegs:
                    if len(self._jpegs) > 512:
                        self._jpegs.clear()
                    self._jpegs[key] = _encode(item.image)
                im.value = self._jpegs[key]
                im.layout.visibility = "visible"
                mark, colour = caption_mark(item.inside, has_ball)
                env = html.escape(str(item.record.get("env", "")))
                cap.value = (
                    f"<small><b>{image_label(k)}</b>: <span style='color:{colour}'>{mark}</span>"
                    f", distance {item.distance:.3g}<br>{env}</small>"
                )
            else:
                im.layout.visibility = "hidden"
                cap.value = ""
        self._show_witnesses(view)
        if self.image_select.value != view.selected_image:
            self.image_select.value = view.selected_image
        self.scatter_image.value, self.scatter_caption.value = self._scatter_png(view)
        self.last_update_ms = 1000.0 * (time.perf_counter() - started)

    # ------------------------------------------------------------------ envelope, witnesses
    def _build_evidence(self) -> None:
        """The witnesses' row (shown for a cell that has any) and, for an explorer with an
        envelope, its map (``EnvelopeMapView``), the map's choice and its guarantee."""
        import ipywidgets as widgets

        from explorer.ui.panel_evidence import TARGETED

        self.witness_title = widgets.HTML(
            f"<b>Corner witnesses</b>: <small>{html.escape(TARGETED)}</small>")
        self.witness_images = widgets.HBox(layout=widgets.Layout(width="100%",
                                                                 overflow="hidden"))
        self.witness_box = widgets.VBox([self.witness_title, self.witness_images],
                                        layout=widgets.Layout(display="none"))
        self.envelope_map = None
        self.envelope_section: list[Any] = []
        evidence = getattr(self.explorer, "evidence", None)
        if evidence is None or evidence.envelope is None:
            return
        from explorer.ui.envelope_widget import EnvelopeMapView

        self.envelope_map = EnvelopeMapView(self.explorer)
        self.envelope_choice = widgets.Dropdown(options=self.envelope_map.choices,
                                                value=self.envelope_map.environment,
                                                description="envelope")
        self.envelope_text = widgets.HTML(layout=widgets.Layout(width="320px"))
        self.envelope_choice.observe(self._on_envelope_choice, names="value")
        self._show_envelope_text()
        self.envelope_section = [
            widgets.HTML("<b>Operating envelope</b> (explorer envelope): hover a cell for "
                         "its images, interval and e-values; click it to inspect it"),
            widgets.HBox([self.envelope_map.widget,
                          widgets.VBox([self.envelope_choice, self.envelope_text])]),
        ]

    def _on_envelope_choice(self, change: Any) -> None:
        self.envelope_map.show(change["new"])
        self._show_envelope_text()

    def _show_envelope_text(self) -> None:
        words = f"{self.explorer.evidence.guarantee} {self.envelope_map.key()}"
        self.envelope_text.value = f"<small>{html.escape(words)}</small>"

    def _show_witnesses(self, view: Any) -> None:
        """The cell's witness images with their captions, before its sample images."""
        import ipywidgets as widgets

        evidence = view.evidence
        if evidence is None or not evidence.witnesses:
            self.witness_box.layout.display = "none"
            self.witness_images.children = ()
            return
        items = []
        for k, (witness, image) in enumerate(zip(evidence.witnesses, evidence.images)):
            objective = witness.objective
            caption = (f"<small><b>witness {k + 1}</b>, {html.escape(witness.environment)}: "
                       + ("perception failed" if objective is None else
                          f"distance / radius {objective:.3g}") + "</small>")
            parts: list[Any] = [widgets.HTML(caption)]
            if image is not None:
                key = ("witness", witness.cell, witness.environment)
                if key not in self._jpegs:
                    self._jpegs[key] = _encode(image)
                parts.insert(0, widgets.Image(value=self._jpegs[key], format="jpeg",
                                              layout=widgets.Layout(width="100%",
                                                                    max_width="256px")))
            items.append(widgets.VBox(parts, layout=widgets.Layout(max_width="264px")))
        self.witness_images.children = tuple(items)
        self.witness_box.layout.display = "flex"

    def _scatter_png(self, view: Any) -> tuple[bytes, str]:
        image = view.images[view.selected_image] if view.images else None
        key = (view.index, self.scatter.test_set, image.row if image else None)
        if key not in self._scatter_pngs:
            if len(self._scatter_pngs) > 256:
                self._scatter_pngs.clear()
            self.scatter.update(view)
            left, right = (html.escape(t) for t in self.scatter.last_titles)
            width = int(self.scatter.figure.get_figwidth() * self.scatter.figure.dpi)
            caption = (f"<div style='display:flex;width:{width}px;font-size:small'><b "
                       f"style='flex:1;text-align:center'>{left}</b><b style='flex:1;"
                       f"text-align:center'>{right}</b></div>")
            self._scatter_pngs[key] = (_figure_png(self.scatter.figure), caption)
        return self._scatter_pngs[key]

    # ------------------------------------------------------------------ CNN in the loop
    def run_cnn(self, wait: bool = False) -> None:
        """Run the perception in the loop from the current cell in a thread: the button is
        disabled and the bar counts control steps until the trajectories arrive."""
        if self.cnn_button is None or self.explorer.current is None:
            return
        if self._cnn_thread is not None and self._cnn_thread.is_alive():
            return
        self.cnn_button.disabled = True
        self.cnn_progress.value, self.cnn_progress.max = 0, max(1, self.explorer.steps)
        self.cnn_progress.layout.visibility = "visible"
        self.status.value = (f"<small>running {html.escape(self.explorer.perceive_label)} "
                             f"from cell {tuple(self.explorer.current.index)}...</small>")

        def progress(done: int, total: int) -> None:
            self.cnn_progress.value = done

        def work() -> None:
            message = ""
            try:
                self.explorer.add_cnn_trajectories(progress)
            except Exception as error:  # noqa: BLE001 - shown to the user, not lost in a thread
                message = f"<small>{html.escape(self.explorer.perceive_label)} failed: " \
                          f"{html.escape(str(error))}</small>"
            _on_main_thread(lambda: self._cnn_done(message))

        self._cnn_thread = threading.Thread(target=work, daemon=True, name="explorer-cnn")
        self._cnn_thread.start()
        if wait:
            self._cnn_thread.join()

    def _cnn_done(self, message: str) -> None:
        self.cnn_button.disabled = False
        self.cnn_progress.layout.visibility = "hidden"
        self.status.value = message

    def _on_trajectories(self, view: Any) -> None:
        # Called on the trajectories thread. Widget messages sent from two threads can reach
        # the browser out of order (ipykernel sends each thread's through its own pipe): a
        # late table of the previous cell then replaced the clicked cell's. So the update
        # runs on the kernel's main thread, where every click's update is sent, and checks
        # there that the view is still the current one.
        _on_main_thread(lambda: self._show_trajectories(view))

    def _show_trajectories(self, view: Any) -> None:
        if view is self.explorer.current:
            self.numbers.value = view.html_table()

    def close(self) -> None:
        """Stop listening, close the heatmap and the viewer."""
        self.explorer.unsubscribe(self._numbers_listener)
        self.explorer.unsubscribe(self._listener)
        self.explorer.unsubscribe(self._on_trajectories)
        self.heatmap.close()
        if self.envelope_map is not None:
            self.envelope_map.close()
        if self.viewer is not None:
            self.viewer.close()


def _on_main_thread(fn: Any) -> None:
    """Run ``fn`` on the Jupyter kernel's main thread (its IOLoop, thread-safe), or at once
    when already there or outside a kernel."""
    if threading.current_thread() is threading.main_thread():
        fn()
        return
    try:
        from IPython import get_ipython

        loop = getattr(getattr(get_ipython(), "kernel", None), "io_loop", None)
    except ImportError:  # pragma: no cover - IPython comes with ipywidgets
        loop = None
    if loop is None:
        fn()
    else:
        loop.add_callback(fn)

