"""Perception throughput on this machine: inference alone (batched) and render + inference.

    .venv/bin/python benchmarks/bench_perception.py [--system gem agbot] [-n 128]
        [--batch-size 32] [--threads 2] [--json OUT.json]

For each system: renders ``n`` images of random states and environments (timed: render
img/s), then runs the shipped pipeline over them in batches (inference alone, img/s; for
the GEM split into the CNN and the lane geometry), then both together, image batch by
image batch, as ``explorer perceive`` does on a test set that stores no images.

Two what-ifs, measured on the same states (neither changes what ``explorer`` computes):
``--half-size`` also times rendering at half the camera's width and height (the network's
input size for both systems: rendering dominates, and TinyRenderer's cost grows with the
pixels and with the triangles), and ``--channels-last`` times the CNN alone in
``torch.channels_last`` memory format over batch sizes 4, 8 and 32.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see explorer/perception/_threads.py


def _render_rate(scene, states, envs, order) -> float:
    t = time.perf_counter()
    for k in order:
        scene.render(states[k], envs[k], int(k))
    return len(order) / (time.perf_counter() - t)


def _channels_last_rates(pipe, images: np.ndarray) -> dict[str, float]:
    """CNN img/s in contiguous and channels_last format, per batch size (what-if)."""
    import torch

    from explorer.perception.infer import to_tensor

    x = to_tensor(pipe.prepare(images))
    rates = {}
    for fmt in ("contiguous", "channels_last"):
        memory = torch.channels_last if fmt == "channels_last" else torch.contiguous_format
        model = pipe.model.to(memory_format=memory)
        xs = x.contiguous(memory_format=memory)
        for bs in (4, 8, 32):
            with torch.inference_mode():
                model(xs[:bs])  # warm-up
                t = time.perf_counter()
                for k in range(0, len(xs), bs):
                    model(xs[k : k + bs])
            rates[f"{fmt}_bs{bs}"] = len(xs) / (time.perf_counter() - t)
    pipe.model.to(memory_format=torch.contiguous_format)
    return rates


def bench(
    system: str, n: int, batch_size: int, threads: int, *, half_size: bool = False,
    channels_last: bool = False,
) -> dict:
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
    if half_size:
        spec = scene.camera_spec()
        half = load_scene(system, (spec.width // 2, spec.height // 2))
        for env in labels:
            half.render(states[0], env, 0)
        out["half_size"] = [spec.width // 2, spec.height // 2]
        out["render_half_img_s"] = _render_rate(half, states, envs, order)
    if channels_last:
        out["cnn_img_s_by_format"] = _channels_last_rates(pipe, images)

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
    parser.add_argument("--half-size", action="store_true",
                        help="also time rendering at half the camera's width and height")
    parser.add_argument("--channels-last", action="store_true",
                        help="also time the CNN in channels_last format, batch 4/8/32")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    results = []
    for system in args.system:
        r = bench(system, args.n, args.batch_size, args.threads, half_size=args.half_size,
                  channels_last=args.channels_last)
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
        if "render_half_img_s" in r:
            w, h = r["half_size"]
            print(f"       render at {w}x{h}: {r['render_half_img_s']:.1f} img/s")
        for name, rate in r.get("cnn_img_s_by_format", {}).items():
            print(f"       CNN {name}: {rate:.1f} img/s")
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
