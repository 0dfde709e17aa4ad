"""Where a perceived image's time goes, each stage as a ratio to the bare renderer.

    .venv/bin/python benchmarks/bench_perception.py [--system gem agbot] [-n 64]
        [--jobs 2] [--onnx] [--json OUT.json]

Per system, in one run on the same states (the rows of a one-cell training set the data
generator makes first, so the generator and the bare renderer draw the same pixels):

* ``getCameraImage`` alone, one call at the camera's size: the bare renderer every other
  line is a ratio to. Both cameras draw twice their CNN's input (GEM 512x256, rows 64-255
  area-averaged to 256x96; AgBot 224x224 to 112x112): also one call at the network's size
  (GEM 256x128, AgBot 112x112: other pixels, not used) and, for the GEM, one of only the
  rows the network reads (512x192, an off-centre projection). A camera at its network's
  size gets one call at twice it instead;
* the ``getCameraImage`` calls of ``Scene.render`` alone when the scene draws some rows at
  a finer size (``render.supersample``);
* ``Scene.render`` (bands, sky fill), measured interleaved with the bare renders sample by
  sample, and the data generator's cost per image (``render_cell`` of a training cell that
  stores its images: seeds, states, rendering, compression, files) against the CPU time of
  its own ``getCameraImage`` calls (timed inside it: the same pixels at the same moment,
  whatever the machine's load does);
* the CNN forward on one thread (a perceive worker's setting) in contiguous and
  ``channels_last`` memory format (``TorchNetwork`` runs the latter), batches of 8 and 32,
  with ``--onnx`` also ONNX Runtime; the input preparation (crop, area resize) and, for the
  GEM, the lane geometry;
* end to end: ``render_and_perceive`` (the perceive step's worker function) over the
  images in chunks on ``--jobs`` warm worker processes: wall seconds per image, and the
  workers' CPU seconds per image. Starting the workers (torch, model, worlds) is timed
  apart: once per step, not per image.

CPU seconds (``time.process_time``) are the fair comparison on a shared machine; the load
average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from typing import Self

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see explorer/perception/_threads.py


class Timer:
    """CPU and wall seconds of a block, per item."""

    def __init__(self, items: int) -> None:
        self.items = items

    def __enter__(self) -> Self:
        self.cpu, self.wall = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu = (time.process_time() - self.cpu) / self.items
        self.wall = (time.perf_counter() - self.wall) / self.items


class CountRenderer:
    """Times every ``pybullet.getCameraImage`` call made inside the block (CPU seconds)."""

    def __enter__(self) -> Self:
        import pybullet

        self.cpu, self._real = 0.0, pybullet.getCameraImage

        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return self._real(*args, **kwargs)
            finally:
                self.cpu += time.process_time() - start

        pybullet.getCameraImage = timed
        return self

    def __exit__(self, *exc: object) -> None:
        import pybullet

        pybullet.getCameraImage = self._real


def getcameraimage(scene, top: int = 0):
    """A render function (state, env, seed) -> seconds of ``getCameraImage`` alone
    (TinyRenderer, all lighting arguments; the camera and light are set up untimed), for
    rows ``top`` and below."""
    import pybullet as p

    def render(s, e, k) -> tuple[float, float]:
        camera = scene.camera_spec(e).at(scene.render_state(s))
        height = camera.height - top
        proj = camera.projection_matrix((top, camera.height))
        light, client = scene.light(e, int(k)), scene.world(e).client
        cpu, wall = time.process_time(), time.perf_counter()
        p.getCameraImage(camera.width, height, viewMatrix=camera.view_matrix(),
                         projectionMatrix=proj, renderer=p.ER_TINY_RENDERER,
                         flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client, **light)
        return time.process_time() - cpu, time.perf_counter() - wall

    return render


def scene_render(scene):
    """A render function timing all of ``Scene.render`` (camera, light, bands, sky fill)."""

    def render(s, e, k) -> tuple[float, float]:
        cpu, wall = time.process_time(), time.perf_counter()
        scene.render(s, e, int(k))
        return time.process_time() - cpu, time.perf_counter() - wall

    return render


def band_calls(scene):
    """A render function timing only the ``getCameraImage`` calls inside ``Scene.render``."""

    def render(s, e, k) -> tuple[float, float]:
        with CountRenderer() as inside:
            scene.render(s, e, int(k))
        return inside.cpu, inside.cpu

    return render


def interleaved(renderers: dict, rows) -> dict[str, dict[str, float]]:
    """CPU and wall seconds per image of each renderer, all of them on each sample in turn
    (so a change of the machine's load hits them alike)."""
    total = {name: [0.0, 0.0] for name in renderers}
    n = 0
    for s, e, k in zip(*rows):
        n += 1
        for name, render in renderers.items():
            cpu, wall = render(s, e, k)
            total[name][0] += cpu
            total[name][1] += wall
    return {name: {"cpu": c / n, "wall": w / n} for name, (c, w) in total.items()}


def cnn_rates(pipe, images: np.ndarray, onnx: bool) -> dict[str, Timer]:
    """The CNN forward per image by memory format / runtime and batch size (1 thread)."""
    import torch

    x = pipe.input.prepare(images)
    module = pipe.model
    out = {}
    for fmt, memory in (("contiguous", torch.contiguous_format),
                        ("channels_last", torch.channels_last)):
        module.to(memory_format=memory)
        for bs in (8, 32):
            with torch.inference_mode():
                module(torch.from_numpy(x[:bs]).contiguous(memory_format=memory))  # warm-up
                with Timer(len(x)) as t:
                    for k in range(0, len(x), bs):
                        module(torch.from_numpy(x[k : k + bs]).contiguous(memory_format=memory))
            out[f"torch {fmt}, batch {bs}"] = t
    module.to(memory_format=torch.channels_last)  # as TorchNetwork runs it
    if onnx:
        from explorer.perception.export import export_onnx
        from explorer.perception.network import OnnxNetwork

        with tempfile.TemporaryDirectory() as folder:
            net = OnnxNetwork(str(export_onnx(pipe.system, f"{folder}/m.onnx")), pipe.input,
                              threads=1)
            for bs in (8, 32):
                net(x[:bs])
                with Timer(len(x)) as t:
                    for k in range(0, len(x), bs):
                        net(x[k : k + bs])
                out[f"onnxruntime, batch {bs}"] = t
    return out


def timed_chunk(job: dict) -> tuple[float, float]:
    """``render_and_perceive`` in a worker; returns its (CPU, wall) seconds."""
    from explorer.perception.infer import render_and_perceive

    cpu, wall = time.process_time(), time.perf_counter()
    render_and_perceive(job)
    return time.process_time() - cpu, time.perf_counter() - wall


def end_to_end(system: str, rows, jobs: int, chunk: int, batch_size: int) -> dict[str, float]:
    """The perceive step's worker function over ``rows`` on ``jobs`` warm processes."""
    from explorer.executor import get_executor

    states, envs, seeds = rows
    order = np.argsort(envs, kind="stable")
    work = [{"system": system, "model": None, "model_config": None, "weights": None,
             "image_size": None, "batch_size": batch_size, "states": states[idx],
             "env": envs[idx], "seed": seeds[idx]}
            for idx in (order[k : k + chunk] for k in range(0, len(order), chunk))]
    with get_executor(jobs) as executor:
        start = time.perf_counter()
        # one warm-up chunk per worker with every environment: torch, the model, the worlds
        labels = sorted(set(envs.tolist()))
        warm = [{**work[0], "states": states[:len(labels)], "env": np.array(labels),
                 "seed": seeds[:len(labels)]} for _ in range(jobs)]
        list(executor.map(timed_chunk, warm))
        startup = time.perf_counter() - start
        start = time.perf_counter()
        times = list(executor.map(timed_chunk, work))
        wall = time.perf_counter() - start
    n = len(states)
    return {"startup_s": startup, "wall": wall / n, "cpu": sum(c for c, _ in times) / n}


def bench(system: str, n: int, jobs: int, onnx: bool, batch_size: int = 32) -> dict:
    import torch

    from explorer.data import DataConfig, generate
    from explorer.perception import load_pipeline
    from explorer.samples import read_samples
    from explorer.scene import load_scene

    torch.set_num_threads(1)
    scene = load_scene(system)
    spec = scene.camera_spec()
    for env in scene.space.labels():  # worlds and skies first: building is not rendering
        scene.render((0.0, 0.0, 0.0), env, 0)
    with tempfile.TemporaryDirectory() as folder, CountRenderer() as inside:
        dataset = generate(DataConfig(system, "1x1", per_cell=n, split="train", seed=7,
                                      images=True), f"{folder}/train", progress=False)
        table, _ = read_samples(dataset.folder)
    timing = dataset.timings[0]
    generator = {"cpu": (timing["cpu_seconds"] - timing["build_cpu_seconds"]) / n,
                 "wall": (timing["seconds"] - timing["build_seconds"]) / n}
    # its own getCameraImage calls, timed in the same window: the overhead free of the load
    generator["ref_cpu"] = inside.cpu / n
    rows = (table.states(), table.env.astype(str), table.seed.astype(np.int64))
    pipe = load_pipeline(system, threads=1)
    stages: dict[str, dict[str, float]] = {}

    def add(name: str, t) -> None:
        stages[name] = t if isinstance(t, dict) else {"cpu": t.cpu, "wall": t.wall}

    w, h = spec.width, spec.height
    renderers = {f"getCameraImage {w}x{h}, one call (the camera's size)": getcameraimage(scene)}
    if pipe.input_width != w:  # the shipped cameras draw 2x the network's input
        small = (pipe.input_width, round(h * pipe.input_width / w))
        renderers[f"getCameraImage {small[0]}x{small[1]} (the network's size; other pixels, "
                  "not used)"] = getcameraimage(load_scene(system, small))
    else:  # a camera at its network's input size
        renderers[f"getCameraImage {2 * w}x{2 * h} (twice the size)"] = \
            getcameraimage(load_scene(system, (2 * w, 2 * h)))
    if pipe.top:
        renderers[f"getCameraImage {w}x{h - pipe.top} (the rows the network reads)"] = \
            getcameraimage(scene, pipe.top)
    if len(scene.bands()) > 1:
        bands = ", ".join(f"{a}-{b}" + (f" at {f}x" if f > 1 else "") for a, b, f in scene.bands())
        renderers[f"getCameraImage calls of Scene.render (rows {bands})"] = band_calls(scene)
    renderers["Scene.render (getCameraImage + sky fill)"] = scene_render(scene)
    for name, t in interleaved(renderers, rows).items():
        add(name, t)
    add("data generator per image (train cell, images stored) *", generator)
    images = np.stack([scene.render(s, e, int(k)) for s, e, k in zip(*rows)])
    with Timer(n) as t:
        pipe.input.prepare(images)
    add(f"input: crop + area resize to {pipe.input_width}x{pipe.input_height}", t)
    for name, t in cnn_rates(pipe, images, onnx).items():
        add(f"CNN forward, {name}, 1 thread", t)
    if system == "gem":
        prob = pipe.segment(images)
        with Timer(n) as t:
            pipe.fit(prob)
        add("lane geometry (ground projection, line fits)", t)
    chunk = min(128, max(1, n // (2 * jobs)))  # two chunks per worker at least
    e2e = end_to_end(system, rows, jobs, chunk, batch_size)
    add(f"end to end: render + perceive, {jobs} warm workers, chunks of {chunk}", e2e)
    return {"system": system, "images": n, "jobs": jobs, "stages": stages,
            "worker_startup_s": e2e["startup_s"]}


def print_result(r: dict) -> None:
    stages = r["stages"]
    bare = next(iter(stages.values()))["cpu"]
    print(f"\n{r['system']}: {r['images']} images (ratios: CPU time over the first line's)")
    print(f"  {'stage':<66} {'CPU ms':>8} {'wall ms':>8} {'x bare':>7}")
    for name, t in stages.items():
        print(f"  {name:<66} {1e3 * t['cpu']:8.1f} {1e3 * t['wall']:8.1f} "
              f"{t['cpu'] / t.get('ref_cpu', bare):7.2f}")
    print("  * against the CPU time of its own getCameraImage calls (same pixels, same "
          "moment)")
    e2e = list(stages.values())[-1]
    print(f"  end to end: {1e3 * e2e['wall']:.1f} ms wall per image on {r['jobs']} workers "
          f"({e2e['wall'] / bare:.2f} x one bare render's CPU time); starting the workers "
          f"took {r['worker_startup_s']:.1f} s (once per step)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", nargs="+", default=["gem", "agbot"])
    parser.add_argument("-n", type=int, default=64, help="images per system")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes, end to end")
    parser.add_argument("--onnx", action="store_true", help="also time ONNX Runtime")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    load_before = os.getloadavg()
    results = []
    for system in args.system:
        results.append(bench(system, args.n, args.jobs, args.onnx))
        print_result(results[-1])
    meta = {"cpus": os.cpu_count(), "platform": platform.platform(),
            "load_average_before": load_before, "load_average_after": os.getloadavg()}
    print(f"\nmachine: {meta['cpus']} CPUs, load average {load_before[0]:.2f} before, "
          f"{meta['load_average_after'][0]:.2f} after (other work slows wall times; CPU "
          "times less so)")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"results": results, "machine": meta}, handle, indent=2)


if __name__ == "__main__":
    main()
