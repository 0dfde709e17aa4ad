"""The 3D view of a cell with viser: the road or field, the cell's samples as vehicle poses,
a camera frustum showing a selected image, closed-loop trajectories and the unsafe region.

    >>> viewer = Viewer3D("gem", explorer=explorer)     # serves on 127.0.0.1 (any system spec)
    >>> print(viewer.url)                              # the port viser actually took
    >>> viewer.show(explorer.on_cell(3, 4))
    >>> viewer.close()

The server binds the loopback interface only. viser silently moves to the next free port
when the requested one is busy; ``url`` and ``port`` report the one it took.

Its parts: the static world (``viewer_world``), the side panel's controls
(``viewer_gui``) and the layers of the cell shown (``viewer_layers``).
"""

from __future__ import annotations

import contextlib
import io
import threading
from collections.abc import Iterator
from typing import Any, Self

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import System, get_system
from explorer.ui.trajectories import LABELS
from explorer.ui.viewer_gui import ViewerGui, legend_html, precision_picture
from explorer.ui.viewer_layers import CellLayers
from explorer.ui.viewer_world import (
    COLOURS,
    LOOKS,
    Look,
    add_partition_map,
    add_world,
    look_of,
    map_point,
)

__all__ = ["COLOURS", "LABELS", "LOOKS", "Look", "Viewer3D", "legend_html", "look_of",
           "precision_picture"]

LOOPBACK = ("127.0.0.1", "localhost", "::1")
EMBEDDED_PANEL_PX = 240
"""Width of the viewer's panel once it is embedded in a notebook (``Viewer3D.iframe``)."""

@contextlib.contextmanager
def _quiet(enabled: bool) -> Iterator[None]:
    """Silence viser's banner (printed with rich, which in Jupyter displays, not prints)."""
    if not enabled:
        yield
        return
    try:
        import rich

        console = rich.get_console()
    except ImportError:  # pragma: no cover - viser depends on rich
        console = None
    quiet = console.quiet if console is not None else False
    if console is not None:
        console.quiet = True
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        if console is not None:
            console.quiet = quiet


class Viewer3D(CellLayers, ViewerGui):
    """A viser server showing one cell at a time.

    Args:
        system: the system (or its name).
        explorer: a ``CellExplorer``; gives the GUI a cell picker and follows its clicks.
        port: port to ask for (viser takes the next free one if busy).
        host: loopback address to bind; anything else is refused.
        env: the environment whose road or field is drawn (default the scene's base).
    """

    def __init__(
        self,
        system: System | str,
        *,
        explorer: Any = None,
        port: int = 8080,
        host: str = "127.0.0.1",
        env: str | None = None,
        verbose: bool = False,
        follow: bool = True,
    ) -> None:
        import viser

        if host not in LOOPBACK:
            raise ExplorerError(f"the viewer binds the loopback interface only, not {host!r}")
        self.system = get_system(system)
        self.look = look_of(self.system)
        self.explorer = explorer
        with _quiet(not verbose):  # viser prints a banner; callers print the URL themselves
            self.server = viser.ViserServer(
                host=host, port=int(port), verbose=verbose, label=f"explorer: {self.system.name}"
            )
        self.port = int(self.server.get_port())
        self.host = host
        self.env = env
        self.view: Any = None
        self._lock = threading.RLock()
        self._closed = False
        self._layers: dict[str, Any] = {}
        # Layers kept but hidden because the current cell has nothing to draw in them: a
        # node is updated in place from cell to cell, never removed and added again (a new
        # node costs the browser a mount, a material and frames).
        self._empty: set[str] = set()
        self._heatmaps: dict[str, Any] = {}  # test set -> (picture, cell -> pixel box)
        add_world(self.server, self.system, self.look, env)
        self._build_gui()
        if explorer is not None:
            level_set = add_partition_map(self.server, explorer.abstraction, self.look)
            if level_set is not None:
                self._layers["level_set"] = level_set
        self._listener = None
        self._early: Any = None  # the numbers-only view shown before its images
        if explorer is not None and follow:
            # Poses, numbers and the heatmap go out before a first visit's images are
            # rendered; the camera image and frustum follow (show()).
            if hasattr(explorer, "subscribe_numbers"):
                explorer.subscribe_numbers(self.show_numbers)
            self._listener = explorer.subscribe(self.show)
            explorer.subscribe_trajectories(self.show_trajectories)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host == "localhost" else self.host
        return f"http://{host}:{self.port}/"

    def map_point(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Ground-plane (x, y) of partition points (y, theta) (``viewer_world.map_point``)."""
        return map_point(self.explorer.abstraction, y, theta)

    # ------------------------------------------------------------------ embedding
    def iframe(self, height: int = 600, width: str = "100%") -> Any:
        """An ipywidgets HTML holding an iframe to the live viewer (for notebooks). The
        viewer's panel narrows to ``EMBEDDED_PANEL_PX``: at its usual width it covered a
        third of a notebook-wide scene (the notebook's own panel has the cell's numbers)."""
        import ipywidgets as widgets

        self.server.gui.main_panel.set_width(EMBEDDED_PANEL_PX)
        return widgets.HTML(
            f"<iframe src='{self.url}' style='width:{width};height:{height}px;border:0' "
            f"title='explorer 3D view'></iframe>"
        )

    def as_html(self) -> str:
        """A self-contained static page of the current scene (viser's export)."""
        return self.server.scene.as_html()

    def set_camera(
        self, position: tuple[float, float, float], look_at: tuple[float, float, float]
    ) -> None:
        for client in self.server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = look_at
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at

    def close(self) -> None:
        """Stop the server and stop following the explorer."""
        if self._closed:
            return
        self._closed = True
        if self._listener is not None and self.explorer is not None:
            self.explorer.unsubscribe(self._listener)
            self.explorer.unsubscribe(self.show_trajectories)
            self.explorer.unsubscribe(self.show_numbers)
        with _quiet(True):
            self.server.stop()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
