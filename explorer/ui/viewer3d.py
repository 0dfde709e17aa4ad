"""The 3D view of a cell with viser: the road or field, the cell's samples as vehicle poses,
a camera frustum showing a selected image, closed-loop trajectories and the unsafe region.

World frame as ``explorer.scene``: x along the road (row), y to the left, z up, metres.
The scene is simple geometry (ground strips, markings, crop rows as stalks), not the
PyBullet meshes: it is for seeing where things are.

    >>> viewer = Viewer3D("gem", explorer=explorer)     # serves on 127.0.0.1 (any system spec)
    >>> print(viewer.url)                              # the port viser actually took
    >>> viewer.show(explorer.on_cell(3, 4))
    >>> viewer.close()

The server binds the loopback interface only. viser silently moves to the next free port
when the requested one is busy; ``url`` and ``port`` report the one it took.
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any, Self

import numpy as np

from explorer.errors import ExplorerError
from explorer.report.heatmap import OUTLINE_RGB
from explorer.systems import System, get_system
from explorer.ui.images import camera_wxyz, world_lines

LOOPBACK = ("127.0.0.1", "localhost", "::1")

COLOURS = {
    "perfect": (31, 119, 180),
    # a deep orange: viser's lighting brightens line colours, and (255, 127, 14) showed as
    # pale yellow (231, 198, 98) beside the yellow centre line (235, 200, 40)
    "cnn": (220, 60, 0),
    "worst_case": (123, 63, 181),
    "unsafe": (214, 39, 40),
    "inside": (44, 160, 44),
    "outside": (214, 39, 40),
}
LABELS = {
    "perfect": "perfect perception",
    "cnn": "CNN in the loop",
    "worst_case": "abstraction worst case",
}


@dataclass(frozen=True)
class Look:
    """How the viewer draws a kind of world (sizes in metres)."""

    world: str  # the scene's world type ("road", "field"), or "schematic" without a scene
    body: tuple[float, float, float]  # vehicle box (length, width, height)
    back: float  # box centre behind the state's reference point
    lift: float  # trajectories above the ground
    line: float  # trajectory thickness
    frustum: float  # camera frustum size
    frustum_line: float
    axes: tuple[float, float]  # origin frame (length, radius)
    camera_home: tuple[tuple[float, float, float], tuple[float, float, float]]
    unsafe_width: float  # width of the drawn unsafe bands
    scale: float = 1.0  # lane-marking and margin scale


# By the scene file's world type: a road is drawn at car size, a field at robot size.
LOOKS = {
    "road": Look("road", (2.6, 1.3, 0.25), 0.0, 0.35, 0.12, 1.2, 0.03, (0.5, 0.02),
                 ((-7.0, -8.0, 9.0), (12.0, 0.0, 0.0)), 4.0),
    "field": Look("field", (0.5, 0.3, 0.06), 0.0, 0.08, 0.02, 0.25, 0.006, (0.15, 0.008),
                  ((-2.0, -2.2, 2.6), (4.0, 0.0, 0.0)), 0.35),
}


def look_of(system: System) -> Look:
    """The look of ``system``'s world: its scene's, or a schematic lane at its own size."""
    if system.scene is not None:
        from explorer.scene import load_spec

        world = load_spec(system.scene).base.get("world", {}).get("type")
        look = LOOKS.get(world)
        if look is not None:
            # a wheel base L puts the reference point on the front axle: the body sits behind
            return replace(look, back=float(system.constants.get("L", 0.0)) / 2.0)
    # no scene: the road's look scaled to the system's lateral size (its unsafe limit)
    half = next((b.limit for b in system.unsafe if b.variable == "y"),
                max(abs(v) for v in system.domain.get("y", (-2.0, 2.0))))
    k = half / 2.0
    road = LOOKS["road"]
    return Look(
        "schematic", tuple(k * v for v in road.body), 0.0, k * road.lift, k * road.line,
        k * road.frustum, k * road.frustum_line, (k * road.axes[0], k * road.axes[1]),
        tuple(tuple(k * v for v in p) for p in road.camera_home), k * road.unsafe_width, k,
    )


def _schematic_lines(system: System) -> tuple[tuple[float, str], ...]:
    """A scene-less system's lane: its centre line and the unsafe limits across y."""
    limits = [b.limit for b in system.unsafe if b.variable == "y"]
    half = limits[0] if limits else max(abs(v) for v in system.domain.get("y", (-1.0, 1.0)))
    return ((-half, "edge"), (0.0, "centre"), (half, "edge"))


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


def _box_mesh(length: float, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and faces (12, 3) of a box centred at the origin."""
    hx, hy, hz = length / 2, width / 2, height / 2
    v = np.array(
        [[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
        dtype=np.float32,
    )
    f = np.array(
        [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ],
        dtype=np.uint32,
    )
    return v, f


def _cylinder_mesh(radius: float, height: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.zeros(sides)]),
            np.column_stack([ring, np.full(sides, height)]),
            [[0, 0, height]],
        ]
    ).astype(np.float32)
    faces = []
    for k in range(sides):
        n = (k + 1) % sides
        faces += [[k, n, sides + k], [n, sides + n, sides + k], [sides + k, sides + n, 2 * sides]]
    return v, np.array(faces, dtype=np.uint32)


def _yaw_wxyz(theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    return np.column_stack(
        [np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2)]
    ).astype(np.float32)


def _segments(path: np.ndarray, z: float) -> np.ndarray:
    """(T, 3) states -> (T-1, 2, 3) line segments on the ground at height z."""
    pts = np.column_stack([path[:, 0], path[:, 1], np.full(len(path), z)])
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


class Viewer3D:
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
        self._build_scene()
        self._build_gui()
        if explorer is not None:
            self._build_partition_map()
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

    # ------------------------------------------------------------------ static scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        # Nothing here casts a shadow, but the default lights render three shadow-map
        # cascades every frame: most of a frame in software WebGL (headless Chromium).
        scene.configure_default_lights(cast_shadow=False)
        s, look = self.system, self.look
        x0, x1 = -10.0, max(s.x_range[1], 30.0) + 20.0
        length, mid = x1 - x0, 0.5 * (x0 + x1)
        unsafe_y = next((b.limit for b in s.unsafe if b.variable == "y"), None)
        if look.world == "field":
            self._ground(mid, 0.0, length, 6.0, (120, 92, 62))
            stalk_v, stalk_f = _cylinder_mesh(0.03, 0.6)
            xs = np.arange(x0, x1, 0.30)
            rows = [y for y, _ in world_lines(s.scene, self.env)]
            pos = np.array([[x, y, 0.0] for y in rows for x in xs], dtype=np.float32)
            wxyz = np.tile(np.array([[1.0, 0, 0, 0]], np.float32), (len(pos), 1))
            scene.add_batched_meshes_simple(
                "/world/stalks",
                stalk_v,
                stalk_f,
                wxyz,
                pos,
                batched_colors=(60, 150, 50),
                lod="off",
                cast_shadow=False,
                receive_shadow=False,
            )
        else:
            lines = (world_lines(s.scene, self.env) if look.world == "road"
                     else _schematic_lines(s))
            ys = [y for y, _ in lines]
            lo, hi = min(ys) - look.scale, max(ys) + look.scale
            self._ground(mid, 0.0, length, max(60.0 * look.scale, 3 * (hi - lo)), (86, 125, 70))
            self._ground(mid, 0.5 * (lo + hi), length, hi - lo, (80, 80, 84), z=0.005)
            marking = 0.2 * look.scale
            for k, (y, kind) in enumerate(lines):
                colour = (235, 200, 40) if kind == "centre" else (240, 240, 240)
                if kind == "dashed":
                    centres = np.arange(x0, x1, 6.0) + 1.5
                    pos = np.column_stack(
                        [centres, np.full_like(centres, y), np.full_like(centres, 0.01)]
                    ).astype(np.float32)
                    v, f = _box_mesh(3.0, marking, 0.01)
                    wxyz = np.tile(np.array([[1.0, 0, 0, 0]], np.float32), (len(pos), 1))
                    scene.add_batched_meshes_simple(
                        f"/world/marking_{k}",
                        v,
                        f,
                        wxyz,
                        pos,
                        batched_colors=colour,
                        lod="off",
                        cast_shadow=False,
                        receive_shadow=False,
                    )
                else:
                    scene.add_box(
                        f"/world/marking_{k}",
                        color=colour,
                        dimensions=(length, marking, 0.01),
                        position=(mid, y, 0.01),
                        cast_shadow=False,
                        receive_shadow=False,
                    )
        self._camera_home = look.camera_home
        if unsafe_y is not None:
            for sign, name in ((1, "left"), (-1, "right")):
                scene.add_box(
                    f"/unsafe/{name}",
                    color=COLOURS["unsafe"],
                    dimensions=(length, look.unsafe_width, 0.04),
                    opacity=0.35,
                    position=(mid, sign * (unsafe_y + look.unsafe_width / 2), 0.03),
                    cast_shadow=False,
                    receive_shadow=False,
                )
            # behind the start line, beside the band: the poses start at x = 0
            scene.add_label(
                "/unsafe/label", f"unsafe |y| > {unsafe_y:g} m",
                position=(x0 + 2.0 * look.scale, unsafe_y + look.unsafe_width, 0.2),
            )
        scene.add_frame("/world/origin", axes_length=look.axes[0], axes_radius=look.axes[1])
        position, look_at = self._camera_home
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at

    def _ground(
        self, x: float, y: float, length: float, width: float, colour: tuple, z: float = 0.0
    ) -> None:
        self.server.scene.add_box(
            f"/world/ground_{len(self._layers)}_{y:.2f}_{z:.3f}",
            color=colour,
            dimensions=(length, width, 0.01),
            position=(x, y, z - 0.005),
            cast_shadow=False,
            receive_shadow=False,
        )

    # ------------------------------------------------------------------ partition map
    def map_point(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Ground-plane (x, y) of partition points (y, theta): the map lies before the start
        line, y at its true lateral place, theta along the road (low theta farthest back)."""
        (ylo, yhi), (tlo, thi) = self.explorer.abstraction.domain["y"], \
            self.explorer.abstraction.domain["theta"]
        length = 3.0 * (yhi - ylo)
        x_end = -0.5 * (yhi - ylo)
        x = x_end - length + (np.asarray(theta) - tlo) / (thi - tlo) * length
        return np.stack([x, np.asarray(y, float)], axis=-1)

    def _flat(self, points: np.ndarray, z: float) -> np.ndarray:
        """Segments (N - 1, 2, 3) joining ground points (N, 2) at height z."""
        p = np.column_stack([points, np.full(len(points), z)]).astype(np.float32)
        return np.stack([p[:-1], p[1:]], axis=1)

    def _cell_outline(self, cell: Any, z: float) -> np.ndarray:
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        ring = self.map_point(np.array([ylo, yhi, yhi, ylo, ylo]),
                              np.array([tlo, tlo, thi, thi, tlo]))
        return self._flat(ring, z)

    def _build_partition_map(self) -> None:
        """The partition laid on the ground (cell outlines), and for a sublevel-form
        abstraction its level set V(m*(x)) = c as a line over it (issue 14)."""
        from explorer.report.precision_maps import LEVEL_SET_COLOUR, level_set_lines

        scene = self.server.scene
        a = self.explorer.abstraction
        z = 2 * self.look.lift / 3
        outlines = np.concatenate([self._cell_outline(c, z) for c in a.cells])
        scene.add_line_segments("/map/cells", outlines, (200, 200, 200),
                                thickness=self.look.line / 3)
        lines = level_set_lines(a.data)
        if lines:
            segments = np.concatenate([self._flat(self.map_point(line[:, 0], line[:, 1]),
                                                  z + 0.01) for line in lines])
            self._layers["level_set"] = scene.add_line_segments(
                "/map/level_set", segments, _rgb(LEVEL_SET_COLOUR), thickness=self.look.line)
        (_, yhi), (tlo, thi) = a.domain["y"], a.domain["theta"]
        corner = self.map_point(np.array([yhi]), np.array([tlo]))[0]
        scene.add_label("/map/label", "partition: y across, theta along the road "
                        f"({math.degrees(tlo):+.0f} to {math.degrees(thi):+.0f} deg)",
                        position=(float(corner[0]), float(corner[1]) + 0.2, 0.3))

    def _show_map_cell(self, view: Any) -> None:
        outline = self._cell_outline(view.cell, 2 * self.look.lift / 3 + 0.02)
        self._put_lines("map_cell", "/map/cell", outline,
                        np.tile(np.array(OUTLINE_RGB, np.uint8), (len(outline), 2, 1)),
                        self.look.line)

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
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

        # numbered as in the notebook (explorer.ui.images.image_label): 1..n
        self._sample = gui.add_slider("image", min=1, max=2, step=1, initial_value=1,
                                      disabled=True)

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

        self._image = gui.add_image(np.zeros((8, 16, 3), np.uint8), label="selected image")
        gui.add_html(legend_html(getattr(self.explorer, "perceive_label", LABELS["cnn"])))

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

    def _apply_visibility(self) -> None:
        for key, handle in self._layers.items():
            toggle = self._toggles.get(key.split(":")[0])
            if toggle is not None or key in self._empty:
                handle.visible = key not in self._empty and (toggle is None or bool(toggle.value))

    def shown(self, key: str) -> bool:
        """Whether layer ``key`` ("poses", "frustum", "perfect:lines", ...) is drawn."""
        handle = self._layers.get(key)
        return handle is not None and key not in self._empty and bool(handle.visible)

    # ------------------------------------------------------------------ per cell
    def show_numbers(self, view: Any) -> None:
        """Draw what ``view`` has before its images: poses, numbers, heatmap, partition map
        (the previous cell's frustum goes)."""
        if self._closed:
            return
        with self._lock:
            self._show_cell(view)
            with self.server.atomic():
                self._show_frustum(view)
            self._early = view

    def show(self, view: Any) -> None:
        """Draw ``view`` (a ``CellView``): poses, frustum, trajectories, the numbers."""
        if self._closed:
            return
        with self._lock:
            early, self._early = self._early, None
            if early is not None and early is self.view and early.index == view.index:
                self.view = view  # the cell is drawn: add its images (and sync trajectories)
                with self.server.atomic():
                    self._show_trajectories(view)
            else:
                self._show_cell(view)
            with self.server.atomic():
                self._show_frustum(view)
            n = len(view.images)
            self._sample.disabled = n <= 1
            self._sample.max = max(2, n)
            if int(self._sample.value) != view.selected_image + 1:
                self._sample.value = view.selected_image + 1

    def _show_cell(self, view: Any) -> None:
        """Everything of ``view`` but its images (caller holds the lock): the text first,
        sent on its own, then the scene. In the browser a scene change costs frames (in
        software WebGL about half a second each), and text sent with it waited for them."""
        self.view = view
        with self.server.atomic():
            self._md.content = self._markdown(view)
            if self._cell_dropdown is not None:
                value = ",".join(str(k) for k in view.index)
                if self._cell_dropdown.value != value:
                    self._cell_dropdown.value = value
        self.server.flush()
        with self.server.atomic():
            self._show_poses(view)
            self._show_trajectories(view, text=False)
            if self.explorer is not None:
                if self._heatmap is not None:
                    self._show_heatmap(view)
                self._show_map_cell(view)

    def show_trajectories(self, view: Any) -> None:
        """Redraw only the trajectories (and the numbers) of ``view``."""
        if self._closed or view is not self.view:
            return
        with self._lock, self.server.atomic():
            self._show_trajectories(view)

    def _show_trajectories(self, view: Any, text: bool = True) -> None:
        look = self.look
        for mode in ("perfect", "cnn", "worst_case"):
            key = f"{mode}:lines"
            t = view.trajectories.get(mode)
            if t is None:
                self._empty.add(key)
                continue
            lift = look.lift
            upto = 1 + max(1, round(float(self._time.value) / self._dt()))  # the time slider
            paths = [p[:upto] for p in t.states]
            segments = np.concatenate(
                [_segments(p, lift + 0.01 * k) for k, p in enumerate(paths)]
            )
            unsafe = self.system.is_unsafe(np.concatenate([p[1:] for p in paths]))
            colours = np.tile(np.array(COLOURS[mode], np.uint8), (len(segments), 2, 1))
            colours[unsafe] = COLOURS["unsafe"]
            self._put_lines(key, f"/cell/trajectories/{mode}", segments, colours, look.line)
        if text:
            self._md.content = self._markdown(view)
        self._apply_visibility()

    def _put_lines(self, key: str, name: str, segments: np.ndarray, colours: Any,
                   thickness: float) -> None:
        """Show line segments in layer ``key``: its node's points and colours updated in
        place when their shapes stay, else a new node."""
        handle = self._layers.get(key)
        self._empty.discard(key)
        if handle is not None and handle.points.shape == segments.shape and (
                np.shape(colours) == np.shape(handle.colors)):
            handle.points, handle.colors = segments, colours
            return
        if handle is not None:
            handle.remove()
        self._layers[key] = self.server.scene.add_line_segments(
            name, segments, colours, thickness=thickness)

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
        labels = dict(LABELS)
        if self.explorer is not None:
            labels["cnn"] = getattr(self.explorer, "perceive_label", LABELS["cnn"])
        legend = " · ".join(
            f"{labels[m]}: {len(t.unsafe)} runs, {int(t.unsafe.sum())} unsafe"
            for m, t in view.trajectories.items()
        )
        if not getattr(view, "trajectories_ready", True):
            legend = "trajectories: computing..."
        return view.markdown() + "\n\n" + legend

    def _show_poses(self, view: Any) -> None:
        scene = self.server.scene
        name = self.explorer.test_set if self.explorer is not None else None
        samples = view.precision.get(name) if name else None
        if samples is None:
            samples = next((s for s in view.precision.values() if s.n), None)
        table = (
            self.explorer.test_sets.get(samples.name)
            if samples is not None and self.explorer is not None
            else None
        )
        if samples is None or table is None or samples.n == 0:
            self._empty.add("poses")
            self._apply_visibility()
            return
        states = table.states(samples.rows)
        body, back = self.look.body, self.look.back
        v, f = _box_mesh(*body)
        c, s = np.cos(states[:, 2]), np.sin(states[:, 2])
        pos = np.column_stack(
            [
                states[:, 0] - back * c,
                states[:, 1] - back * s,
                np.full(len(states), body[2] / 2 + 0.02),
            ]
        ).astype(np.float32)
        colours = np.where(
            samples.inside[:, None], np.array(COLOURS["inside"]), np.array(COLOURS["outside"])
        ).astype(np.uint8)
        wxyz = _yaw_wxyz(states[:, 2])
        handle = self._layers.get("poses")
        self._empty.discard("poses")
        if handle is not None and handle.batched_positions.shape == pos.shape:
            handle.batched_positions, handle.batched_wxyzs = pos, wxyz
            handle.batched_colors = colours
            return
        if handle is not None:
            handle.remove()
        self._layers["poses"] = scene.add_batched_meshes_simple(
            "/cell/poses",
            v,
            f,
            wxyz,
            pos,
            batched_colors=colours,
            opacity=0.85,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )

    def _show_frustum(self, view: Any) -> None:
        scene = self.server.scene
        handle = self._layers.get("frustum")
        if not view.images:
            self._image.image = np.zeros((8, 16, 3), np.uint8)
            if handle is not None:
                handle.visible = False
            return
        item = view.images[min(view.selected_image, len(view.images) - 1)]
        image = item.image
        step = max(1, image.shape[1] // 256)
        small = np.ascontiguousarray(image[::step, ::step])
        self._image.image = small
        camera = item.camera
        if camera is None:
            if handle is not None:
                handle.visible = False
            return
        spec = camera.spec
        vfov = 2.0 * math.atan((spec.height / 2.0) / spec.fx)
        scale = self.look.frustum
        if handle is not None:  # moved and re-textured in place
            handle.fov, handle.aspect = vfov, spec.width / spec.height
            handle.image = small
            handle.wxyz = camera_wxyz(camera)
            handle.position = tuple(float(v) for v in camera.position)
            handle.visible = True
            return
        self._layers["frustum"] = scene.add_camera_frustum(
            "/cell/camera",
            fov=vfov,
            aspect=spec.width / spec.height,
            scale=scale,
            image=small,
            format="jpeg",
            jpeg_quality=80,
            wxyz=camera_wxyz(camera),
            position=tuple(float(v) for v in camera.position),
            color=(230, 0, 126),
            thickness=self.look.frustum_line,
        )

    # ------------------------------------------------------------------ embedding
    def iframe(self, height: int = 520, width: str = "100%") -> Any:
        """An ipywidgets HTML holding an iframe to the live viewer (for notebooks)."""
        import ipywidgets as widgets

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


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[k:k + 2], 16) for k in (1, 3, 5))


def legend_html(cnn_label: str = LABELS["cnn"]) -> str:
    """What the 3D view's colours mean (a swatch per kind of object)."""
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
        ((230, 0, 126), "camera of the selected image"),
        ((235, 200, 40), "centre line"),
        ((200, 200, 200), "partition on the ground before the start (y across, theta along)"),
        (_rgb(LEVEL_SET_COLOUR), "level set V(m*(x)) = c (sublevel form)"),
    ]
    body = "".join(f"<div>{swatch(c)}{text}</div>" for c, text in rows)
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
