"""Camera images rendered once and ahead of a click: the image cache, and the thread that
renders the images of the cells a user likely visits next.

``CellExplorer`` (``explorer.ui.panel``) decides which images to render; this module holds
them and runs that work in one long-lived thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

Rendered = tuple[np.ndarray, Any]  # (annotated image, posed camera)


class ImageCache:
    """The rendered (image, camera) of each (test set, row), each rendered once.

    One render at a time: a click waits for at most the image being prefetched, and never
    renders one twice. ``render(test set, row)`` is called at most once per key until the
    cache is cleared.
    """

    LIMIT = 512
    """Entries kept; past it the cache starts over (a few hundred thumbnails)."""

    def __init__(self, render: Callable[[str, int], Rendered]) -> None:
        self._render = render
        self._images: dict[tuple[str, int], Rendered] = {}
        self._lock = threading.Lock()

    def get(self, name: str, row: int) -> Rendered:
        """The (image, camera) of test set ``name``'s row, rendered once."""
        key = (name, row)
        cached = self._images.get(key)
        if cached is None:
            with self._lock:
                cached = self._images.get(key)  # the prefetch may have just made it
                if cached is None:
                    cached = self._render(name, row)
                    if len(self._images) > self.LIMIT:
                        self._images.clear()
                    self._images[key] = cached
        return cached

    def clear(self) -> None:
        self._images.clear()


class Prefetcher:
    """One long-lived thread (the scene builds its worlds once per thread) that runs
    ``work(*request)`` for the latest request: a new request replaces the one not yet
    started; the work under way checks for itself whether it is stale.

    ``wait`` returns once the thread has no request; ``close`` ends the thread after the
    work under way.
    """

    def __init__(self, work: Callable[..., None], name: str = "explorer-prefetch") -> None:
        self._work = work
        self._name = name
        self._request: tuple[Any, ...] | None = None
        self._wake = threading.Condition()
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False
        self.thread: threading.Thread | None = None

    def request(self, *args: Any) -> None:
        """Run ``work(*args)`` next (the thread starts on the first request)."""
        with self._wake:
            self._request = args
            self._idle.clear()
            if self.thread is None:
                self.thread = threading.Thread(target=self._loop, daemon=True, name=self._name)
                self.thread.start()
            self._wake.notify()

    def _loop(self) -> None:
        while True:
            with self._wake:
                while self._request is None:
                    self._idle.set()
                    if self._closed:
                        return
                    self._wake.wait()
                request, self._request = self._request, None
            self._work(*request)

    def wait(self, timeout: float | None = 60.0) -> None:
        """Wait until the thread has no request left."""
        self._idle.wait(timeout)

    def close(self, timeout: float = 60.0) -> None:
        """Drop the request not yet started and end the thread after the work under way."""
        with self._wake:
            self._closed = True
            self._request = None
            self._wake.notify_all()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout)
