"""Perception throughput on this machine: inference alone (batched) and render + inference.

    .venv/bin/python benchmarks/bench_perception.py [--system gem agbot] [-n 128]
        [--batch-size 32] [--threads 2] [--json OUT.json]

For each system: renders ``n`` images of random states and environments (timed: render
img/s), then runs the shipped pipeline over them in batches (inference alone, img/s; for
the GEM split into the CNN and the lane geometry), then both together, image batch by
image batch, as ``explorer perceive`` does on a test set that stores no images.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see explorer/perception/_threads.py


def bench(system: str, n: int, batch_size: int, threads: int) -> dict:
    import torch

    from explorer.perception import load_pipeline
    from explorer.scene import load_scene
    from explorer.systems import get_system

    torch.set_num_threads(threads)
    sysm = get_system(system)
    scene = load_scene(system)
    rng = np.random.default_rng(0)
    labels = scene.space.labels()
    (ylo, yhi), (tlo, thi) = sysm.domain["y"], sysm.domain["theta"]
    states = np.column_stack(
        [rng.uniform(*sysm.x_range, n), rng.uniform(ylo, yhi, n), rng.uniform(tlo, thi, n)]
    )
    envs = [labels[k % len(labels)] for k in range(n)]
    for env in labels:  # build every world first: world building is not rendering
        scene.render(states[0], env, 0)
    pipe = load_pipeline(system, threads=threads)
    order = np.argsort(envs, kind="stable")

    t = time.perf_counter()
    images = np.stack([scene.render(states[k], envs[k], int(k)) for k in order])
    render_s = time.perf_counter() - t

    pipe.perceive(images[:batch_size], batch_size=batch_size)  # warm-up
    t = time.perf_counter()
    pipe.perceive(images, batch_size=batch_size)
    infer_s = time.perf_counter() - t
    out = {
        "system": system,
        "images": n,
        "image_size": list(images.shape[1:3][::-1]),
        "input_size": [pipe.input_width, pipe.input_height],
        "batch_size": batch_size,
        "threads": threads,
        "render_img_s": n / render_s,
        "inference_img_s": n / infer_s,
    }
    if system == "gem":
        t = time.perf_counter()
        prob = pipe.segment(images, batch_size=batch_size)
        cnn_s = time.perf_counter() - t
        t = time.perf_counter()
        pipe.fit(prob)
        geo_s = time.perf_counter() - t
        out.update(cnn_img_s=n / cnn_s, geometry_img_s=n / geo_s)

    t = time.perf_counter()
    for k in range(0, n, batch_size):
        idx = order[k : k + batch_size]
        batch = np.stack([scene.render(states[j], envs[j], int(j)) for j in idx])
        pipe.perceive(batch, batch_size=batch_size)
    out["render_and_inference_img_s"] = n / (time.perf_counter() - t)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", nargs="+", default=["gem", "agbot"])
    parser.add_argument("-n", type=int, default=128, help="images per system")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    results = []
    for system in args.system:
        r = bench(system, args.n, args.batch_size, args.threads)
        results.append(r)
        extra = (
            f" (CNN {r['cnn_img_s']:.1f}, lane geometry {r['geometry_img_s']:.1f})"
            if "cnn_img_s" in r
            else ""
        )
        print(
            f"{system:6s} {r['image_size'][0]}x{r['image_size'][1]} -> "
            f"{r['input_size'][0]}x{r['input_size'][1]}: render {r['render_img_s']:.1f} img/s, "
            f"inference {r['inference_img_s']:.1f} img/s{extra}, render + inference "
            f"{r['render_and_inference_img_s']:.1f} img/s"
        )
    meta = {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "load_average": os.getloadavg(),
    }
    print(
        f"machine: {meta['cpus']} CPUs, load average {meta['load_average'][0]:.2f} "
        "(other work on the machine slows every number)"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({"results": results, "machine": meta}, handle, indent=2)


if __name__ == "__main__":
    main()
