"""A clicked cell's closed-loop runs in a thread, after the click has answered.

``CellExplorer`` (``explorer.ui.panel``) in ``trajectory_mode="background"`` tells its views
of a click first; the trajectories follow from here. A newer click makes them stale: the
runs stop on the way and their results are dropped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from explorer.ui.panel_model import CellView, Listener

Runs = Callable[[int, Callable[[], bool]], dict[str, Any]]  # (position, cancelled) -> runs


def tell_trajectories(listeners: list[Listener], view: CellView) -> None:
    """Tell every listener that ``view``'s trajectories changed; a failing one is reported
    and the others are told still."""
    for listener in list(listeners):
        try:
            listener(view)
        except Exception as error:  # noqa: BLE001
            print(f"explorer: a trajectory view failed: {error}")


class TrajectoryWorker:
    """Runs ``runs(position, cancelled)`` for a view in a thread and adds the result to it.

    Args:
        runs: the closed-loop runs of a cell; ``cancelled()`` turns True when they are stale.
        generation: the current click's number; a run started for another is stale.
        lock: held while a result goes into its view (the explorer's click lock).
        listeners: told of each view whose trajectories arrived.
    """

    def __init__(self, runs: Runs, generation: Callable[[], int], lock: threading.RLock,
                 listeners: list[Listener]) -> None:
        self._runs = runs
        self._generation = generation
        self._lock = lock
        self._listeners = listeners
        self.thread: threading.Thread | None = None

    def start(self, view: CellView, generation: int) -> None:
        """Compute ``view``'s trajectories for click ``generation`` in a new thread."""
        self.thread = threading.Thread(target=self._run, args=(view, generation),
                                       daemon=True, name="explorer-trajectories")
        self.thread.start()

    def wait(self, timeout: float | None = 60.0) -> None:
        """Wait for the thread of the latest ``start``."""
        if self.thread is not None:
            self.thread.join(timeout)

    def _run(self, view: CellView, generation: int) -> None:
        started = time.perf_counter()
        try:
            # stopped when another click comes: its results would be dropped below
            result = self._runs(view.position, lambda: generation != self._generation())
        except Exception as error:  # noqa: BLE001 - a thread must not die silently
            view.timings_ms["trajectories_error"] = 0.0
            print(f"explorer: trajectories of cell {view.index} failed: {error}")
            return
        with self._lock:
            if generation != self._generation():  # another click came: drop stale results
                return
            view.trajectories.update(result)
            view.trajectories_ready = True
            view.timings_ms["trajectories"] = 1000.0 * (time.perf_counter() - started)
            tell_trajectories(self._listeners, view)
