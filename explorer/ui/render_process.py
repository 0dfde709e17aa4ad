"""Scene images rendered in a separate process, off the kernel's GIL.

PyBullet holds the GIL for the whole of a render (tens of milliseconds), so in a Jupyter
kernel the prefetch thread's renders stalled the main thread's widget updates and the
messages the kernel was sending. ``ProcessImages`` hands ``SceneImages``' renders to a
worker process that owns its own PyBullet scene: the kernel's threads wait on a pipe (the
GIL free) and the second core renders. The worker runs the same ``render_sample`` on the
same records, so the images are the same; ``camera()`` and ``spec`` are the local source's.

The worker is ``python -m explorer.ui.render_process`` (not a ``multiprocessing`` child:
"spawn" runs the user's main script again in the child, and "fork" copies the kernel's
threads). It reads one JSON request per line on stdin and answers with a JSON header line
and the image's raw bytes on its own copy of stdout; anything a C library prints goes to
stderr. No pickles cross the pipe.

The worker starts on the first render and stops on ``close()`` after the render under way
(it never dies inside the renderer). Should it die, or fail to render a record, renders go
on in this process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from explorer.ui.images import SceneImages


def _plain(value: Any) -> Any:
    """A record's numpy scalars as JSON numbers (json.dumps's ``default``)."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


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
        self._process: subprocess.Popen | None = None
        self._local = False  # the worker failed: render here

    @property
    def process(self) -> subprocess.Popen | None:
        """The worker (a ``subprocess.Popen``; None before the first render)."""
        return self._process

    def camera(self, record: Mapping[str, Any]) -> Any:
        return self.source.camera(record)

    def render(self, record: Mapping[str, Any]) -> np.ndarray:
        with self._lock:
            if not self._local:
                try:
                    if self._process is None:
                        self._start()
                    image = self._ask(record)
                except (EOFError, OSError, ValueError):  # the worker is gone: go on without it
                    image = None
                if image is not None:
                    return image
                # The worker could not render (e.g. a system registered only in this
                # kernel, unknown to another process): render here from now on, where a
                # real error surfaces with its own type and message.
                self._local = True
        return self.source.render(record)

    def _ask(self, record: Mapping[str, Any]) -> np.ndarray | None:
        process = self._process
        request = json.dumps({"record": dict(record)}, default=_plain)
        process.stdin.write(request.encode() + b"\n")
        process.stdin.flush()
        line = process.stdout.readline()
        if not line:
            raise EOFError("the render worker closed its pipe")
        header = json.loads(line)
        if header.get("status") != "ok":
            return None
        shape = tuple(int(n) for n in header["shape"])
        data = _read_exactly(process.stdout, int(np.prod(shape)))
        return np.frombuffer(data, np.uint8).reshape(shape).copy()

    def _start(self) -> None:
        size = self.source.image_size
        # The worker imports this checkout's explorer, whatever the kernel's sys.path holds.
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [package_root, *filter(None, [env.get("PYTHONPATH")])])
        command = [sys.executable, "-m", "explorer.ui.render_process", str(self.source.system)]
        if size:
            command += [str(int(size[0])), str(int(size[1]))]
        self._process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, bufsize=0
        )

    def close(self, timeout: float = 30.0) -> None:
        """Stop the worker after the render under way; later renders happen here."""
        with self._lock:
            self._local = True
            process = self._process
            if process is None:
                return
            if process.poll() is None:
                try:
                    process.stdin.write(b'{"stop": true}\n')
                    process.stdin.flush()
                except OSError:
                    pass
            try:
                process.stdin.close()
            except OSError:  # its reader is gone: the flush on close fails
                pass
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:  # pragma: no cover - a render that never ends
                process.terminate()
                process.wait(5.0)
            process.stdout.close()  # also when the worker had died before


def _read_exactly(stream: BinaryIO, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            raise EOFError("the render worker closed its pipe mid-image")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def serve(system: str, image_size: tuple[int, int] | None) -> int:
    """The worker: render each record read from stdin until "stop" or end of input."""
    # The answers go to a private copy of stdout; fd 1 becomes stderr, so a banner or a
    # warning printed by a C library can never corrupt an image.
    answers = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    from explorer import tools

    tools.import_pybullet()  # (without its banner)
    source = SceneImages(system, image_size)
    for line in sys.stdin.buffer:
        request = json.loads(line)
        if request.get("stop"):
            return 0
        try:
            image = np.ascontiguousarray(source.render(request["record"]), dtype=np.uint8)
        except Exception as error:  # noqa: BLE001 - the kernel renders it again and shows it
            answers.write(json.dumps({"status": "error", "message": str(error)}).encode()
                          + b"\n")
            continue
        answers.write(json.dumps({"status": "ok", "shape": image.shape}).encode() + b"\n")
        answers.write(image.tobytes())
    return 0


if __name__ == "__main__":
    _size = (int(sys.argv[2]), int(sys.argv[3])) if len(sys.argv) > 3 else None
    sys.exit(serve(sys.argv[1], _size))
