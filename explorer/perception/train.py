"""Training of the perception CNNs on rendered data; weights, description and report.

``train(config, ...)`` runs one seeded training:

1. the training set: a dataset folder from ``explorer data`` (``--data``), or one rendered
   here with the data generator from the configuration's ``data`` section;
2. targets, by the network's head (``TARGETS``): lane-marking masks projected from the road
   geometry (``labels``) for lane logits, or the normalised ground truth (d*, psi*) for
   percepts;
3. the network (``lanenet.LaneNet`` / ``resnet.ResNet18``), AdamW with a one-cycle learning
   rate, a fixed number of epochs, mini-batches drawn by a seeded generator;
4. ``SYSTEM.pt`` (the ``state_dict``) and ``SYSTEM.json`` (model shape, input size,
   normalisation, geometry options, the full configuration, seeds, sha256 of the weights,
   data hashes, the command, timings, versions);
5. a held-out evaluation on a separately rendered test set (another seed): mean and standard
   deviation of the d and psi errors and the flagged rate per environment value, written
   to ``SYSTEM_report.json`` (beside the weights) and into ``SYSTEM.json``; pictures
   ``perception_SYSTEM_loss.png`` (loss curve), ``perception_SYSTEM_examples.png`` (test
   images with percepts) and ``perception_SYSTEM_scatter.png`` (z against z*).

Everything runs on the CPU with ``torch.set_num_threads(threads)``; with the same
configuration, data and thread count a run gives the same weights.
"""

from __future__ import annotations

import copy
import json
import math
import platform
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError
from explorer.perception import infer

CONFIG_SCHEMA = "explorer.perception-config/1"

# The defaults; configs/perception/SYSTEM.json holds the same values (a test checks).
DEFAULTS: dict[str, dict[str, Any]] = {
    "gem": {
        "schema": CONFIG_SCHEMA,
        "system": "gem",
        "seed": 0,
        "threads": 2,
        "data": {"partition": "8x10", "per_cell": 50, "seed": 1001, "env": None},
        "test": {"partition": "8x10", "per_cell": 5, "seed": 2002, "env": None},
        "model": {"kind": "lanenet", "widths": [8, 16, 32], "dilations": [2, 4, 8], "head": 8},
        "input": {"width": 256, "height": 96, "top": 64},
        "labels": {"far": 60.0, "supersample": 4},
        "geometry": {},
        "train": {
            "epochs": 4,
            "batch_size": 16,
            "lr": 3e-3,
            "weight_decay": 1e-4,
            "pos_weight": 6.0,
            "flip": True,
            "val_fraction": 0.05,
        },
    },
    "agbot": {
        "schema": CONFIG_SCHEMA,
        "system": "agbot",
        "seed": 0,
        "threads": 2,
        "data": {"partition": "10x10", "per_cell": 40, "seed": 1001, "env": None},
        "test": {"partition": "10x10", "per_cell": 4, "seed": 2002, "env": None},
        "model": {
            "kind": "resnet18",
            "widths": [16, 32, 64, 128],
            "blocks": [2, 2, 2, 2],
            "outputs": 2,
        },
        "input": {"width": 112, "height": 112, "top": 0},
        "train": {
            "epochs": 12,
            "batch_size": 32,
            "lr": 3e-3,
            "weight_decay": 1e-4,
            "flip": False,
            "val_fraction": 0.05,
            "loss": "smooth_l1",
        },
    },
}


def repo_configs_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "configs" / "perception"


def load_config(
    system: str, path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The training configuration of ``system`` (a spec): ``path``, else
    ``configs/perception/NAME.json``, else the built-in defaults of NAME, the shipped CNN its
    ``System.perception`` names (``config["system"]``, the name of the files ``train``
    writes); sections of the file are merged over the defaults."""
    from explorer.perception.models import shipped_weights
    from explorer.systems import get_system

    name = shipped_weights(str(system).strip())
    if name is None:
        raise ExplorerError(f"no perception training for {get_system(system).name!r}: its "
                            "System.perception names no shipped CNN; known: "
                            f"{', '.join(DEFAULTS)}")
    system = name
    config = copy.deepcopy(DEFAULTS[system])
    source = "defaults"
    if path is None and (repo_configs_dir() / f"{system}.json").is_file():
        path = repo_configs_dir() / f"{system}.json"
    if path is not None:
        try:
            raw = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise ExplorerError(f"training configuration {path} is unreadable: {error}") from None
        if raw.get("system", system) != system:
            raise ExplorerError(f"{path} configures {raw.get('system')!r}, not {system!r}")
        _merge(config, raw, str(path))
        source = str(path)
    if overrides:
        _merge(config, overrides, "overrides")
    config["source"] = source
    return config


def _merge(base: dict[str, Any], patch: Mapping[str, Any], where: str) -> None:
    for key, value in patch.items():
        if key not in base and key not in ("source", "notes"):
            raise ExplorerError(f"{where}: unknown configuration key {key!r}")
        if isinstance(value, Mapping) and isinstance(base.get(key), dict) and key != "geometry":
            for k in value:
                if k not in base[key] and key not in ("model",):
                    raise ExplorerError(f"{where}: unknown key {key}.{k}")
            base[key].update(copy.deepcopy(dict(value)))
        else:
            base[key] = copy.deepcopy(value)


# ---------------------------------------------------------------------- data
def make_dataset(
    system: str,
    section: Mapping[str, Any],
    split: str,
    folder: Path,
    progress: bool = True,
    jobs: int = 1,
) -> Path:
    """Render a dataset with the data generator (``explorer data``) into ``folder``."""
    from explorer.perception import _data

    return _data.generate(system, section, split, folder, jobs=jobs, progress=progress)


def load_images(
    system: str, folder: Path, progress: bool = True
) -> tuple[Any, dict[str, Any], np.ndarray]:
    """``(samples, manifest, images (N, H, W, 3) uint8)`` of a dataset folder; images that
    the folder does not store are re-rendered from their records."""
    from explorer.perception import _data

    return _data.load(system, folder, progress=progress)


# ---------------------------------------------------------------------- training loops
def _seed_everything(seed: int, threads: int) -> None:
    import torch

    torch.manual_seed(int(seed))
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True, warn_only=True)


def _schedule(optimizer: Any, lr: float, total_steps: int):
    import torch

    return torch.optim.lr_scheduler.OneCycleLR(
        optimizer,
        max_lr=lr,
        total_steps=max(total_steps, 1),
        pct_start=0.15,
        div_factor=10.0,
        final_div_factor=100.0,
    )


def _fit(
    model: Any,
    inputs: np.ndarray,
    targets: np.ndarray,
    val_inputs: np.ndarray,
    val_targets: np.ndarray,
    loss_fn: Any,
    tc: Mapping[str, Any],
    seed: int,
    progress: bool,
    flip_fn: Any = None,
    val_metric: Any = None,
) -> dict[str, Any]:
    """The generic loop: returns the history (per-step losses, per-epoch validation)."""
    import torch
    from tqdm.auto import tqdm

    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(7,)))
    epochs, bs = int(tc["epochs"]), int(tc["batch_size"])
    steps_per_epoch = max(1, len(inputs) // bs)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=float(tc["lr"]), weight_decay=float(tc["weight_decay"])
    )
    scheduler = _schedule(optimizer, float(tc["lr"]), epochs * steps_per_epoch)
    history: dict[str, Any] = {
        "step_loss": [],
        "epoch": [],
        "val_loss": [],
        "val_metric": [],
        "lr": [],
        "seconds": [],
    }
    start = time.perf_counter()
    bar = tqdm(
        total=epochs * steps_per_epoch,
        desc="train",
        unit="batch",
        disable=not progress,
        dynamic_ncols=True,
    )
    for epoch in range(epochs):
        model.train()
        order = rng.permutation(len(inputs))
        for k in range(steps_per_epoch):
            idx = np.sort(order[k * bs : (k + 1) * bs])
            x, y = inputs[idx], targets[idx]
            if flip_fn is not None:
                x, y = flip_fn(x, y, rng.random(len(idx)) < 0.5)
            xt = infer.to_tensor(x)
            yt = torch.from_numpy(np.ascontiguousarray(y))
            loss = loss_fn(model(xt), yt)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            history["step_loss"].append(float(loss.item()))
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{np.mean(history['step_loss'][-20:]):.4f}")
        val_loss, metric = _validate(model, val_inputs, val_targets, loss_fn, bs, val_metric)
        history["epoch"].append(epoch + 1)
        history["val_loss"].append(val_loss)
        history["val_metric"].append(metric)
        history["lr"].append(float(scheduler.get_last_lr()[0]))
        history["seconds"].append(time.perf_counter() - start)
        if progress:
            bar.write(
                f"epoch {epoch + 1}/{epochs}: train loss "
                f"{np.mean(history['step_loss'][-steps_per_epoch:]):.4f}, val loss "
                f"{val_loss:.4f}" + (f", val {metric}" if metric is not None else "")
            )
    bar.close()
    model.eval()
    return history


def _validate(
    model: Any, inputs: np.ndarray, targets: np.ndarray, loss_fn: Any, bs: int, metric_fn: Any
) -> tuple[float, Any]:
    import torch

    if len(inputs) == 0:
        return math.nan, None
    model.eval()
    losses, outs = [], []
    with torch.inference_mode():
        for k in range(0, len(inputs), bs):
            out = model(infer.to_tensor(inputs[k : k + bs]))
            yt = torch.from_numpy(np.ascontiguousarray(targets[k : k + bs]))
            losses.append(float(loss_fn(out, yt).item()) * len(out))
            outs.append(out.numpy())
    metric = metric_fn(np.concatenate(outs), targets) if metric_fn else None
    return float(np.sum(losses) / len(inputs)), metric


def _lane_loss(pos_weight: float):
    import torch
    import torch.nn.functional as F

    weight = torch.tensor([float(pos_weight)])

    def loss(logits: Any, mask: Any) -> Any:
        return F.binary_cross_entropy_with_logits(logits[:, 0], mask.float(), pos_weight=weight)

    return loss


def _iou(logits: np.ndarray, masks: np.ndarray) -> float:
    pred = logits[:, 0] > 0
    truth = masks.astype(bool)
    return round(float((pred & truth).sum() / max(int((pred | truth).sum()), 1)), 4)


def _flip_lane(x: np.ndarray, y: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not which.any():
        return x, y
    x, y = x.copy(), y.copy()
    x[which] = x[which, :, ::-1]
    y[which] = y[which, :, ::-1]
    return x, y


def _flip_crop(x: np.ndarray, y: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # a mirrored image shows the mirrored state: (y, theta) -> (-y, -theta), so z -> -z
    if not which.any():
        return x, y
    x, y = x.copy(), y.copy()
    x[which] = x[which, :, ::-1]
    y[which] = -y[which]
    return x, y


def _regression_loss(kind: str):
    import torch.nn.functional as F

    if kind == "mse":
        return lambda out, y: F.mse_loss(out, y.float())
    return lambda out, y: F.smooth_l1_loss(out, y.float(), beta=0.5)


# ---------------------------------------------------------------------- the run
def train(
    config: Mapping[str, Any],
    out_dir: str | Path,
    *,
    data_dir: str | Path | None = None,
    test_dir: str | Path | None = None,
    report_dir: str | Path | None = None,
    work_dir: str | Path | None = None,
    progress: bool = True,
    command: str | None = None,
    system: str | None = None,
) -> dict[str, Any]:
    """Train the CNN of ``config["system"]``; write weights, description and report.

    Args:
        config: from ``load_config``.
        system: the system whose scene renders and labels the data (a spec; default
            ``config["system"]``, the built-in of that name).
        out_dir: folder for ``SYSTEM.pt`` and ``SYSTEM.json``.
        data_dir: a training dataset from ``explorer data`` (default: render one from
            ``config["data"]`` into ``work_dir``).
        test_dir: a held-out dataset (default: render one from ``config["test"]``).
        report_dir: folder of the report's pictures (default: ``out_dir``); the report
            JSON ``SYSTEM_report.json`` goes beside the weights.
        work_dir: folder for rendered datasets (default: ``runs/perception-data``); reused
            when the same configuration was rendered before.
    Returns:
        The weights description (as written to ``SYSTEM.json``).
    """
    from explorer.scene import load_scene
    from explorer.systems import get_system

    config = copy.deepcopy(dict(config))
    system = system or config["system"]
    definition = get_system(system)
    head = infer.ARCHITECTURE_HEADS[config["model"]["kind"]]
    out_dir = Path(out_dir)
    report_dir = Path(report_dir) if report_dir else out_dir
    work_dir = Path(work_dir) if work_dir else Path("runs") / "perception-data"
    out_dir.mkdir(parents=True, exist_ok=True)
    report_dir.mkdir(parents=True, exist_ok=True)
    threads = int(config.get("threads", 2))
    _seed_everything(int(config["seed"]), threads)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    if data_dir is None:
        data_dir = make_dataset(system, config["data"], "train",
                                work_dir / _folder(definition.name, "train", config["data"]),
                                progress, jobs=threads)
    samples, manifest, small = _training_images(system, Path(data_dir), config, progress)
    timings["data_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    scene = load_scene(definition.scene)
    targets = TARGETS[head](config, scene, samples)
    timings["targets_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    model, history, split = _split_and_fit(config, small, targets, progress)
    timings["train_s"] = time.perf_counter() - t0

    data = {"folder": str(data_dir), "samples": len(samples), **split,
            "content_hash": manifest.get("content_hash"),
            "config_hash": manifest.get("config_hash"), "config": manifest.get("config")}
    meta = _save_weights(model, config, head, scene, targets.meta, data, history, command,
                         out_dir)

    t0 = time.perf_counter()
    pipe = infer.load_pipeline(system, out_dir / meta["weights_file"], threads=threads)
    if test_dir is None:
        test_dir = make_dataset(system, config["test"], "test",
                                work_dir / _folder(definition.name, "test", config["test"]),
                                progress, jobs=threads)
    _evaluate(pipe, system, meta, Path(test_dir), history, timings, t0, out_dir, report_dir,
              progress)
    return meta


def _training_images(system: str, folder: Path, config: Mapping[str, Any],
                     progress: bool) -> tuple[Any, dict[str, Any], np.ndarray]:
    """Step 1: the training set's samples, manifest and images, cut below the input's
    first row and resized to the network's input."""
    samples, manifest, images = load_images(system, folder, progress)
    if len(samples) < 8:
        raise ExplorerError(f"{folder} holds {len(samples)} samples; training needs more")
    width, height = int(config["input"]["width"]), int(config["input"]["height"])
    top = int(config["input"].get("top", 0))
    return samples, manifest, infer.resize_batch(images[:, top:], width, height)


@dataclass(frozen=True)
class Targets:
    """What a network head learns from (step 2): a target per image, the loss, the
    mirror augmentation (None: off), the validation metric, and what ``SYSTEM.json``
    records of the targets."""

    values: np.ndarray
    loss_fn: Any
    flip_fn: Any
    metric_fn: Any
    meta: dict[str, Any]


def _lane_targets(config: Mapping[str, Any], scene: Any, samples: Any) -> Targets:
    """Lane-marking masks projected from the road geometry (``labels``), for a head of
    lane logits."""
    from explorer.perception import labels

    tc = config["train"]
    width, height = int(config["input"]["width"]), int(config["input"]["height"])
    masks = labels.lane_masks(
        scene,
        samples.states(),
        samples.env,
        (height, width),
        top=int(config["input"].get("top", 0)),
        far=float(config["labels"]["far"]),
        supersample=int(config["labels"]["supersample"]),
    )
    return Targets(masks, _lane_loss(float(tc["pos_weight"])),
                   _flip_lane if tc.get("flip") else None, _iou, {})


def _percept_targets(config: Mapping[str, Any], scene: Any, samples: Any) -> Targets:
    """The ground truth (d*, psi*) divided by its spread, for a head of percepts."""
    tc = config["train"]
    z = samples.ground_truth()
    mean = np.zeros(2)
    scale = np.maximum(z.std(axis=0), 1e-6)

    def metric_fn(out: np.ndarray, y: np.ndarray) -> dict[str, float]:
        err = (out - y) * scale
        return {
            "d_rmse": round(float(np.sqrt((err[:, 0] ** 2).mean())), 4),
            "psi_rmse": round(float(np.sqrt((err[:, 1] ** 2).mean())), 4),
        }

    return Targets(((z - mean) / scale).astype(np.float32),
                   _regression_loss(str(tc.get("loss", "smooth_l1"))),
                   _flip_crop if tc.get("flip") else None, metric_fn,
                   {"targets": {"mean": mean.tolist(), "scale": scale.tolist(),
                                "names": ["d", "psi"]}})


# The targets of each network head (``infer.ARCHITECTURE_HEADS`` of the model kind).
TARGETS = {"lane_logits": _lane_targets, "percepts": _percept_targets}


def _split_and_fit(config: Mapping[str, Any], small: np.ndarray, targets: Targets,
                   progress: bool) -> tuple[Any, dict[str, Any], dict[str, int]]:
    """Step 3: a seeded validation split, the network, and its training (``_fit``).

    Returns (model, history, {"train": n, "val": n})."""
    seed = int(config["seed"])
    tc = config["train"]
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))
    n_val = round(float(tc.get("val_fraction", 0.0)) * len(small))
    perm = rng.permutation(len(small))
    val_idx, train_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    model = infer.build_model(config["model"])
    history = _fit(
        model,
        small[train_idx],
        targets.values[train_idx],
        small[val_idx],
        targets.values[val_idx],
        targets.loss_fn,
        tc,
        seed,
        progress,
        targets.flip_fn,
        targets.metric_fn,
    )
    return model, history, {"train": len(train_idx), "val": len(val_idx)}


def _save_weights(model: Any, config: dict[str, Any], head: str, scene: Any,
                  target_meta: dict[str, Any], data: dict[str, Any], history: dict[str, Any],
                  command: str | None, out_dir: Path) -> dict[str, Any]:
    """Step 4: ``NAME.pt`` (the state_dict) and ``NAME.json`` (what made it); returns the
    description."""
    import torch

    name = config["system"]  # the shipped CNN's: NAME.pt, NAME.json
    pt = out_dir / f"{name}.pt"
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    torch.save(state, pt)
    spec = scene.spec.camera
    meta = dict(target_meta)
    meta.update(
        {
            "schema": infer.WEIGHTS_SCHEMA,
            "system": name,
            "weights_file": pt.name,
            "sha256": infer.file_sha256(pt),
            "parameters": int(sum(p.numel() for p in model.parameters())),
            "model": config["model"],
            "input": config["input"],
            "camera": {
                "width": spec.width,
                "height": spec.height,
                "hfov_deg": spec.hfov_deg,
                "mount_height": spec.mount_height,
                "forward": spec.forward,
                "lateral": spec.lateral,
                "pitch_deg": spec.pitch_deg,
                "supersample": scene.spec.render.get("supersample"),
            },
            "scene_hash": scene.spec.hash,
            "geometry": _geometry(config) if head == "lane_logits" else None,
            "config": config,
            "seed": int(config["seed"]),
            "threads": int(config.get("threads", 2)),
            "data": data,
            "command": command,
            "history": {
                "epoch": history["epoch"],
                "val_loss": history["val_loss"],
                "val_metric": history["val_metric"],
                "seconds": history["seconds"],
            },
            "versions": _versions(),
        }
    )
    if meta["geometry"] is None:
        meta.pop("geometry")
    _write_json(out_dir / f"{name}.json", meta)
    return meta


def _evaluate(pipe: Any, system: str, meta: dict[str, Any], test_dir: Path,
              history: dict[str, Any], timings: dict[str, float], started: float,
              out_dir: Path, report_dir: Path, progress: bool) -> None:
    """Step 5: the held-out evaluation of the trained ``pipe`` on ``test_dir``, written
    into ``NAME.json`` (``meta``) and ``NAME_report.json``, and the report's pictures.
    ``started``: when the step began (loading the weights and rendering the test set
    count to it)."""
    name = meta["system"]
    test_samples, test_manifest, test_images = load_images(system, test_dir, progress)
    z, flags = pipe.perceive(test_images)
    stats = infer.error_stats(z, test_samples.ground_truth(), flags, test_samples.env)
    timings["evaluate_s"] = time.perf_counter() - started
    timings["total_s"] = sum(v for k, v in timings.items())
    meta["evaluation"] = {
        "test_folder": str(test_dir),
        "samples": len(test_samples),
        "content_hash": test_manifest.get("content_hash"),
        "per_env": stats,
    }
    meta["timings"] = {k: round(v, 1) for k, v in timings.items()}
    _write_json(out_dir / f"{name}.json", meta)
    report = {
        "system": name,
        "weights": str(out_dir / meta["weights_file"]),
        "per_env": stats,
        "timings": meta["timings"],
        "history": history,
        "config": meta["config"],
    }
    _write_json(out_dir / f"{name}_report.json", report)
    plot_history(
        history,
        report_dir / f"perception_{name}_loss.png",
        title=f"{name}: {meta['model']['kind']} training",
    )
    write_figures(pipe, test_samples, test_images, z, flags, report_dir)
    if progress:
        print(format_stats(stats))


def write_figures(
    pipe: Any, samples: Any, images: np.ndarray, z: np.ndarray, flags: np.ndarray, folder: Path
) -> None:
    """``perception_NAME_examples.png`` (images with percepts) and
    ``perception_NAME_scatter.png`` (z against z*); NAME: the shipped CNN's."""
    from explorer.perception import figures

    system = pipe.meta["system"]
    envs = samples.env
    # a few images per environment value, drawn at random (seeded) from the test set
    rng = np.random.default_rng(0)
    pick: list[int] = []
    for env in sorted(set(envs.tolist())):
        idx = np.nonzero(envs == env)[0]
        pick.extend(rng.choice(idx, size=min(2, len(idx)), replace=False).tolist())
    pick = sorted(int(k) for k in pick)
    states = samples.states()
    title = f"{system}: held-out test images ({pipe.meta['model']['kind']})"
    if infer.ARCHITECTURE_HEADS[pipe.meta["model"]["kind"]] == "lane_logits":
        figures.lane_examples(
            pipe,
            images[pick],
            states[pick],
            envs[pick].tolist(),
            folder / f"perception_{system}_examples.png",
            columns=4,
            title=title,
        )
    else:
        figures.crop_examples(
            pipe,
            images[pick],
            states[pick],
            envs[pick].tolist(),
            folder / f"perception_{system}_examples.png",
            columns=5,
            title=title,
        )
    figures.error_scatter(
        z,
        samples.ground_truth(),
        flags,
        envs.tolist(),
        folder / f"perception_{system}_scatter.png",
        title=f"{system}: z against z*",
    )


def _geometry(config: Mapping[str, Any]) -> dict[str, Any]:
    """The lane geometry options, every one spelled out (later default changes do not
    change what shipped weights do)."""
    from explorer.perception.lane_geometry import GeometryConfig

    return GeometryConfig.from_json(config.get("geometry")).to_json()


def _folder(system: str, split: str, section: Mapping[str, Any]) -> str:
    """A dataset folder name that changes with the dataset's configuration."""
    env = str(section.get("env") or "all").replace("=", "-").replace(",", "_").replace("|", "+")
    return f"{system}-{split}-{section['partition']}-{section['per_cell']}-s{section['seed']}-{env}"


def format_stats(stats: Mapping[str, Mapping[str, float]]) -> str:
    """A plain-text table of ``error_stats``."""
    header = (
        f"{'environment':28s} {'n':>5s} {'flag%':>6s} {'d mean':>8s} {'d std':>7s} "
        f"{'psi mean':>9s} {'psi std':>8s}   (m, rad)"
    )
    lines = [header]
    for env, s in stats.items():
        lines.append(
            f"{env:28s} {s['n']:5d} {100 * s['flagged_rate']:6.1f} "
            f"{s['d_mean']:8.3f} {s['d_std']:7.3f} {s['psi_mean']:9.4f} "
            f"{s['psi_std']:8.4f}"
        )
    return "\n".join(lines)


def plot_history(history: Mapping[str, Any], path: str | Path, title: str = "") -> None:
    """Loss curve PNG: training loss per step (and its running mean), validation per epoch."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    steps = np.asarray(history["step_loss"], dtype=float)
    per_epoch = max(1, len(steps) // max(len(history["epoch"]), 1))
    with plt.ioff():
        fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=100)
        ax.plot(
            np.arange(1, len(steps) + 1) / per_epoch,
            steps,
            lw=0.5,
            alpha=0.35,
            color="C0",
            label="train (batch)",
        )
        if len(steps) >= 10:
            k = max(5, per_epoch // 4)
            run = np.convolve(steps, np.ones(k) / k, mode="valid")
            ax.plot(
                (np.arange(len(run)) + k) / per_epoch,
                run,
                color="C0",
                lw=1.5,
                label="train (running mean)",
            )
        ax.plot(history["epoch"], history["val_loss"], "o-", color="C3", label="validation")
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        ax.set_title(title)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


def _write_json(path: Path, obj: Any) -> None:
    from explorer.samples import write_json

    write_json(path, _clean(obj))


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN -> None, numpy scalars -> Python."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def _versions() -> dict[str, str]:
    import cv2
    import torch

    from explorer import __version__

    return {
        "explorer": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }
