"""Rendering at the network's input size: cost per image, the pictures, the CNN's error.

    .venv/bin/python benchmarks/bench_network_size.py [-n 96] [--figures docs]
        [--json OUT.json]

Both cameras draw twice the width and height their CNN reads: the GEM's 512x256, whose
rows 64-255 are area-averaged to the lane CNN's 256x96, and the AgBot's 224x224, averaged
to 112x112. Variants, each giving the network's input, on the same samples (drawn like a
test set, seeded):

* ``2x``: twice the network's size, then crop and area resize (what the shipped CNNs read);
* ``direct``: one ``getCameraImage`` call at the network's size, no anti-aliasing;
* ``banded`` (GEM): the rows from the horizon to about 12 m, where 0.2 m markings are under
  a pixel wide, at twice the size and averaged, the rows below directly
  (``render.supersample = {"rows": [64, 112], "factor": 2}`` on a 256x128 camera).

Per variant: CPU ms per image (``getCameraImage`` calls and the resampling), and the shipped
CNN's error on its images (mean absolute d and psi error against the ground truth, flagged
rate), with the variant the shipped CNN was trained on marked. ``--figures`` writes
side-by-side pictures of the network inputs.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def render_rows(scene, state, env: str, seed: int, top: int, bottom: int) -> np.ndarray:
    """Rows [top, bottom) of ``scene``'s image of a sample in one ``getCameraImage`` call,
    sky filled, ``(rows, W, 3)``."""
    from explorer.scene._scene import fill_sky

    camera = scene.camera_spec(env).at(scene.render_state(state))
    rgba, depth, _ = scene.world(env).render(camera, scene.light(env, seed), rows=(top, bottom))
    return fill_sky(rgba, depth >= 1.0, np.ascontiguousarray(scene.sky(env)[top:bottom]))


FAR_ROWS = (64, 112)  # GEM, rows of the 512x256 camera: the horizon to about 12 m


def variants(system: str, pipe):
    """name -> function(state, env, seed) giving the network input (h, w, 3) uint8."""
    import dataclasses

    import cv2

    from explorer.scene import Scene, load_scene

    spec = load_scene(system).camera_spec()
    w, h = pipe.input_width, pipe.input_height
    scale = w / spec.width  # 0.5 for both shipped cameras (1 for a camera at the input size)
    top = round(pipe.top * scale)  # first row the network reads, at the network's size
    small = load_scene(system, (w, top + h))
    double = load_scene(system, (2 * w, 2 * (top + h)))

    def twice(s, e, k):
        image = render_rows(double, s, e, k, 0, 2 * (top + h))
        return cv2.resize(image[2 * top:], (w, h), interpolation=cv2.INTER_AREA)

    def direct(s, e, k):
        return render_rows(small, s, e, k, top, top + h)

    out = {"2x": twice, "direct": direct}
    if top:  # the GEM: supersample the far rows only
        banded = Scene(system, (w, top + h))
        banded.spec = dataclasses.replace(banded.spec, supersample=(*FAR_ROWS, 2))
        out["banded"] = lambda s, e, k: banded.render(s, e, k)[top:]
    return out


def shipped_variant(system: str) -> str:
    """The variant the shipped CNN reads: the scene's camera at 2x the input, or the input."""
    from explorer.perception import load_pipeline
    from explorer.scene import load_scene

    return "2x" if load_pipeline(system).input_width < load_scene(system).camera_spec().width \
        else "direct"


def percepts(pipe, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shipped pipeline's percepts from network inputs ``(N, h, w, 3)``."""
    x = inputs.astype(np.float32) / np.float32(255.0)
    x = (x - np.asarray(pipe.input.mean, np.float32)) / np.asarray(pipe.input.std, np.float32)
    out = np.concatenate([pipe.network(np.ascontiguousarray(x[k : k + 32].transpose(0, 3, 1, 2)))
                          for k in range(0, len(x), 32)])
    if pipe.system == "gem":
        prob = (1.0 / (1.0 + np.exp(-out[:, 0]))).astype(np.float32)
        fits = pipe.fit(prob)
        return (np.array([[f.d, f.psi] for f in fits]).reshape(-1, 2),
                np.array([f.flag for f in fits]))
    z = out.astype(np.float64) * pipe.scale + pipe.mean
    return z, np.zeros(len(z), dtype=np.int32)


def sample_rows(system: str, n: int, seed: int = 2024):
    """``n`` test-like samples: states uniform over the domain, environments cycled."""
    from explorer.scene import load_spec
    from explorer.systems import get_system

    sysm = get_system(system)
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = sysm.domain["y"], sysm.domain["theta"]
    states = np.column_stack([rng.uniform(*sysm.x_range, n), rng.uniform(ylo, yhi, n),
                              rng.uniform(tlo, thi, n)])
    labels = load_spec(system).space.labels()
    envs = [labels[k % len(labels)] for k in range(n)]
    return states, envs, sysm.ground_truth(states)


def study(system: str, n: int, figures: str | None) -> dict:
    import torch

    from explorer.perception import load_pipeline

    torch.set_num_threads(1)
    pipe = load_pipeline(system, threads=1)
    states, envs, truth = sample_rows(system, n)
    result = {"system": system, "images": n, "variants": {}, "shipped": shipped_variant(system)}
    inputs = {}
    for name, make in variants(system, pipe).items():
        make(states[0], envs[0], 0)  # worlds and skies first
        for e in sorted(set(envs)):
            make(states[0], e, 0)
        t = time.process_time()
        images = np.stack([make(s, e, 900 + k) for k, (s, e) in enumerate(zip(states, envs))])
        cpu = (time.process_time() - t) / n
        z, flags = percepts(pipe, images)
        ok = (flags == 0) & np.isfinite(z).all(axis=1)
        err = np.abs(z[ok] - truth[ok])
        result["variants"][name] = {
            "cpu_ms": 1e3 * cpu, "d_mae_m": float(err[:, 0].mean()),
            "psi_mae_deg": float(np.degrees(err[:, 1].mean())),
            "flagged": float(1 - ok.mean())}
        inputs[name] = images
    ref = inputs["2x"].astype(int)
    for name, images in inputs.items():
        diff = np.abs(images.astype(int) - ref)
        result["variants"][name]["pixel_diff_mean"] = float(diff.mean())
    if figures:
        result["figure"] = write_figure(system, inputs, envs, figures)
    return result


def write_figure(system: str, inputs: dict[str, np.ndarray], envs, folder: str) -> str:
    """Rows: a few samples; columns: the variants' network inputs, 2x nearest upscaled."""
    import cv2

    firsts = {e: k for k, e in reversed(list(enumerate(envs)))}  # first sample of each
    order = sorted(firsts.values())
    picks = sorted({order[0], order[len(order) // 2], order[-1]})  # three environments
    rows = []
    for k in picks:
        tiles = []
        for name, images in inputs.items():
            tile = cv2.resize(images[k], None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
            cv2.putText(tile, f"{name}: {envs[k]}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
            tiles.append(np.full((tile.shape[0], 6, 3), 255, np.uint8))
        rows.append(np.concatenate(tiles[:-1], axis=1))
        rows.append(np.full((6, rows[-1].shape[1], 3), 255, np.uint8))
    path = os.path.join(folder, f"perception_speed_{system}.png")
    cv2.imwrite(path, np.concatenate(rows[:-1])[:, :, ::-1])
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", nargs="+", default=["gem", "agbot"])
    parser.add_argument("-n", type=int, default=96, help="samples per system")
    parser.add_argument("--figures", default=None, help="write the pictures into this folder")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    load = os.getloadavg()[0]
    results = [study(system, args.n, args.figures) for system in args.system]
    for r in results:
        print(f"\n{r['system']}: {r['images']} samples, shipped weights (trained on the "
              f"{r['shipped']!r} images)")
        print(f"  {'variant':<8} {'CPU ms':>7} {'x 2x':>8} {'d MAE m':>8} "
              f"{'psi MAE deg':>11} {'flagged':>8} {'pixel diff':>10}")
        base = r["variants"]["2x"]["cpu_ms"]
        for name, v in r["variants"].items():
            print(f"  {name:<8} {v['cpu_ms']:7.1f} {v['cpu_ms'] / base:8.2f} {v['d_mae_m']:8.3f} "
                  f"{v['psi_mae_deg']:11.2f} {v['flagged']:8.3f} {v['pixel_diff_mean']:10.2f}")
        if "figure" in r:
            print(f"  pictures: {r['figure']}")
    print(f"\nload average {load:.2f} before, {os.getloadavg()[0]:.2f} after")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(results, handle, indent=2)


if __name__ == "__main__":
    main()
