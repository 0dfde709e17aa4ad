"""The cell explorer: state plus ``on_cell(i, j)``, which gathers everything about a cell.

``CellExplorer`` holds an abstraction, its test sets (and optionally the training samples),
an image source and a perception for closed-loop runs. ``on_cell(i, j)`` returns a
``CellView`` (``panel_model``): plain data that the widgets, the 3D viewer and the HTML
report draw, and that tests inspect directly. Views listening with ``subscribe`` are told
of every click. The images come through a cache, rendered ahead for the likely next cells
(``prefetch``); background trajectories come from ``trajectory_worker``.

    >>> from explorer.ui import CellExplorer
    >>> explorer = CellExplorer("abstraction.json", test_sets={"two_lane": "data/test2"})
    >>> view = explorer.on_cell(3, 4)
    >>> view.precision["two_lane"].value, view.radius, view.cbmc
"""

from __future__ import annotations

import atexit
import os
import threading
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction, norm_of
from explorer.errors import ExplorerError
from explorer.report.cell_states import CellMeaning, cell_meaning, zero_band
from explorer.systems import System, get_system
from explorer.ui import trajectories as traj
from explorer.ui.evidence import Evidence, witness_image
from explorer.ui.images import ImageSource, SceneImages, annotated_image, default_images
from explorer.ui.model import SampleTable, as_sample_table
from explorer.ui.panel_evidence import CellEvidence
from explorer.ui.panel_model import (
    CellImage,
    CellSamples,
    CellView,
    Listener,
    certificate_formula,
    form_text,
    note_text,
)
from explorer.ui.prefetch import ImageCache, Prefetcher
from explorer.ui.render_process import ProcessImages
from explorer.ui.trajectory_worker import TrajectoryWorker, tell_trajectories

__all__ = ["CellExplorer", "CellImage", "CellSamples", "CellView", "note_text"]

# Explorers with a prefetch thread: closed when the interpreter exits, so no thread is inside
# the renderer while the process tears down (see CellExplorer.close).
_OPEN_EXPLORERS: weakref.WeakSet[CellExplorer] = weakref.WeakSet()


@atexit.register
def _close_open_explorers() -> None:
    for explorer in list(_OPEN_EXPLORERS):
        explorer.close(timeout=10.0)


class CellExplorer:
    """State of an exploration and the click logic.

    Args:
        abstraction: path to ``abstraction.json``, its parsed document or an Abstraction.
        test_sets: name -> samples (a samples folder, a CSV file, a table or a mapping of
            columns); precision is shown per name. A single table with a ``split`` column
            may be given as ``samples`` instead.
        train: the training samples (for counts).
        system: the system; default the abstraction's.
        images: where camera images come from (default: the PyBullet scene if it works,
            else the schematic drawing); ``False`` for no images.
        perceive: perception in the loop, ``states (N, 3) -> percepts (N, 2)``, for the
            ``cnn`` trajectories; None leaves them out.
        perceive_label: what the ``cnn`` trajectories are called in legends.
        cnn_on_click: run the ``cnn`` trajectories on every click (rendering + CNN per
            step is slow: by default they run on request, ``add_cnn_trajectories``).
        trajectory_mode: ``"sync"`` (``on_cell`` returns with the trajectories),
            ``"background"`` (the views are told first, the trajectories follow from a
            thread: ``subscribe_trajectories``, ``wait_trajectories``) or ``"off"``.
        n_images: images re-rendered per click.
        prefetch: after a click, render the images of this many likely next cells in a
            thread (the viewer's next and previous cell, then the heatmap neighbours), so a
            first visit there finds them rendered; 0 for none. A new click stops it.
        n_trajectories: initial states per trajectory kind.
        horizon_s: simulated seconds per trajectory.
        render_process: render scene images (``SceneImages``) in a worker process
            (``explorer.ui.render_process``): PyBullet holds the GIL while it renders, which
            stalled the kernel's widget updates; the same images either way.
        envelope: an ``explorer envelope`` folder of this abstraction: each cell's view
            holds its rows (per environment) and its worst environment.
        corners: an ``explorer corners`` folder of this abstraction: each cell's view holds
            its witnesses, first (``explorer.ui.evidence``; both are checked against the
            abstraction file's sha256).
    """

    def __init__(
        self,
        abstraction: Any,
        test_sets: Mapping[str, Any] | None = None,
        *,
        samples: Any = None,
        train: Any = None,
        system: System | str | None = None,
        images: ImageSource | bool | None = None,
        perceive: Callable[[np.ndarray], np.ndarray] | None = None,
        perceive_label: str = "CNN in the loop",
        cnn_on_click: bool = False,
        trajectory_mode: str = "sync",
        n_images: int = 4,
        prefetch: int = 0,
        n_trajectories: int = 3,
        horizon_s: float = 8.0,
        seed: int = 0,
        render_process: bool = True,
        envelope: str | os.PathLike | None = None,
        corners: str | os.PathLike | None = None,
    ) -> None:
        self.abstraction = Abstraction.load(abstraction)
        self.evidence = (Evidence.load(self.abstraction, envelope=envelope, corners=corners)
                         if envelope is not None or corners is not None else None)
        if system is None:
            self.system = self.abstraction.definition()
        else:
            self.system = get_system(system) if isinstance(system, str) else system
        sets: dict[str, SampleTable] = {}
        if samples is not None:
            table = as_sample_table(samples)
            if "split" in table:
                for name in sorted(set(table["split"].tolist())):
                    if name != "train":
                        sets[name] = table.where("split", name)
                if train is None and (table["split"] == "train").any():
                    train = table.where("split", "train")
            else:
                sets["test"] = table
        for name, source in (test_sets or {}).items():
            sets[str(name)] = as_sample_table(source)
        self.test_sets = sets
        self.train = as_sample_table(train) if train is not None else None
        if images is None or images is True:  # a system without a scene has no images
            self.images: ImageSource | None = (
                default_images(self.system.scene) if self.system.scene is not None else None
            )
        elif images is False:
            self.images = None
        else:
            self.images = images
        if render_process and isinstance(self.images, SceneImages):
            self.images = ProcessImages(self.images)
        self.perceive = perceive
        self.perceive_label = perceive_label
        self.cnn_on_click = bool(cnn_on_click)
        if trajectory_mode not in ("sync", "background", "off"):
            raise ExplorerError(
                f"trajectory_mode must be sync, background or off, not {trajectory_mode!r}"
            )
        self.trajectory_mode = trajectory_mode
        self.n_images = int(n_images)
        self.prefetch = int(prefetch)
        self.n_trajectories = int(n_trajectories)
        self.steps = traj.default_steps(self.system, horizon_s)
        self.seed = seed
        names = list(self.test_sets) or self.abstraction.test_set_names()
        self.test_set: str | None = names[0] if names else None
        self.current: CellView | None = None
        self._listeners: list[Listener] = []
        self._lock = threading.RLock()  # clicks arrive from Jupyter and from viser's thread
        self._trajectory_listeners: list[Listener] = []
        self._numbers_listeners: list[Listener] = []
        # the click's number: the work of an earlier click (prefetch, runs) is stale
        self._generation = 0
        self._trajectory_worker = TrajectoryWorker(
            lambda position, cancelled: self.trajectories(position, cancelled=cancelled),
            lambda: self._generation, self._lock, self._trajectory_listeners)
        # self._render looked up at each render: a test may wrap it on the instance
        self._image_cache = ImageCache(
            lambda name, row: self._render(self.test_sets[name].record(row)))
        self._prefetcher = Prefetcher(self._prefetch)
        self._fallback_images: ImageSource | None = None
        self._witness_images: dict[tuple[str, str], np.ndarray | None] = {}
        self.image_errors: list[str] = []
        # Cell membership of every test sample, once (positions into abstraction.cells).
        self._members: dict[str, list[np.ndarray]] = {}
        for name, table in self.test_sets.items():
            self._members[name] = self._group(table)
        self._train_members = self._group(self.train) if self.train is not None else None
        # decrease form: the cells where V = 0 (their "no ball" reason), found once
        self.zero_band = zero_band(self.abstraction)

    @property
    def _thread(self) -> threading.Thread | None:
        """The thread of the latest background trajectories (None before the first)."""
        return self._trajectory_worker.thread

    @property
    def _prefetch_worker(self) -> threading.Thread | None:
        """The prefetch thread (None before the first prefetch)."""
        return self._prefetcher.thread

    # ------------------------------------------------------------------ structure
    @property
    def shape(self) -> tuple[int, int]:
        return self.abstraction.shape

    @property
    def test_set_names(self) -> list[str]:
        return list(self.test_sets) or self.abstraction.test_set_names()

    def _group(self, table: SampleTable) -> list[np.ndarray]:
        where = self.abstraction.locate(table["y"], table["theta"])
        order = np.argsort(where, kind="stable")
        counts = np.bincount(where[where >= 0], minlength=len(self.abstraction.cells))
        start = int((where < 0).sum())
        groups = []
        for count in counts:
            groups.append(order[start : start + count])
            start += count
        return groups

    def subscribe(self, listener: Listener) -> Listener:
        """Call ``listener(view)`` after every ``on_cell``; returns it (for unsubscribe)."""
        self._listeners.append(listener)
        return listener

    def unsubscribe(self, listener: Listener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)
        if listener in self._trajectory_listeners:
            self._trajectory_listeners.remove(listener)
        if listener in self._numbers_listeners:
            self._numbers_listeners.remove(listener)

    def subscribe_numbers(self, listener: Listener) -> Listener:
        """Call ``listener(view)`` on every click as soon as the numbers are known, before
        the images are rendered (``view.images`` is empty then); the full view follows
        through ``subscribe``. A first visit's images take most of a click: the table shows
        at once and the images fill in after."""
        self._numbers_listeners.append(listener)
        return listener

    def subscribe_trajectories(self, listener: Listener) -> Listener:
        """Call ``listener(view)`` whenever a view's trajectories change (background runs,
        ``add_cnn_trajectories``)."""
        self._trajectory_listeners.append(listener)
        return listener

    def wait_trajectories(self, timeout: float | None = 60.0) -> CellView | None:
        """Wait for the current cell's background trajectories; returns the current view."""
        self._trajectory_worker.wait(timeout)
        return self.current

    # ------------------------------------------------------------------ numbers per cell
    def cell_samples(self, name: str, position: int) -> CellSamples:
        """The test set ``name``'s samples in the cell at ``position`` with the ball test."""
        table = self.test_sets[name]
        cell = self.abstraction.cells[position]
        rows = self._members[name][position]
        truth = table.truths(rows, self.system)
        percept = table.percepts(rows)
        centre = cell.centres(truth)
        distance = norm_of(percept - centre, self.abstraction.norm)
        failed = ~np.isfinite(percept).all(axis=1)
        if "flag" in table:
            failed |= table["flag"][rows] != 0
        at = np.full(len(truth), position, np.int64)
        inside = self.abstraction.ball_contains(at, truth, percept) & ~failed
        return CellSamples(
            name,
            rows,
            truth,
            percept,
            centre,
            distance,
            inside,
            int(failed.sum()),
            cell.precision.get(name),
        )

    def precision_by_cell(self, name: str | None = None) -> dict[tuple[int, ...], float]:
        """Precision of every cell (refined ones too) by index; NaN without samples."""
        name = name or self.test_set
        out = {}
        for position, cell in enumerate(self.abstraction.cells):
            if name in self.test_sets:
                value = self.cell_samples(name, position).value
            else:
                entry = cell.precision.get(name or "") or {}
                value = entry.get("value") if isinstance(entry, Mapping) else None
            out[cell.index] = np.nan if value is None else float(value)
        return out

    def meaning(self, position: int, name: str | None = None) -> CellMeaning:
        """The state of the cell at ``position`` on test set ``name`` (default the shown
        one), with its reason and fix (``explorer.report.cell_states``)."""
        name = name or self.test_set
        cell = self.abstraction.cells[position]
        if name in self.test_sets:
            value = self.cell_samples(name, position).value
        else:
            entry = cell.precision.get(name or "") or {}
            value = entry.get("value") if isinstance(entry, Mapping) else None
        return cell_meaning(cell, value, in_zero_band=bool(self.zero_band[position]),
                            test_set=name)

    def precision_grid(self, name: str | None = None) -> np.ndarray:
        """Precision per cell of a test set (shape of the grid; NaN without samples).

        From the samples when the explorer has them, else from ``abstraction.json``.
        """
        name = name or self.test_set
        if name not in self.test_sets:
            return self.abstraction.grid("precision", name)
        grid = np.full(self.shape, np.nan)
        for position, cell in enumerate(self.abstraction.cells):
            if len(cell.index) == 2:
                value = self.cell_samples(name, position).value
                grid[cell.index] = np.nan if value is None else value
        return grid

    # ------------------------------------------------------------------ the click
    def on_cell(self, i: int, j: int, *more: int, test_set: str | None = None) -> CellView:
        """Everything about cell (i, j) (a refined cell: its longer index, e.g. 3, 4, 1, 0);
        tells the subscribed views."""
        with self._lock:
            return self._on_cell((i, j, *more), test_set)

    def _on_cell(self, index: tuple[int, ...], test_set: str | None) -> CellView:
        started = time.perf_counter()
        timings: dict[str, float] = {}
        # The previous click's prefetch and trajectories are stale from now: the prefetch
        # stops after the image under way instead of taking the renderer (and, as pybullet
        # holds the GIL while it renders, the kernel) between this click's own images.
        self._generation += 1
        if test_set is not None:
            if test_set not in self.test_set_names:
                raise ExplorerError(f"unknown test set {test_set!r}; have {self.test_set_names}")
            self.test_set = test_set
        position = self.abstraction.position(tuple(int(k) for k in index))
        cell = self.abstraction.cells[position]
        precision = {name: self.cell_samples(name, position) for name in self.test_sets}
        for name, entry in cell.precision.items():  # test sets known only from the JSON
            if name not in precision:
                precision[name] = CellSamples(
                    name,
                    np.zeros(0, int),
                    *(np.zeros((0, 2)),) * 3,
                    np.zeros(0),
                    np.zeros(0, bool),
                    0,
                    entry,
                )
        train_count = (
            int(self._train_members[position].size)
            if self._train_members is not None
            else cell.n_train
        )
        timings["numbers"] = _ms(started)
        if self._numbers_listeners:
            early = self._view(cell, position, precision, train_count, [], {}, {})
            for listener in list(self._numbers_listeners):
                listener(early)
            timings["numbers_shown"] = _ms(started)

        t0 = time.perf_counter()
        images = self._images(precision.get(self.test_set)) if self.images else []
        timings["images"] = _ms(t0)

        t0 = time.perf_counter()
        trajectories = self.trajectories(position) if self.trajectory_mode == "sync" else {}
        timings["trajectories"] = _ms(t0)

        view = self._view(cell, position, precision, train_count, images, trajectories,
                          timings)
        timings["on_cell"] = _ms(started)
        self.current = view
        self._generation += 1
        for listener in list(self._listeners):
            t0 = time.perf_counter()
            listener(view)
            timings[f"listener:{getattr(listener, '__qualname__', 'view')}"] = _ms(t0)
        timings["total"] = _ms(started)
        if self.trajectory_mode == "background":
            self._trajectory_worker.start(view, self._generation)
        if self.prefetch > 0 and self.images is not None:
            _OPEN_EXPLORERS.add(self)  # closed at exit if nobody closed it (a kernel)
            self._prefetcher.request(position, self._generation, self._thread)
        return view

    def _view(
        self,
        cell: Any,
        position: int,
        precision: dict[str, CellSamples],
        train_count: int | None,
        images: list[CellImage],
        trajectories: dict[str, Any],
        timings: dict[str, float],
    ) -> CellView:
        return CellView(
            system=self.system.name,
            index=cell.index,
            position=position,
            cell=cell,
            invariant=self.abstraction.invariant,
            norm=self.abstraction.norm,
            precision=precision,
            train_count=train_count,
            images=images,
            trajectories=trajectories,
            timings_ms=timings,
            trajectories_ready=self.trajectory_mode != "background",
            form_text=form_text(self.abstraction.data),
            formula=certificate_formula(self.abstraction.data),
            in_zero_band=bool(self.zero_band[position]),
            test_set=self.test_set,
            evidence=self.cell_evidence(cell.index),
        )

    def cell_evidence(self, index: tuple[int, ...]) -> CellEvidence | None:
        """The cell's envelope rows and witnesses (None without ``envelope`` or
        ``corners``); each witness's image read once."""
        if self.evidence is None:
            return None
        witnesses = self.evidence.witnesses(index)
        images = []
        for witness in witnesses:
            key = (witness.cell, witness.environment)
            if key not in self._witness_images:
                self._witness_images[key] = witness_image(witness, self.system)
            images.append(self._witness_images[key])
        return CellEvidence(self.evidence.envelope_rows(index), self.evidence.worst(index),
                            self.evidence.guarantee, witnesses, images)

    def select_image(self, k: int) -> CellView:
        """Make image ``k`` of the current cell the selected one (the 3D frustum's)."""
        if self.current is None:
            raise ExplorerError("no cell selected yet: call on_cell(i, j) first")
        if not 0 <= k < max(1, len(self.current.images)):
            raise ExplorerError(f"image {k} out of range 0..{len(self.current.images) - 1}")
        with self._lock:
            self.current.selected_image = k
            for listener in list(self._listeners):
                listener(self.current)
            return self.current

    def add_cnn_trajectories(
        self, progress: Callable[[int, int], None] | None = None
    ) -> CellView:
        """Run the perception in the loop from the current cell and show it.

        ``progress(done, total)`` is told after each control step (one perception call of
        every trajectory together)."""
        if self.perceive is None:
            raise ExplorerError("no perception in the loop: pass perceive= to CellExplorer")
        if self.current is None:
            raise ExplorerError("no cell selected yet: call on_cell(i, j) first")
        view = self.current
        perceive = self.perceive
        if progress is not None:
            done = [0]

            def perceive_counted(states: np.ndarray) -> np.ndarray:
                z = self.perceive(states)
                done[0] += 1
                progress(done[0], self.steps)
                return z

            perceive = perceive_counted
        # outside the lock: clicks stay answered while the loop renders and perceives
        result = self.trajectories(view.position, ["cnn"], perceive=perceive)
        with self._lock:
            view.trajectories.update(result)
            tell_trajectories(self._trajectory_listeners, view)
            return view

    def on_point(self, y: float, theta: float) -> CellView | None:
        """The cell holding state (y, theta), as a click on the heatmap there would."""
        position = int(self.abstraction.locate(np.array([y]), np.array([theta]))[0])
        if position < 0:
            return None
        return self.on_cell(*self.abstraction.cells[position].index)

    # ------------------------------------------------------------------ prefetch
    def likely_next(self, position: int) -> list[int]:
        """Positions of the cells a user likely visits after ``position``, most likely
        first: the viewer's "Next cell" and "Previous cell", then the heatmap neighbours."""
        cells = self.abstraction.cells
        out = [(position + 1) % len(cells), (position - 1) % len(cells)]
        index = cells[position].index
        for axis, step in ((0, 1), (0, -1), (1, 1), (1, -1)):
            near = list(index)
            near[axis] += step
            try:
                out.append(self.abstraction.position(near))
            except ExplorerError:  # off the grid, or a refined neighbour
                pass
        return list(dict.fromkeys(p for p in out if p != position))

    def close(self, timeout: float = 60.0) -> None:
        """Stop the background threads (the image under way is finished first). A process
        must not exit while a thread is inside the renderer: the C++ runtime aborts it
        ("terminate called without an active exception")."""
        self._generation += 1  # the prefetch stops after the image under way
        self._prefetcher.close(timeout)
        thread = self._trajectory_worker.thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        if isinstance(self.images, ProcessImages):
            self.images.close(timeout)  # after the image under way

    def _prefetch(self, position: int, generation: int, after: threading.Thread | None) -> None:
        """Render the images of ``likely_next(position)`` until a new click comes."""
        if after is not None:
            after.join()  # the trajectories first: the user sees them
        try:
            for near in self.likely_next(position)[: self.prefetch]:
                if generation != self._generation:
                    return
                name = self.test_set
                if name not in self.test_sets:
                    return
                samples = self.cell_samples(name, near)
                for row in self._image_rows(samples):
                    if generation != self._generation:
                        return
                    self._image_cache.get(name, int(samples.rows[row]))
        except Exception as error:  # noqa: BLE001 - a thread must not die silently
            print(f"explorer: prefetching images near cell {position} failed: {error}")

    def wait_prefetch(self, timeout: float | None = 60.0) -> None:
        """Wait for the images being rendered for the likely next cells."""
        self._prefetcher.wait(timeout)

    # ------------------------------------------------------------------ parts
    def _image_rows(self, samples: CellSamples | None) -> list[int]:
        """Indices into ``samples`` of the images shown, worst first (the panel explains
        failures), spread over the distances."""
        if samples is None or samples.n == 0 or self.n_images <= 0:
            return []
        order = np.argsort(np.where(np.isfinite(samples.distance), samples.distance, np.inf))
        picks = np.unique(
            np.round(np.linspace(0, order.size - 1, min(self.n_images, order.size))).astype(int)
        )
        return [int(order[p]) for p in picks[::-1]]

    def _images(self, samples: CellSamples | None) -> list[CellImage]:
        out = []
        for k in self._image_rows(samples):
            row = int(samples.rows[k])
            record = self.test_sets[samples.name].record(row)
            cached = self._image_cache.get(samples.name, row)
            out.append(
                CellImage(
                    samples.name,
                    row,
                    record,
                    cached[0],
                    bool(samples.inside[k]),
                    float(samples.distance[k]),
                    cached[1],
                )
            )
        return out

    def _render(self, record: dict[str, Any]) -> tuple[np.ndarray, Any]:
        """(annotated image, posed camera); the schematic drawing when the source fails
        (e.g. an imported sample whose environment label the scene does not know)."""
        try:
            return (
                annotated_image(self.images, self.system.scene, record, self.system),
                self.images.camera(record),
            )
        except Exception as error:  # noqa: BLE001 - one bad record must not break a click
            if self._fallback_images is None:
                from explorer.ui.images import SchematicImages

                spec = getattr(self.images, "spec", None)
                size = (int(spec.width), int(spec.height)) if spec is not None else None
                self._fallback_images = SchematicImages(self.system.scene, size)
            self.image_errors.append(f"{record.get('env')}: {error}")
            source = self._fallback_images
            return (annotated_image(source, self.system.scene, record, self.system),
                    source.camera(record))

    def warm_images(self) -> None:
        """Render one image per environment of every test set: each world of the scene is
        built on its first render (about a second), which a notebook's first click would
        otherwise pay."""
        if self.images is None:
            return
        for table in self.test_sets.values():
            if "env" not in table or len(table["env"]) == 0:
                continue
            envs = table["env"]
            for env in sorted(set(envs.tolist())):
                self.images.render(table.record(int(np.flatnonzero(envs == env)[0])))

    def clear_image_cache(self) -> None:
        self._image_cache.clear()

    def trajectories(
        self, position: int, modes: Sequence[str] | None = None,
        perceive: Callable[[np.ndarray], np.ndarray] | None = None,
        cancelled: Callable[[], bool] | None = None,
    ) -> dict[str, traj.Trajectories]:
        """Closed-loop runs from states of the cell (perfect, cnn, worst_case); ``{}`` when
        ``cancelled()`` turns True on the way (``trajectories.closed_loop``)."""
        if modes is None:
            modes = [
                m
                for m in traj.MODES
                if m != "cnn" or (self.perceive is not None and self.cnn_on_click)
            ]
        x_start = float(self.system.initial_set.get("x", (0.0, 0.0))[0])
        x0 = traj.initial_states(
            self.abstraction, position, self.n_trajectories, x=x_start, seed=self.seed
        )
        return traj.closed_loop(
            self.system, self.abstraction, x0, self.steps, tuple(modes),
            perceive or self.perceive, cancelled=cancelled,
        )


def _ms(since: float) -> float:
    return 1000.0 * (time.perf_counter() - since)
