"""Scene images rendered in a separate process, off the kernel's GIL.

PyBullet holds the GIL for the whole of a render (tens of milliseconds), so in a Jupyter
kernel the prefetch thread's renders stalled the main thread's widget updates and the
messages the kernel was sending. ``ProcessImages`` hands ``SceneImages``' renders to a
``multiprocessing`` "spawn" worker that owns its own PyBullet scene: the kernel's threads
wait on a pipe (the GIL free) and the second core renders. The worker runs the same
``render_sample`` on the same records, so the images are the same; ``camera()`` and
``spec`` are the local source's.

The worker starts on the first render and stops on ``close()`` after the render under way
(it never dies inside the renderer). Should it die, renders go on in this process.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np

from explorer.ui.images import SceneImages


class ProcessImages:
    """An image source: ``source``'s renders done by a worker process.

    Args:
        source: the scene images to render (its system and image size go to the worker).
    """

    name = "scene"

    def __init__(self, source: SceneImages) -> None:
        self.source = source
        self.spec = source.spec
        self._lock = threading.Lock()  # one request on the pipe at a time
        self._conn: Any = None
        self._process: Any = None
        self._local = False  # the worker failed: render here

    @property
    def process(self) -> Any:
        """The worker (a ``multiprocessing.Process``; None before the first render)."""
        return self._process

    def camera(self, record: Mapping[str, Any]) -> Any:
        return self.source.camera(record)

    def render(self, record: Mapping[str, Any]) -> np.ndarray:
        with self._lock:
            if not self._local:
                try:
                    if self._process is None:
                        self._start()
                    self._conn.send(("render", dict(record)))
                    status, value = self._conn.recv()
                except (EOFError, OSError):  # the worker is gone: go on without it
                    self._local = True
                else:
                    if status == "ok":
                        return value
                    # The worker could not render (e.g. a system registered only in this
                    # kernel, unknown to a spawned process): render here from now on, where
                    # a real error surfaces with its own type and message.
                    self._local = True
        return self.source.render(record)

    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")  # (fork would copy the kernel's threads)
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=serve, args=(child, self.source.system, self.source.image_size),
            daemon=True, name="explorer-render",
        )
        self._process.start()
        child.close()

    def close(self, timeout: float = 30.0) -> None:
        """Stop the worker after the render under way; later renders happen here."""
        with self._lock:
            self._local = True
            if self._process is None:
                return
            try:
                self._conn.send(("stop", None))
            except OSError:
                pass
            self._process.join(timeout)
            if self._process.is_alive():  # pragma: no cover - a render that never ends
                self._process.terminate()
                self._process.join(5.0)
            self._conn.close()


def serve(conn: Any, system: str, image_size: tuple[int, int] | None) -> None:
    """The worker: render each record it is sent until "stop" or the pipe closes."""
    from explorer import tools

    tools.import_pybullet()  # (without its banner)
    source = SceneImages(system, image_size)
    while True:
        try:
            kind, record = conn.recv()
        except (EOFError, OSError):  # the kernel is gone
            return
        if kind == "stop":
            return
        try:
            conn.send(("ok", source.render(record)))
        except Exception as error:  # noqa: BLE001 - told to the kernel, which shows it
            conn.send(("error", f"{type(error).__name__}: {error}"))
