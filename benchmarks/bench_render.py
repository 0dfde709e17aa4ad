"""Benchmark: bare ``p.getCameraImage`` against the data generator, 1 and 2 workers.

    .venv/bin/python benchmarks/bench_render.py                 # gem, 2x4 cells x 30 images
    .venv/bin/python benchmarks/bench_render.py --system agbot --per-cell 40

Both sides render exactly the same images (same states, environment values, lighting and
resolution): the bare side replays the generator's sample records through
``getCameraImage`` alone, with worlds built and camera matrices computed before the clock
starts. The generator side is ``explorer.data.generate`` on a fresh folder (labels,
sky, compression, thumbnails, atomic files), timed inside the cells without the one-off
world building, and end to end (process start, world building and all).

Two clocks: wall-clock images per second (what you wait for), and CPU milliseconds per
image summed over the workers (what the work costs; much less disturbed by other programs
on a shared machine). Overhead = generator / bare - 1. Runs alternate bare and generator
``--repeat`` times and report the best of each. A measurement, not a test.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from pathlib import Path


def _records(
    system: str, partition: str, per_cell: int, seed: int, split: str, env: str | None
) -> list[tuple]:
    from explorer.data import draw_sample, sample_seed
    from explorer.partition import uniform_grid
    from explorer.scene import load_scene
    from explorer.systems import get_system

    sys_ = get_system(system)
    space = load_scene(system).space.restrict(env)
    out = []
    for cell in uniform_grid(sys_.domain, partition).cells:
        for k in range(per_cell):
            s = sample_seed(seed, split, cell.index, k)
            x, y, theta, label = draw_sample(s, cell, sys_.x_range, space)
            out.append(((x, y, theta), label, s))
    return out


def _bare_worker(args: tuple) -> tuple[int, float, float]:
    """Render records with nothing but getCameraImage; returns (images, wall s, cpu s)."""
    system, records = args
    import pybullet as p

    from explorer.scene import load_scene

    scene = load_scene(system)
    calls = []
    for state, env, seed in records:  # everything but the render call, before the clock
        world = scene.world(env)
        camera = scene.camera_spec(env).at(scene.render_state(state))
        calls.append(
            (
                world.client,
                camera.width,
                camera.height,
                camera.view_matrix(),
                camera.projection_matrix(),
                scene.light(env, seed),
            )
        )
    start, cpu = time.perf_counter(), time.process_time()
    for client, w, h, view, proj, light in calls:
        p.getCameraImage(
            w,
            h,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=client,
            **light,
        )
    return len(calls), time.perf_counter() - start, time.process_time() - cpu


def bare(system: str, records: list, jobs: int) -> tuple[float, float]:
    """(images per second, CPU ms per image) of bare rendering in ``jobs`` processes."""
    chunks = [records[k::jobs] for k in range(jobs)]
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        results = pool.map(_bare_worker, [(system, c) for c in chunks])
    n = sum(r[0] for r in results)
    return n / max(r[1] for r in results), 1000 * sum(r[2] for r in results) / n


def generator(config, jobs: int) -> tuple[float, float, float]:
    """(in-cell images/s, CPU ms per image in cells, end-to-end images/s); the in-cell
    numbers leave out the one-off world building."""
    from explorer.data import generate

    with tempfile.TemporaryDirectory(prefix="explorer-bench-") as folder:
        start = time.perf_counter()
        ds = generate(config, Path(folder) / "ds", jobs=jobs, progress=False)
        total = time.perf_counter() - start
    n = sum(t["n"] for t in ds.timings)
    busy = sum(t["seconds"] - t["build_seconds"] for t in ds.timings)
    cpu = sum(t["cpu_seconds"] - t["build_cpu_seconds"] for t in ds.timings)
    return n / (busy / jobs), 1000 * cpu / n, n / total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", default="gem")
    parser.add_argument("--partition", default="2x4")
    parser.add_argument("--per-cell", type=int, default=30)
    parser.add_argument("--split", default="train", choices=["train"],
                        help="train: images stored (test sets render only their thumbnails; "
                             "the perception step renders them, see bench_perception.py)")
    parser.add_argument("--env", default=None, help="environment filter, e.g. road=2lane")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args(argv)

    import os

    from explorer.data import DataConfig
    from explorer.scene import load_scene

    config = DataConfig(
        args.system, args.partition, per_cell=args.per_cell, split=args.split, env=args.env
    )
    records = _records(args.system, args.partition, args.per_cell, 0, args.split, args.env)
    spec = load_scene(args.system).camera_spec()
    print(
        f"{args.system}: {len(records)} images of {spec.width}x{spec.height}, "
        f"partition {args.partition} x {args.per_cell}, split {args.split}, "
        f"env {args.env or 'all'}; load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores"
    )
    print(
        f"{'workers':>7} | {'bare img/s':>10} {'gen img/s':>9} {'over':>6} | "
        f"{'bare cpu ms':>11} {'gen cpu ms':>10} {'over':>6} | {'e2e img/s':>9} {'over':>6}"
    )
    for jobs in args.jobs:
        runs_b, runs_g = [], []
        for _ in range(args.repeat):
            runs_b.append(bare(args.system, records, jobs))
            runs_g.append(generator(config, jobs))
        b_rate = max(r[0] for r in runs_b)
        b_cpu = min(r[1] for r in runs_b)
        g_rate = max(r[0] for r in runs_g)
        g_cpu = min(r[1] for r in runs_g)
        e2e = max(r[2] for r in runs_g)
        print(
            f"{jobs:>7} | {b_rate:>10.1f} {g_rate:>9.1f} {100 * (b_rate / g_rate - 1):>5.1f}% | "
            f"{b_cpu:>11.1f} {g_cpu:>10.1f} {100 * (g_cpu / b_cpu - 1):>5.1f}% | "
            f"{e2e:>9.1f} {100 * (b_rate / e2e - 1):>5.1f}%"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
