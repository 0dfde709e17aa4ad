"""Click-to-panel latency of the explorer (a benchmark, not a test).

Goals: a first visit to a cell <= 600 ms, a revisit <= 300 ms (medians), the
viewer's "Next cell" <= 500 ms.

    .venv/bin/python benchmarks/bench_click.py                      # gem 8x10, scene images
    .venv/bin/python benchmarks/bench_click.py --prefetch 0         # without prefetching
    .venv/bin/python benchmarks/bench_click.py --browser            # in JupyterLab, Chromium
    .venv/bin/python benchmarks/bench_click.py --system agbot --partition 10x10
    .venv/bin/python benchmarks/bench_click.py --images schematic --size full
    .venv/bin/python benchmarks/bench_click.py --abstraction A.json --test NAME=DIR
    .venv/bin/python benchmarks/bench_click.py --browser --abstraction A.json --test NAME=DIR

One click = the heatmap page's message for a mouse press on a cell (``HeatmapView.press``)
-> ``CellExplorer.on_cell`` -> every view updated: the heatmap's selected cell (the page
outlines it itself), the panel's numbers, its images (re-rendered from the sample records
on a first visit), the percept scatter (drawn on a first visit, kept as PNG for revisits),
and the live viser viewer (poses, frustum, trajectories). The closed-loop trajectories of
the 3D view run after the panel (``trajectory_mode="background"``, as in the notebooks and
``explorer view``); the time until they are drawn is reported too (``--trajectories sync``
puts them inside the click).

Clicks come in three orders: first visits of random cells, revisits of the same cells, and
first visits along a walk through neighbouring cells (what a user exploring a region does).
Between clicks the user reads the panel for ``--think-ms`` (1 s): the trajectories and the
prefetch (``--prefetch N``: the images of the N likely next cells rendered in a thread,
as ``explorer view`` and the notebooks do) run then. "Next cell" is timed with the viewer
alone (what ``explorer view`` serves), from cells never visited before.

The worlds (one per environment value) are built before timing: the first click in a
kernel that meets a new environment pays that once (about 1 s each) and is reported apart.
The numbers table is shown before a first visit's images are rendered; the time until
then is ``numbers_median_ms``. Prints the median, 90th percentile and maximum over the
clicks (wall time, mouse-down to panel complete), the same for
the clicking thread's CPU time (what the click costs on an idle core: the 2-core machine
is shared and wall times depend on the load), the breakdown of the median click and the
load average.

``--browser`` times the same clicks in real headless Chromium: a notebook built in a
temporary folder (the synthetic study, the same images and prefetch) runs in JupyterLab;
each click is a Playwright mouse press on the heatmap cell's pixel, timed in the page from
the ``mousedown`` event to the numbers table showing the cell, to the heatmap's canvas
showing the cell's outline (the page draws it), and to the panel complete (the outline
drawn, the kernel's last update of the click arrived, every image of the panel decoded). Per click it also reads
the kernel's CPU time (every thread), the page's main-thread time (CDP
``Performance.getMetrics``: tasks, of them script, layout, style) and the websocket frames
the page received (count, bytes, bytes by kind: ``traffic`` in the JSON). "Next cell" is
timed the same way in the viewer's page; its first press after the page loaded is shown
apart (in software WebGL it waits for the page's first frames). For each press it also
gives the time to the server, the server's time until it sent the status line, the time
from there until the page showed it, and what the server sent (``ServerTraffic``).

``--browser --abstraction A.json --test NAME=DIR`` times the viewer's "Next cell" alone on
that real study, built as ``explorer view`` builds it (its camera images from the scene,
its prefetch); the notebook's clicks time the synthetic study.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from explorer.ui.app import PREFETCH_CELLS


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"median": None, "p90": None, "max": None, "n": 0}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
            "max": float(np.max(values)), "n": len(values)}


def _table(rows: dict[str, list[float]], title: str) -> str:
    """One table: a row per measure, median / p90 / max in ms and the number of clicks."""
    lines = [title, f"{'measure':<44} {'median':>8} {'p90':>8} {'max':>8} {'n':>4}"]
    for name, values in rows.items():
        st = _stats(values)
        if not st["n"]:
            lines.append(f"{name:<44} {'-':>8} {'-':>8} {'-':>8} {0:>4}")
            continue
        lines.append(f"{name:<44} {st['median']:>8.0f} {st['p90']:>8.0f} {st['max']:>8.0f} "
                     f"{st['n']:>4}")
    return "\n".join(lines)


def walk(shape: tuple[int, int], n: int) -> list[tuple[int, int]]:
    """``n`` cells, each a neighbour of the one before (rows back and forth)."""
    cells = []
    for i in range(shape[0]):
        cols = range(shape[1]) if i % 2 == 0 else range(shape[1] - 1, -1, -1)
        cells += [(i, j) for j in cols]
    return cells[:n]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", default="gem")
    parser.add_argument("--partition", default=None, help="default gem 8x10, agbot 10x10")
    parser.add_argument("--images", choices=("scene", "schematic", "none"), default="scene")
    parser.add_argument(
        "--size",
        choices=("thumbnail", "full"),
        default="thumbnail",
        help="render size of the panel's images (thumbnail: 256 px wide)",
    )
    parser.add_argument("--n-images", type=int, default=4)
    parser.add_argument("--clicks", type=int, default=25)
    parser.add_argument("--prefetch", type=int, default=PREFETCH_CELLS,
                        help=f"likely next cells whose images are rendered ahead "
                        f"(default {PREFETCH_CELLS}, as explorer view; 0: none)")
    parser.add_argument("--render-process", choices=("on", "off"), default="on",
                        help="scene images rendered in a worker process (CellExplorer's "
                        "render_process; off: in the kernel, as before)")
    parser.add_argument("--think-ms", type=float, default=1000.0,
                        help="pause after each click (the user reads the panel)")
    parser.add_argument("--no-viewer", action="store_true")
    parser.add_argument(
        "--trajectories",
        choices=("background", "sync", "off"),
        default="background",
        help="closed-loop runs after the panel (background, as the notebooks "
        "and `explorer view` do), inside the click (sync), or none",
    )
    parser.add_argument("--abstraction", default=None, help="a real abstraction.json")
    parser.add_argument("--test", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--browser", action="store_true",
                        help="time the clicks in JupyterLab in headless Chromium")
    parser.add_argument("--presses", type=int, default=6,
                        help="viewer Next-cell presses timed in the browser")
    parser.add_argument("--json", default=None, help="write the numbers here")
    parser.add_argument("--seed", type=int, default=0)
    return parser


def _test_sets(args: argparse.Namespace) -> list[tuple[str, str]]:
    """``--test NAME=DIR`` as (name, folder) pairs."""
    pairs = []
    for text in args.test:
        name, sep, folder = text.partition("=")
        if not sep or not name or not folder:
            raise SystemExit(f"--test {text!r}: expected NAME=DIR")
        pairs.append((name, folder))
    return pairs


def _images(args: argparse.Namespace):
    from explorer.ui.images import default_images

    if args.images == "none":
        return False
    return default_images(
        args.system,
        prefer=args.images,
        image_size="thumbnail" if args.size == "thumbnail" else None,
    )


def main() -> int:
    args = _parser().parse_args()
    args.partition = args.partition or {"gem": "8x10", "agbot": "10x10"}[args.system]
    result = browser_clicks(args) if args.browser else in_process_clicks(args)
    result.update({"loadavg": os.getloadavg(), "prefetch": args.prefetch,
                   "render_process": args.render_process, "think_ms": args.think_ms,
                   "goal_ms": {"first_visit": 600, "revisit": 300, "viewer_next_cell": 500}})
    print(json.dumps(result, indent=1))
    print(result.pop("table"))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result, handle, indent=1)
    return 0


def in_process_clicks(args: argparse.Namespace) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study
    from explorer.ui.viewer3d import Viewer3D
    from explorer.ui.widgets import ExplorerApp

    images = _images(args)
    if args.abstraction:
        from explorer.ui.app import build_explorer

        explorer = build_explorer(args.abstraction, _test_sets(args), "none")
        explorer.images, explorer.n_images = (images or None), args.n_images
        explorer.trajectory_mode = args.trajectories
        explorer.prefetch = args.prefetch
        source = args.abstraction
    else:
        doc, train, tests = synthetic_study(
            args.system, args.partition, per_cell_train=60, per_cell_test=40
        )
        explorer = CellExplorer(
            doc,
            tests,
            train=train,
            images=images,
            n_images=args.n_images,
            trajectory_mode=args.trajectories,
            prefetch=args.prefetch,
            render_process=args.render_process == "on",
        )
        source = f"synthetic {args.system} {args.partition}"
    viewer = (
        None if args.no_viewer else Viewer3D(explorer.system, explorer=explorer, port=_free_port())
    )
    app = ExplorerApp(explorer, viewer=viewer or False)
    try:
        # Build every world once (what a kernel's first click would pay); the app's
        # start click built the prefetch thread's.
        t0 = time.perf_counter()
        explorer.warm_images()
        explorer.wait_prefetch()
        warm_ms = 1000 * (time.perf_counter() - t0)
        rng = np.random.default_rng(args.seed)
        cells = [c.index for c in explorer.abstraction.cells]
        picks = rng.choice(len(cells), size=min(args.clicks, len(cells)), replace=False)

        def cold() -> None:  # every cache of the panel emptied: the next clicks are first visits
            explorer.wait_prefetch()
            explorer.clear_image_cache()
            app._scatter_pngs.clear()
            app._jpegs.clear()

        def click(i: int, j: int) -> dict:
            start, start_cpu = time.perf_counter(), time.thread_time()
            view = app.click(i, j)
            out = {"ms": 1000 * (time.perf_counter() - start),
                   "cpu_ms": 1000 * (time.thread_time() - start_cpu),
                   "numbers_ms": 1000 * (app.numbers_shown_at - start)}
            explorer.wait_trajectories()
            out["ready_ms"] = 1000 * (time.perf_counter() - start)
            if view.index[:2] != (i, j):
                raise RuntimeError(f"clicked {(i, j)}, the panel shows {view.index}")
            out["breakdown"] = dict(view.timings_ms)
            time.sleep(max(0.0, args.think_ms / 1000 - (time.perf_counter() - start)))
            return out

        # First visits (every cache cold for the cell), then the same cells again.
        cold()
        first = [click(*cells[int(k)][:2]) for k in picks]
        again = [click(*cells[int(k)][:2]) for k in picks]
        cold()
        walked = [click(*c) for c in walk(explorer.shape, args.clicks)]
        totals = [c["ms"] for c in first]
        breakdowns = [c["breakdown"] for c in first]
        next_ms, next_cpu = [], []
        if viewer is not None:
            # "Next cell" as explorer view serves it: the viewer alone follows the explorer.
            for listener in (app._numbers_listener, app._listener, app._on_trajectories):
                explorer.unsubscribe(listener)
            cold()
            explorer.on_cell(*cells[len(cells) // 2][:2])  # from cells never visited before
            time.sleep(args.think_ms / 1000)
            for _ in range(min(10, len(cells))):
                start, start_cpu = time.perf_counter(), time.thread_time()
                viewer._step_cell(+1)
                next_ms.append(1000 * (time.perf_counter() - start))
                next_cpu.append(1000 * (time.thread_time() - start_cpu))
                time.sleep(max(0.0, args.think_ms / 1000 - (time.perf_counter() - start)))
        order = np.argsort(totals)
        median = breakdowns[int(order[len(order) // 2])]
        rows = {
            "first visit, random cell: numbers": [c["numbers_ms"] for c in first],
            "first visit, random cell: panel complete": totals,
            "first visit, random cell: CPU": [c["cpu_ms"] for c in first],
            "first visit, neighbour walk: panel complete": [c["ms"] for c in walked],
            "first visit, neighbour walk: CPU": [c["cpu_ms"] for c in walked],
            "revisit: panel complete": [c["ms"] for c in again],
            "revisit: CPU": [c["cpu_ms"] for c in again],
            "viewer Next cell": next_ms,
            "viewer Next cell: CPU": next_cpu,
        }
        return {
            "mode": "in-process (Agg)",
            "source": source,
            "images": getattr(explorer.images, "name", "none"),
            "image_size": None
            if explorer.images is None
            else [int(explorer.images.spec.width), int(explorer.images.spec.height)],
            "n_images": explorer.n_images,
            "viewer": viewer is not None,
            "clicks": args.clicks,
            "numbers_median_ms": _stats(rows["first visit, random cell: numbers"])["median"],
            "median_ms": float(np.median(totals)),
            "p90_ms": float(np.percentile(totals, 90)),
            "max_ms": float(np.max(totals)),
            "cpu_median_ms": _stats(rows["first visit, random cell: CPU"])["median"],
            "cpu_p90_ms": _stats(rows["first visit, random cell: CPU"])["p90"],
            "walk_median_ms": _stats(rows["first visit, neighbour walk: panel complete"])[
                "median"],
            "walk_p90_ms": _stats(rows["first visit, neighbour walk: panel complete"])["p90"],
            "trajectories": explorer.trajectory_mode,
            "click_to_trajectories_median_ms": float(np.median([c["ready_ms"] for c in first])),
            "median_breakdown_ms": {k: round(v, 1) for k, v in median.items()},
            "revisit_median_ms": float(np.median([c["ms"] for c in again])),
            "revisit_p90_ms": float(np.percentile([c["ms"] for c in again], 90)),
            "revisit_cpu_median_ms": float(np.median([c["cpu_ms"] for c in again])),
            "viewer_next_cell_median_ms": _stats(next_ms)["median"],
            "viewer_next_cell_p90_ms": _stats(next_ms)["p90"],
            "viewer_next_cell_cpu_median_ms": _stats(next_cpu)["median"],
            "world_warmup_ms": round(warm_ms, 1),
            "table": _table(rows, f"in-process (Agg), {source}, prefetch {args.prefetch}, "
                                  f"load {os.getloadavg()[0]:.1f}"),
        }
    finally:
        app.close()


# ----------------------------------------------------------------------------- the browser
# The notebook the browser runs: the synthetic study, the panel, and a marker widget that
# the kernel sets after each click's last update (ExplorerApp.update runs before it).
NOTEBOOK_SETUP = """\
import itertools
import ipywidgets as widgets
from explorer.ui import CellExplorer, ExplorerApp
from explorer.ui.images import default_images
from explorer.ui.synthetic import synthetic_study
doc, train, tests = synthetic_study({system!r}, {partition!r}, per_cell_train=60,
                                    per_cell_test=40)
images = {images}
explorer = CellExplorer(doc, tests, train=train, images=images, n_images={n_images},
                        trajectory_mode={trajectories!r}, prefetch={prefetch},
                        render_process={render_process})
explorer.warm_images()  # every world built before timing
app = ExplorerApp(explorer, start={start!r})
explorer.wait_prefetch()
import os, pathlib
pathlib.Path('kernel.pid').write_text(str(os.getpid()))  # the benchmark reads its CPU time
done = widgets.HTML()
done.add_class('bench-done')
count = itertools.count()
explorer.subscribe(lambda view: setattr(
    done, 'value', '_'.join(map(str, view.index)) + '#' + str(next(count))))
widgets.VBox([app.widget, done])
"""

# In the page: from the next mousedown, when the numbers table shows the cell, and when the
# click's last update (the marker) arrived with every image of the panel decoded.
WATCH_CLICK = """([target, edges, outline]) => {
  const b = window.__bench = {t0: null, numbers: null, outline: null, done: null};
  const marker = () => document.querySelector('.bench-done').textContent.trim();
  const before = marker();
  // The heatmap's outline is drawn when the given points of the cell's edges (canvas
  // fractions; none on the previous cell's outline) have its colour.
  const canvas = document.querySelector('.explorer-app .explorer-heatmap canvas');
  const context = canvas.getContext('2d');
  const outlined = () => edges.every(([fx, fy]) => {
    const px = context.getImageData(Math.round(fx * canvas.width),
                                    Math.round(fy * canvas.height), 1, 1).data;
    return Math.abs(px[0] - outline[0]) + Math.abs(px[1] - outline[1])
      + Math.abs(px[2] - outline[2]) < 60;
  });
  document.addEventListener('mousedown', () => { b.t0 = performance.now(); },
                            {capture: true, once: true});
  const check = () => {
    if (b.t0 === null || b.done !== null) return;
    const table = document.querySelector('.explorer-app .explorer-numbers');
    if (b.numbers === null && table && table.querySelector(`[data-cell="${target}"]`))
      b.numbers = performance.now() - b.t0;
    if (b.outline === null && outlined()) b.outline = performance.now() - b.t0;
    const mark = marker();
    if (b.numbers === null || mark === before || !mark.startsWith(target + '#')) return;
    if (![...document.querySelectorAll('.explorer-app img')].every(im => im.complete)) return;
    b.rest = b.rest || performance.now();
    // An outline not seen 10 s after the rest: counted as missed, the click without it.
    b.missed = b.outline === null && performance.now() - b.rest > 10000;
    if (b.outline !== null || b.missed) {
      b.done = (b.missed ? b.rest : performance.now()) - b.t0;
      clearInterval(b.timer);
      b.observer.disconnect();
    }
  };
  b.observer = new MutationObserver(check);
  b.observer.observe(document.body, {subtree: true, childList: true, characterData: true,
                                     attributes: true});
  b.timer = setInterval(check, 4);
}"""


# Before any page script: every websocket frame received, with its time, size and what it
# carries (message type, comm method, the first synced state key or custom message), so a
# click's traffic can be told apart: images, figure redraws, tables.
RECORD_FRAMES = r"""(() => {
  const Native = window.WebSocket;
  const frames = window.__frames = [];
  const tag = (text) => {
    const find = (re) => (text.match(re) || [])[1];
    return [find(/"msg_type":\s*"(\w+)"/), find(/"method":\s*"(\w+)"/),
            find(/"state":\s*\{\s*"(\w+)"/) || find(/\\"type\\":\s*\\"(\w+)/)
            || find(/"type":\s*"(\w+)"/)].filter(Boolean).join(':')
      || [...new Set(text.match(/[A-Z]\w+Message/g) || [])].join('+');  // viser's
  };
  const decoder = new TextDecoder();
  function Recorded(...args) {
    const ws = new Native(...args);
    ws.addEventListener('message', (ev) => {
      const d = ev.data;
      const text = typeof d === 'string' ? d.slice(0, 6000)
        : decoder.decode(new Uint8Array(d, 0, Math.min(d.byteLength || 0, 6000)));
      frames.push([performance.now(), typeof d === 'string' ? d.length : d.byteLength,
                   tag(text)]);
    });
    return ws;
  }
  Recorded.prototype = Native.prototype;
  for (const k of ['CONNECTING', 'OPEN', 'CLOSING', 'CLOSED']) Recorded[k] = Native[k];
  window.WebSocket = Recorded;
})();"""

# The frames of the last click (mousedown to done): count, bytes, bytes by tag, the last
# frame's time (what comes after it is the page's own work).
CLICK_FRAMES = """() => {
  const b = window.__bench, out = {n: 0, bytes: 0, last: null, by: {}};
  for (const [t, n, tag] of window.__frames) {
    if (t < b.t0 || t > b.t0 + b.done) continue;
    out.n += 1; out.bytes += n; out.last = t - b.t0;
    const k = tag || '?';
    out.by[k] = (out.by[k] || 0) + n;
  }
  window.__frames.length = 0;
  return out;
}"""


# In the viewer's page: from the next mousedown until its panel names the cell.
WATCH_TEXT = """(target) => {
  const b = window.__bench = {t0: null, done: null};
  document.addEventListener('mousedown', () => { b.t0 = performance.now(); },
                            {capture: true, once: true});
  const check = () => {
    if (b.t0 === null || b.done !== null) return;
    if (document.body.textContent.includes(target)) {
      b.done = performance.now() - b.t0;
      clearInterval(b.timer);
    }
  };
  b.timer = setInterval(check, 4);
}"""


def _edge_points(heat, *index: int) -> list[tuple[float, float]]:
    """Midpoints of a cell's four edges on the heatmap's picture (pixels, top left)."""
    left, top, right, bottom = heat.rect_of(*index)
    x, y = (left + right) / 2, (top + bottom) / 2
    return [(left, y), (right, y), (x, top), (x, bottom)]


def _seen(values) -> list[float]:
    return [v for v in values if v is not None]


def _cpu(process) -> float:
    """CPU milliseconds a process (every thread) has used."""
    times = process.cpu_times()
    return 1000.0 * (times.user + times.system)


# The page's main-thread time (CDP Performance.getMetrics, seconds), by kind.
PAGE_METRICS = {"TaskDuration": "task", "ScriptDuration": "script",
                "LayoutDuration": "layout", "RecalcStyleDuration": "style"}


def _page_cpu(cdp) -> dict[str, float]:
    metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    return {short: 1000.0 * metrics.get(name, 0.0) for name, short in PAGE_METRICS.items()}


def _traffic(clicks: list[dict]) -> dict:
    """Median bytes and frames a click received, the median bytes by kind, and the page's
    work after the last frame."""
    kinds = sorted({k for c in clicks for k in c["frames"]["by"]})
    return {
        "frames": _stats([c["frames"]["n"] for c in clicks])["median"],
        "kB": _stats([c["frames"]["bytes"] / 1000 for c in clicks])["median"],
        "kB_by_kind": {k: round(float(np.median([c["frames"]["by"].get(k, 0) / 1000
                                                  for c in clicks])), 1) for k in kinds},
        "after_last_frame_ms": _stats([c["done"] - c["frames"]["last"] for c in clicks
                                       if c["frames"]["last"] is not None])["median"],
    }


class ServerTraffic:
    """What the viewer's server sends (viser's websocket lives in the page's web worker,
    out of ``RECORD_FRAMES``' sight): bytes on the wire, and the messages by type with the
    binary bytes (images, meshes) each carried, since the last ``take()``."""

    def __init__(self) -> None:
        from viser.infra._messages import Message
        from websockets.asyncio.server import ServerConnection

        self._lock = threading.Lock()
        self.take()
        send, serialize = ServerConnection.send, Message.as_serializable_dict
        traffic = self

        async def counted_send(connection, message, *rest, **named):
            with traffic._lock:
                traffic.wire += len(message)
            return await send(connection, message, *rest, **named)

        def counted(message, binary_buffers=None):
            before = len(binary_buffers) if binary_buffers is not None else 0
            out = serialize(message, binary_buffers)
            extra = sum(b.nbytes for b in (binary_buffers or [])[before:])
            with traffic._lock:
                count, size = traffic.by_type.get(out["type"], (0, 0))
                traffic.by_type[out["type"]] = (count + 1, size + extra)
            return out

        ServerConnection.send, Message.as_serializable_dict = counted_send, counted

    def take(self) -> dict:
        with self._lock:
            out = {"kB": getattr(self, "wire", 0) / 1000,
                   "by_type": {k: [n, round(b / 1000, 1)]
                               for k, (n, b) in getattr(self, "by_type", {}).items()}}
            self.wire, self.by_type = 0, {}
        return out


def _viewer_explorer(args: argparse.Namespace):
    """The explorer the viewer's page follows: ``--abstraction``'s as ``explorer view``
    builds it (its camera images from the system's scene, its prefetch), else the synthetic
    study's."""
    if args.abstraction:
        from explorer.ui.app import build_explorer

        explorer = build_explorer(args.abstraction, _test_sets(args),
                                  "none" if args.images == "none" else args.images)
        explorer.prefetch = args.prefetch
        explorer.trajectory_mode = args.trajectories
        return explorer
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study

    doc, train, tests = synthetic_study(args.system, args.partition, per_cell_train=60,
                                        per_cell_test=40)
    return CellExplorer(doc, tests, train=train, images=_images(args),
                        n_images=args.n_images, trajectory_mode=args.trajectories,
                        prefetch=args.prefetch, render_process=args.render_process == "on")


def browser_next_cell(args: argparse.Namespace, browser,
                      presses: int = 6) -> tuple[list[dict], dict]:
    """Mousedown on the viewer's "Next cell" to its panel showing the next cell, in ms
    (the viewer alone, as ``explorer view`` serves it), with the server's CPU (this
    process) and the page's: ``presses`` presses, and apart the
    first press after the page loaded (in software WebGL it waits for the page's first
    frames, its shaders compiled: seconds)."""
    import psutil

    from explorer.ui.viewer3d import Viewer3D

    traffic = ServerTraffic()
    explorer = _viewer_explorer(args)
    explorer.warm_images()
    cells = explorer.abstraction.cells
    out = []
    with Viewer3D(explorer.system, explorer=explorer, port=_free_port()) as viewer:
        # When the server got each press and when it had answered (epoch ms, as the page's
        # performance.timeOrigin + now): the press's way there, the server's part, the way back.
        served: list[tuple[float, float]] = []
        step, flush = viewer._step_cell, viewer.server.flush

        def timed_step(delta: int) -> None:
            served.append((1000 * time.time(), None))
            step(delta)

        def timed_flush() -> None:  # the status line is flushed first, on its own
            flush()
            if served and served[-1][1] is None:
                served[-1] = (served[-1][0], 1000 * time.time())

        viewer._step_cell, viewer.server.flush = timed_step, timed_flush
        position = len(cells) // 2
        explorer.on_cell(*cells[position].index)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(120_000)
        page.goto(viewer.url)
        page.get_by_text(f"Cell {tuple(cells[position].index)}").first.wait_for()
        time.sleep(args.think_ms / 1000)
        button = page.get_by_role("button", name="Next cell")
        cdp = page.context.new_cdp_session(page)
        cdp.send("Performance.enable")
        server = psutil.Process()
        traffic.take()
        for _ in range(presses + 1):
            position = (position + 1) % len(cells)
            page.evaluate(WATCH_TEXT, f"Cell {tuple(cells[position].index)}")
            page_cpu, server_cpu = _page_cpu(cdp), _cpu(server)
            began = time.perf_counter()
            button.click()
            page.wait_for_function("() => window.__bench.done !== null")
            press = page.evaluate("() => ({...window.__bench, "
                                  "origin: performance.timeOrigin + window.__bench.t0})")
            got, answered = served[-1]
            press["to_server"] = got - press["origin"]
            press["server"] = answered - got
            press["kernel_cpu"] = _cpu(server) - server_cpu
            press["page_cpu"] = {k: v - page_cpu[k] for k, v in _page_cpu(cdp).items()}
            time.sleep(max(0.0, args.think_ms / 1000 - (time.perf_counter() - began)))
            press["sent"] = traffic.take()  # the press's messages, the prefetch's too
            out.append(press)
        page.close()
    return out[1:], out[0]


def _next_cell_rows(next_cell: list[dict], after_load: dict) -> dict[str, list[float]]:
    return {
        "viewer Next cell: numbers": [c["done"] for c in next_cell],
        "viewer Next cell: first press after load": [after_load["done"]],
        "viewer Next cell: press to the server": [c["to_server"] for c in next_cell],
        "viewer Next cell: the server's text sent": [c["server"] for c in next_cell],
        "viewer Next cell: text sent to shown": [
            c["done"] - c["to_server"] - c["server"] for c in next_cell],
        "viewer Next cell: server CPU": [c["kernel_cpu"] for c in next_cell],
        "viewer Next cell: page CPU": [c["page_cpu"]["task"] for c in next_cell],
    }


def browser_viewer_clicks(args: argparse.Namespace) -> dict:
    """``--browser --abstraction``: the viewer's "Next cell" on a real study, in headless
    Chromium (the notebook's clicks time the synthetic study)."""
    from playwright.sync_api import sync_playwright

    from explorer.ui.lab import CHROMIUM, CHROMIUM_ARGS

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            next_cell, after_load = browser_next_cell(args, browser, presses=args.presses)
        finally:
            browser.close()
    rows = _next_cell_rows(next_cell, after_load)
    return {
        "mode": "browser (explorer view's viewer, headless Chromium)",
        "source": args.abstraction,
        "tests": [name for name, _ in _test_sets(args)],
        **{name: _stats(values) for name, values in rows.items()},
        "server_sent_kB": _stats([c["sent"]["kB"] for c in next_cell]),
        "server_messages": [c["sent"]["by_type"] for c in next_cell],
        "page_cpu_ms": {"viewer Next cell": {
            k: _stats([c["page_cpu"][k] for c in next_cell])["median"]
            for k in ("script", "layout", "style")}},
        "table": _table(rows, f"browser (viewer, Chromium), {args.abstraction}, images "
                              f"{args.images}, prefetch {args.prefetch}, "
                              f"load {os.getloadavg()[0]:.1f}"),
    }


def browser_clicks(args: argparse.Namespace) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import psutil
    from playwright.sync_api import sync_playwright

    from explorer.report.heatmap import OUTLINE_RGB
    from explorer.ui.heatmap_widget import HeatmapView
    from explorer.ui.lab import (
        CHROMIUM,
        CHROMIUM_ARGS,
        run_all,
        serve_lab,
        sized_canvas,
        write_notebook,
    )
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study

    if not CHROMIUM.exists():
        raise SystemExit(f"{CHROMIUM} not found (apt-get install chromium)")
    if args.abstraction:
        return browser_viewer_clicks(args)
    # The same study here, to find each cell's pixel on the notebook's heatmap.
    doc, train, tests = synthetic_study(args.system, args.partition, per_cell_train=60,
                                        per_cell_test=40)
    local = CellExplorer(doc, tests, train=train, images=False, trajectory_mode="off")
    heat = HeatmapView(local)  # the notebook's picture: the same size and rectangles
    width, height = heat.size
    cells = [c.index for c in local.abstraction.cells]
    rng = np.random.default_rng(args.seed)
    picks = [cells[int(k)][:2] for k in
             rng.choice(len(cells), size=min(args.clicks, len(cells)), replace=False)]
    walked = walk(local.shape, args.clicks)
    start = walked[-1]  # the shown cell before timing, visited last on the walk
    images = {"none": "False"}.get(
        args.images, f"default_images({args.system!r}, prefer={args.images!r}, image_size="
                     f"{'thumbnail' if args.size == 'thumbnail' else None!r})")
    setup = NOTEBOOK_SETUP.format(system=args.system, partition=args.partition, images=images,
                                  n_images=args.n_images, trajectories=args.trajectories,
                                  prefetch=args.prefetch, start=tuple(start),
                                  render_process=args.render_process == "on")
    with tempfile.TemporaryDirectory(prefix="bench-click-") as tmp:
        tmp_path = Path(tmp)
        work = tmp_path / "lab"
        work.mkdir()
        write_notebook(work / "bench.ipynb", [setup])
        lab = serve_lab(tmp_path, work, "bench.ipynb")
        url = next(lab)["url"]
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
                try:
                    page, app = run_all(browser, url, init_script=RECORD_FRAMES)
                    page.locator(".bench-done").first.wait_for(timeout=300_000,
                                                               state="attached")
                    page.locator(".explorer-numbers",
                                 has_text=f"Cell {tuple(start)}").first.wait_for(
                                     timeout=300_000)
                    box = sized_canvas(app)
                    kernel = psutil.Process(int((work / "kernel.pid").read_text()))
                    cdp = page.context.new_cdp_session(page)
                    cdp.send("Performance.enable")

                    shown = [start]

                    def edges(i: int, j: int) -> list[tuple[float, float]]:
                        """Canvas fractions (from the top left) of the midpoints of the
                        cell's edges that the outline shows, none on the outline of the
                        cell shown before (a shared edge)."""
                        before = _edge_points(heat, *shown[-1])
                        shown.append((i, j))
                        return [(x / width, y / height) for x, y in _edge_points(heat, i, j)
                                if not any(np.allclose((x, y), p) for p in before)]

                    def click(i: int, j: int) -> dict:
                        x, y = heat.pixel_of(i, j)
                        page.evaluate(WATCH_CLICK, [f"{i}_{j}", edges(i, j), OUTLINE_RGB])
                        page.evaluate("() => { window.__frames.length = 0; }")
                        page_cpu, kernel_cpu = _page_cpu(cdp), _cpu(kernel)
                        began = time.perf_counter()
                        page.mouse.click(box["x"] + x / width * box["width"],
                                         box["y"] + y / height * box["height"])
                        page.wait_for_function("() => window.__bench.done !== null",
                                               timeout=120_000)
                        out = page.evaluate("() => window.__bench")
                        out["kernel_cpu"] = _cpu(kernel) - kernel_cpu
                        out["page_cpu"] = {k: v - page_cpu[k] for k, v in _page_cpu(cdp).items()}
                        out["frames"] = page.evaluate(CLICK_FRAMES)
                        print(f"click {(i, j)}: numbers {out['numbers']:.0f}, outline "
                              f"{out['outline'] if out['outline'] is None else round(out['outline'])}"
                              f", complete {out['done']:.0f} ms", flush=True)
                        time.sleep(max(0.0, args.think_ms / 1000
                                       - (time.perf_counter() - began)))
                        return out

                    # The caches of the kernel's panel are cold for every cell but the start.
                    first = [click(*c) for c in picks if c != tuple(start)]
                    again = [click(*c) for c in picks if c != tuple(start)]
                    walk_first = [click(*c) for c in walked[:-1] if c not in picks]
                    page.close()
                    next_cell, after_load = browser_next_cell(args, browser)
                finally:
                    browser.close()
        finally:
            lab.close()
    heat.close()
    rows = {
        "first visit, random cell: numbers": [c["numbers"] for c in first],
        "first visit, random cell: outline": _seen(c["outline"] for c in first),
        "first visit, random cell: panel complete": [c["done"] for c in first],
        "first visit, random cell: kernel CPU": [c["kernel_cpu"] for c in first],
        "first visit, random cell: page CPU": [c["page_cpu"]["task"] for c in first],
        "first visit, neighbour walk: numbers": [c["numbers"] for c in walk_first],
        "first visit, neighbour walk: panel complete": [c["done"] for c in walk_first],
        "revisit: numbers": [c["numbers"] for c in again],
        "revisit: outline": _seen(c["outline"] for c in again),
        "revisit: panel complete": [c["done"] for c in again],
        "revisit: kernel CPU": [c["kernel_cpu"] for c in again],
        "revisit: page CPU": [c["page_cpu"]["task"] for c in again],
        **_next_cell_rows(next_cell, after_load),
    }
    source = f"synthetic {args.system} {args.partition}"
    missed = sum(bool(c.get("missed")) for c in first + again + walk_first)
    return {
        "mode": "browser (JupyterLab, headless Chromium)",
        "source": source,
        "clicks": args.clicks,
        **{name: _stats(values) for name, values in rows.items()},
        # (viser's websocket lives in a web worker, out of RECORD_FRAMES' sight)
        "traffic": {"first visit": _traffic(first), "revisit": _traffic(again)},

        "page_cpu_ms": {part: {name: _stats([c["page_cpu"][k] for c in clicks])["median"]
                               for k, name in (("script", "script"), ("layout", "layout"),
                                               ("style", "style"))}
                        for part, clicks in (("first visit", first), ("revisit", again),
                                             ("viewer Next cell", next_cell))},
        "outline_missed": missed,
        "table": _table(rows, f"browser (JupyterLab, Chromium), {source}, images "
                              f"{args.images}, prefetch {args.prefetch}, render process "
                              f"{args.render_process}, "
                              f"load {os.getloadavg()[0]:.1f}")
        + f"\n(outline not seen in {missed} of {len(first + again + walk_first)} clicks)",
    }


if __name__ == "__main__":
    raise SystemExit(main())
