"""Click-to-panel latency of the explorer (a benchmark, not a test).

Goals (issue 17): a first visit to a cell <= 600 ms, a revisit <= 300 ms (medians), the
viewer's "Next cell" <= 500 ms.

    .venv/bin/python benchmarks/bench_click.py                      # gem 8x10, scene images
    .venv/bin/python benchmarks/bench_click.py --system agbot --partition 10x10
    .venv/bin/python benchmarks/bench_click.py --images schematic --size full
    .venv/bin/python benchmarks/bench_click.py --abstraction A.json --test NAME=DIR

One click = a synthetic mouse press on the heatmap's canvas (the ipympl code path, on the
Agg canvas) -> ``CellExplorer.on_cell`` -> every view updated: the heatmap highlight, the
panel's numbers, its images (re-rendered from the sample records on a first visit), the
percept scatter (drawn on a first visit, kept as PNG for revisits), and the live
viser viewer (poses, frustum, trajectories). Agg draws on ``draw_idle`` at once, so the
figure drawing is inside the time; in JupyterLab ipympl draws the same figures right after
the handler returns. The closed-loop trajectories of the 3D view run after the panel
(``trajectory_mode="background"``, as in the notebooks and ``explorer view``); the time
until they are drawn is reported too (``--trajectories sync`` puts them inside the click).

The worlds (one per environment value) are built before timing: the first click of a
session that meets a new environment pays that once (about 1 s each) and is reported apart.
Prints the median, 90th percentile and maximum over the clicks (wall time), the same for
the clicking thread's CPU time (what the click costs on an idle core: the 2-core machine
is shared and wall times depend on the load), the breakdown of the median click and the
load average.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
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
    parser.add_argument("--json", default=None, help="write the numbers here")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    from explorer.ui.images import default_images
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study
    from explorer.ui.viewer3d import Viewer3D
    from explorer.ui.widgets import ExplorerApp

    partition = args.partition or {"gem": "8x10", "agbot": "10x10"}[args.system]
    if args.images == "none":
        images = False
    else:
        images = default_images(
            args.system,
            prefer=args.images,
            image_size="thumbnail" if args.size == "thumbnail" else None,
        )
    if args.abstraction:
        from explorer.ui.app import build_explorer

        tests = [tuple(t.split("=", 1)) for t in args.test]
        explorer = build_explorer(args.abstraction, tests, "none")
        explorer.images, explorer.n_images = (images or None), args.n_images
        explorer.trajectory_mode = args.trajectories
        source = args.abstraction
    else:
        doc, train, tests = synthetic_study(
            args.system, partition, per_cell_train=60, per_cell_test=40
        )
        explorer = CellExplorer(
            doc,
            tests,
            train=train,
            images=images,
            n_images=args.n_images,
            trajectory_mode=args.trajectories,
        )
        source = f"synthetic {args.system} {partition}"
    viewer = (
        None if args.no_viewer else Viewer3D(explorer.system, explorer=explorer, port=_free_port())
    )
    app = ExplorerApp(explorer, viewer=viewer or False)
    try:
        # Build every world once (what the first click of a session would pay).
        t0 = time.perf_counter()
        if explorer.images is not None:
            for table in explorer.test_sets.values():
                for env in sorted(set(table["env"].tolist())):
                    row = int(np.flatnonzero(table["env"] == env)[0])
                    explorer.images.render(table.record(row))
        warm_ms = 1000 * (time.perf_counter() - t0)
        rng = np.random.default_rng(args.seed)
        cells = [c.index for c in explorer.abstraction.cells]
        picks = rng.choice(len(cells), size=min(args.clicks, len(cells)), replace=False)

        def click(i: int, j: int) -> dict:
            start, start_cpu = time.perf_counter(), time.thread_time()
            view = app.click(i, j)
            out = {"ms": 1000 * (time.perf_counter() - start),
                   "cpu_ms": 1000 * (time.thread_time() - start_cpu)}
            explorer.wait_trajectories()
            out["ready_ms"] = 1000 * (time.perf_counter() - start)
            assert view.index[:2] == (i, j)
            out["breakdown"] = dict(view.timings_ms)
            return out

        # First visits (every cache cold for the cell), then the same cells again.
        first = [click(*cells[int(k)][:2]) for k in picks]
        again = [click(*cells[int(k)][:2]) for k in picks]
        totals = [c["ms"] for c in first]
        cpu = [c["cpu_ms"] for c in first]
        ready = [c["ready_ms"] for c in first]
        breakdowns = [c["breakdown"] for c in first]
        next_ms = []
        if viewer is not None:  # the viewer's "Next cell" button, from a fresh cell onwards
            explorer.clear_image_cache()
            for _ in range(min(10, len(cells))):
                start = time.perf_counter()
                viewer._step_cell(+1)
                next_ms.append(1000 * (time.perf_counter() - start))
        order = np.argsort(totals)
        median = breakdowns[int(order[len(order) // 2])]
        result = {
            "source": source,
            "images": getattr(explorer.images, "name", "none"),
            "image_size": None
            if explorer.images is None
            else [int(explorer.images.spec.width), int(explorer.images.spec.height)],
            "n_images": explorer.n_images,
            "viewer": viewer is not None,
            "clicks": args.clicks,
            "median_ms": float(np.median(totals)),
            "p90_ms": float(np.percentile(totals, 90)),
            "max_ms": float(np.max(totals)),
            "cpu_median_ms": float(np.median(cpu)),
            "cpu_p90_ms": float(np.percentile(cpu, 90)),
            "trajectories": explorer.trajectory_mode,
            "click_to_trajectories_median_ms": float(np.median(ready)),
            "median_breakdown_ms": {k: round(v, 1) for k, v in median.items()},
            "revisit_median_ms": float(np.median([c["ms"] for c in again])),
            "revisit_p90_ms": float(np.percentile([c["ms"] for c in again], 90)),
            "revisit_cpu_median_ms": float(np.median([c["cpu_ms"] for c in again])),
            "viewer_next_cell_median_ms": float(np.median(next_ms)) if next_ms else None,
            "world_warmup_ms": round(warm_ms, 1),
            "loadavg": os.getloadavg(),
            "goal_ms": {"first_visit": 600, "revisit": 300, "viewer_next_cell": 500},
        }
    finally:
        app.close()
    print(json.dumps(result, indent=1))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
