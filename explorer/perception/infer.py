"""Perception pipelines: camera images -> percepts z = (d, psi) and flags.

    >>> from explorer.perception import load_pipeline
    >>> pipe = load_pipeline("gem")               # the shipped weights
    >>> z, flags = pipe.perceive(images)          # images: (N, H, W, 3) uint8, the camera's size
    >>> z.shape, flags.shape                      # (N, 2) float64 [d, psi], (N,) int32

* ``gem``: ``LanePipeline``, the LaneNet-style segmentation CNN (``lanenet.LaneNet``) on
  the image resized to the network input, then the lane geometry (``lane_geometry``):
  ground projection with the scene's camera model, grouping, degree-1 line fits of the ego
  lane's boundaries -> (d, psi). A sample whose ego lane is not found is flagged
  (``flag = 1``) and its percept is NaN.
* ``agbot``: ``CropPipeline``, a ResNet-18-style CNN (``resnet.ResNet18``) regressing the
  normalised (d, psi) directly (CropFollow regresses heading and lateral position). It never
  flags, except ``flag = 2`` for a non-finite output.

A pipeline is built from a weights file (a ``state_dict``, loaded with
``torch.load(..., weights_only=True)``) and its JSON description (model shape, input size,
normalisation, geometry options, how it was trained). ``load_pipeline`` finds the shipped
pair in ``explorer/weights/``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError
from explorer.perception import lane_geometry as geo
from explorer.perception._chunks import ChunkStore
from explorer.perception.network import PIXEL_MEAN, InputSpec, TorchNetwork, resize_batch

WEIGHTS_SCHEMA = "explorer.weights/1"
FLAG_OK = 0
FLAG_NO_LANE = 1
FLAG_ERROR = 2


def weights_dir() -> Path:
    """The folder of the shipped weights (``explorer/weights``)."""
    return Path(__file__).resolve().parents[1] / "weights"


def check_images(images: Any, height: int, width: int) -> np.ndarray:
    """``images`` as a ``(N, height, width, 3)`` uint8 array, or a clear ``ExplorerError``.

    A single image ``(height, width, 3)`` becomes a batch of one.
    """
    if not isinstance(images, np.ndarray):
        if (
            isinstance(images, (list, tuple))
            and images
            and all(isinstance(im, np.ndarray) for im in images)
        ):
            shapes = {im.shape for im in images}
            if len(shapes) != 1:
                raise ExplorerError(f"images of different sizes in one batch: {sorted(shapes)}")
            images = np.stack(images)
        else:
            raise ExplorerError(
                f"images must be a numpy uint8 array (N, {height}, {width}, 3), "
                f"not {type(images).__name__}"
            )
    if images.dtype != np.uint8:
        raise ExplorerError(
            f"images must be uint8 RGB (0..255), not {images.dtype}; convert floats in [0, 1] "
            "with (255 * images).round().astype(np.uint8)"
        )
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ExplorerError(
            f"images must have shape (N, {height}, {width}, 3) (RGB), not {images.shape}"
        )
    if images.shape[1:3] != (height, width):
        raise ExplorerError(
            f"images are {images.shape[2]}x{images.shape[1]} (width x height) but this "
            f"pipeline expects the scene camera's {width}x{height}"
        )
    return images


def to_tensor(images: np.ndarray):
    """``(N, h, w, 3)`` uint8 -> ``(N, 3, h, w)`` float32 tensor in [-0.5, 0.5]."""
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    return x.float().div_(255.0).sub_(PIXEL_MEAN).contiguous()


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ---------------------------------------------------------------------- pipelines
class _Pipeline:
    """Camera images -> network (``network.InputSpec`` in, one array out) -> percepts.

    ``model`` is a torch module (the shipped CNNs, TorchScript) or any callable from the
    float32 input batch to an array (``network.OnnxNetwork``).
    """

    system: str = ""

    def __init__(
        self, model: Any, meta: dict[str, Any], *, camera_spec: Any = None,
        threads: int | None = 2, system: str | None = None,
    ) -> None:
        self.system = system or self.system
        self.network = model if callable(model) and not hasattr(model, "eval") else \
            TorchNetwork(model, threads)
        self.model = getattr(self.network, "module", self.network)
        self.meta = meta
        self.input = InputSpec.from_json(meta.get("input"), "the model description")
        self.input_width, self.input_height = self.input.width, self.input.height
        self.top = self.input.top  # first camera row of the region of interest
        cam = meta.get("camera") or {}
        if camera_spec is None:
            from explorer.scene import load_spec

            scene = load_spec(self.system)
            camera_spec = scene.camera
            if "supersample" in cam and cam["supersample"] != scene.render.get("supersample"):
                raise ExplorerError(
                    f"{self.system} weights were trained on images with render.supersample "
                    f"{cam['supersample']}, the scene ({scene.path}) renders with "
                    f"{scene.render.get('supersample')}"
                )
        self.camera_spec = camera_spec
        if cam and (int(cam["width"]), int(cam["height"])) != (
            camera_spec.width,
            camera_spec.height,
        ):
            raise ExplorerError(
                f"{self.system} weights were trained for {cam['width']}x{cam['height']} camera "
                f"images, the scene's camera is {camera_spec.width}x{camera_spec.height}"
            )
        self.image_width, self.image_height = camera_spec.width, camera_spec.height
        self.threads = threads

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """The image shape ``perceive`` takes: ``(H, W, 3)`` of the scene's camera."""
        return (self.image_height, self.image_width, 3)

    def prepare(self, images: Any) -> np.ndarray:
        """Checked network inputs ``(N, h, w, 3)`` uint8: rows ``top`` and below, resized."""
        images = check_images(images, self.image_height, self.image_width)
        return resize_batch(images[:, self.top :], self.input_width, self.input_height)

    def _forward(self, images: Any, batch_size: int) -> np.ndarray:
        images = check_images(images, self.image_height, self.image_width)
        outs = [self.network(self.input.prepare(images[k : k + batch_size]))
                for k in range(0, len(images), batch_size)]
        if not outs:
            return np.zeros((0,), dtype=np.float32)
        return np.concatenate(outs)

    def perceive(self, images: Any, batch_size: int = 32) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class LanePipeline(_Pipeline):
    """LaneNet-style segmentation + lane geometry (GEM e2)."""

    system = "gem"

    def __init__(self, model: Any, meta: dict[str, Any], **kw: Any) -> None:
        super().__init__(model, meta, **kw)
        self.geometry = geo.GeometryConfig.from_json(meta.get("geometry"))
        self.projector = geo.GroundProjector.for_spec(self.camera_spec)

    def segment(self, images: Any, batch_size: int = 32) -> np.ndarray:
        """Marking probabilities ``(N, h, w)`` float32 at the network's input size."""
        logits = self._forward(images, batch_size)
        if logits.size == 0:
            return np.zeros((0, self.input_height, self.input_width), dtype=np.float32)
        if logits.ndim != 4 or logits.shape[1] != 1:
            raise ExplorerError(
                f"the lane network returns shape {logits.shape}; a lane_logits model returns "
                "(N, 1, h, w) marking logits"
            )
        return (1.0 / (1.0 + np.exp(-logits[:, 0]))).astype(np.float32)

    def fit(self, probabilities: np.ndarray) -> list[geo.LaneFit]:
        """The ego-lane fit of each probability map of ``segment``."""
        return [geo.fit_mask(p, self.projector, self.geometry, top=self.top) for p in probabilities]

    def perceive_detailed(
        self, images: Any, batch_size: int = 32
    ) -> tuple[np.ndarray, np.ndarray, list[geo.LaneFit], np.ndarray]:
        """``(z, flags, fits, probabilities)``: ``perceive`` plus the lines and masks."""
        prob = self.segment(images, batch_size)
        fits = self.fit(prob)
        z = np.array([[f.d, f.psi] for f in fits], dtype=np.float64).reshape(-1, 2)
        flags = np.array([f.flag for f in fits], dtype=np.int32)
        return z, flags, fits, prob

    def perceive(self, images: Any, batch_size: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """Percepts ``(N, 2)`` [d, psi] (NaN where flagged) and flags ``(N,)`` int32."""
        z, flags, _, _ = self.perceive_detailed(images, batch_size)
        return z, flags


class CropPipeline(_Pipeline):
    """ResNet-18-style regression of (d, psi) (AgBot, CropFollow)."""

    system = "agbot"

    def __init__(self, model: Any, meta: dict[str, Any], **kw: Any) -> None:
        super().__init__(model, meta, **kw)
        targets = meta.get("targets") or {"mean": [0.0, 0.0], "scale": [1.0, 1.0]}
        self.mean = np.asarray(targets["mean"], dtype=np.float64)
        self.scale = np.asarray(targets["scale"], dtype=np.float64)

    def perceive(self, images: Any, batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Percepts ``(N, 2)`` [d, psi] and flags ``(N,)`` (2 where the output is not finite)."""
        out = self._forward(images, batch_size)
        if out.size == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.int32)
        if out.ndim != 2 or out.shape[1] != 2:
            raise ExplorerError(
                f"the network returns shape {out.shape}; a percepts model returns (N, 2) "
                "(d, psi)"
            )
        z = out.astype(np.float64) * self.scale + self.mean
        bad = ~np.isfinite(z).all(axis=1)
        z[bad] = np.nan
        return z, np.where(bad, FLAG_ERROR, FLAG_OK).astype(np.int32)


# what a network's output is -> the pipeline that turns it into percepts
HEADS = {"lane_logits": LanePipeline, "percepts": CropPipeline}
ARCHITECTURE_HEADS = {"lanenet": "lane_logits", "resnet18": "percepts"}


def build_model(model_meta: dict[str, Any]):
    """The (untrained) network described by a weights JSON's ``model`` entry."""
    kind = model_meta.get("kind")
    if kind == "lanenet":
        from explorer.perception.lanenet import LaneNet

        return LaneNet(
            widths=tuple(model_meta["widths"]),
            dilations=tuple(model_meta.get("dilations", (2, 4, 8))),
            head=int(model_meta.get("head", 0)) or None,
        )
    if kind == "resnet18":
        from explorer.perception.resnet import ResNet18

        return ResNet18(
            widths=tuple(model_meta["widths"]),
            outputs=int(model_meta.get("outputs", 2)),
            blocks=tuple(model_meta.get("blocks", (2, 2, 2, 2))),
        )
    raise ExplorerError(f"unknown model kind {kind!r} in the weights description")


def weights_paths(system: str, weights: str | Path | None = None) -> tuple[Path, Path]:
    """``(state_dict file, JSON file)`` for ``system``: shipped, a folder, or a ``.pt`` file."""
    if weights is None:
        base = weights_dir() / system
    else:
        p = Path(weights)
        base = p / system if p.is_dir() else p.with_suffix("")
    pt, js = base.with_suffix(".pt"), base.with_suffix(".json")
    for path in (pt, js):
        if not path.is_file():
            where = "the shipped weights" if weights is None else str(weights)
            raise ExplorerError(
                f"no {path.name} for {system} in {where} ({path}); train it with "
                f"`explorer train {system}`"
            )
    return pt, js


def read_meta(path: str | Path) -> dict[str, Any]:
    try:
        meta = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise ExplorerError(f"weights description {path} is unreadable: {error}") from None
    if meta.get("schema") != WEIGHTS_SCHEMA:
        raise ExplorerError(f'{path}: expected "schema": "{WEIGHTS_SCHEMA}"')
    return meta


def load_pipeline(
    system: str, weights: str | Path | None = None, *, threads: int | None = 2, verify: bool = True
) -> LanePipeline | CropPipeline:
    """The shipped CNN of ``system`` (a spec; its ``System.perception`` names the weights:
    "gem" or "agbot"), rendering with the system's scene.

    Args:
        weights: ``None`` for the shipped weights, a folder holding ``NAME.pt`` and
            ``NAME.json`` (NAME: the shipped weights' name), or the path of a ``.pt`` file
            (its ``.json`` beside it).
        threads: torch threads for inference (``None``: leave torch's setting).
        verify: check the state_dict's sha256 against its JSON.
    """
    import torch

    from explorer.perception.models import DEFAULT_MODEL, shipped_weights
    from explorer.systems import get_system, require_scene

    definition = get_system(str(system).strip())
    name = shipped_weights(str(system).strip())
    if name is None:
        raise ExplorerError(f"no shipped perception model for {definition.name!r}; known: "
                            f"{', '.join(DEFAULT_MODEL)}; pass your own with --model SPEC")
    pt, js = weights_paths(name, weights)
    meta = read_meta(js)
    if meta.get("system") != name:
        raise ExplorerError(f"{js} describes weights of {meta.get('system')!r}, not {name!r}")
    if verify and meta.get("sha256") and meta["sha256"] != file_sha256(pt):
        raise ExplorerError(f"{pt} does not match the sha256 in {js} (corrupt or replaced)")
    model = build_model(meta["model"])
    try:
        state = torch.load(pt, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except (RuntimeError, OSError, ValueError) as error:
        raise ExplorerError(f"cannot load {pt} into the described model: {error}") from None
    head = ARCHITECTURE_HEADS[meta["model"]["kind"]]
    scene = require_scene(definition, "the shipped CNN")
    return HEADS[head](model, meta, threads=threads, system=scene)


def render_and_perceive(job: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Render a chunk of samples from their records and perceive them (runs in a worker).

    ``job``: ``system``, ``model`` (the SPEC, None: the system's default), ``model_config``,
    ``weights`` (None: shipped), ``image_size``, ``batch_size``, and the records as
    :func:`render_images` takes them. Returns ``(z (n, 2), flags (n,))``. The model is
    loaded once per worker process, with one thread (the workers share the cores; one
    thread also keeps the percepts independent of the worker count).
    """
    from explorer.perception.models import cached_model

    model = cached_model(job["system"], job.get("model"), job["weights"],
                         job.get("model_config"), threads=1)
    return model.perceive(render_images(job), batch_size=job["batch_size"])


def render_images(job: dict[str, Any]) -> np.ndarray:
    """The camera images ``(n, H, W, 3)`` of a chunk of sample records: ``job``'s
    ``system``, ``image_size``, ``states`` (n, 3), ``env`` (n,), ``seed`` (n,) and, where
    the records set the lighting jitter's draws themselves, ``jitter`` (n, 3)
    (``Scene.render``)."""
    from explorer.scene import load_scene
    from explorer.systems import get_system

    size = job["image_size"]
    scene = load_scene(get_system(job["system"]).scene, tuple(size) if size else None)
    spec = scene.camera_spec()
    states, envs, seeds, jitter = job["states"], job["env"], job["seed"], job.get("jitter")
    images = np.empty((len(states), spec.height, spec.width, 3), dtype=np.uint8)
    for k in range(len(states)):
        images[k] = scene.render(tuple(states[k]), str(envs[k]), int(seeds[k]),
                                 jitter=None if jitter is None else jitter[k])
    return images


def error_stats(
    z: npt.ArrayLike, z_true: npt.ArrayLike, flags: npt.ArrayLike, envs: npt.ArrayLike
) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of the d and psi errors (z - z*, unflagged samples) and
    the flagged rate, per environment value and over all (``"all"``)."""
    z, z_true = np.asarray(z, float).reshape(-1, 2), np.asarray(z_true, float).reshape(-1, 2)
    flags, envs = np.asarray(flags).reshape(-1), np.asarray(envs).astype(str).reshape(-1)
    out: dict[str, dict[str, float]] = {}
    for label in sorted(set(envs.tolist())) + ["all"]:
        m = np.ones(len(envs), bool) if label == "all" else envs == label
        ok = m & (flags == 0) & np.isfinite(z).all(axis=1)
        err = z[ok] - z_true[ok]
        row: dict[str, float] = {
            "n": int(m.sum()),
            "flagged_rate": float((m & (flags != 0)).sum() / max(int(m.sum()), 1)),
        }
        for col, name in enumerate(("d", "psi")):
            e = err[:, col]
            empty = len(e) == 0
            row[f"{name}_mean"] = math.nan if empty else float(e.mean())
            row[f"{name}_std"] = math.nan if empty else float(e.std())
            row[f"{name}_mae"] = math.nan if empty else float(np.abs(e).mean())
        out[label] = row
    return out


def perception_manifest(system: str, model: Any) -> dict[str, Any]:
    """What perceived a samples table, for its manifest's "perception": the system, the
    model's record, its flags' meanings."""
    return {
        "system": system,
        "model": model.record,
        "weights_sha256": model.record["sha256"],  # the name readers before "model" use
        "flags": {str(k): v for k, v in sorted(model.flag_reasons.items())},
    }


def perceive_dataset(
    system: str,
    data: str | Path,
    out: str | Path,
    *,
    model: str | None = None,
    model_config: Any = None,
    weights: str | Path | None = None,
    batch_size: int = 32,
    chunk: int = 128,
    threads: int | None = 2,
    jobs: int = 1,
    scheduler: Any = None,
    progress: bool = True,
) -> dict[str, Any]:
    """``explorer perceive``: the samples table of ``data`` with z and flags filled in.

    Images come from the folder when it stores them, else each sample is re-rendered from
    its record (state, environment, seed) and perceived in the same worker, ``chunk``
    samples a job, over ``explorer.executor.get_executor(jobs, scheduler)``: rendering is
    the cost, so it is spread over the workers (each runs torch on one thread). Writes
    ``out`` with ``explorer.samples.write_samples``; returns its manifest.

    Resumable: every finished chunk (a cell, for stored images) is written at once under
    ``out`` (``explorer.perception._chunks``); a run killed midway and started again with
    the same inputs recomputes only the chunks that were not finished, and gives the same
    table, byte for byte.
    """
    from tqdm.auto import tqdm

    from explorer.samples import read_samples, write_samples
    from explorer.systems import get_system

    data, out = Path(data), Path(out)
    samples, manifest = read_samples(data)
    name = get_system(system).name
    if manifest.get("system") not in (None, name):
        raise ExplorerError(f"{data} holds {manifest.get('system')} samples, not {name}")
    from explorer.perception.check import check_model
    from explorer.perception.models import load_model

    pipe = load_model(system, model, weights=weights, config=model_config, threads=threads)
    size = manifest.get("image_size")
    check_model(pipe, system, image_size=tuple(size) if size else None)  # before the long run
    n = len(samples)
    z = np.full((n, 2), np.nan)
    flags = np.zeros(n, dtype=np.int32)
    stored = bool(manifest.get("images"))
    if stored:  # stored images: cell by cell (one cell's images in memory at a time)
        parts = [np.nonzero(samples.cell == key)[0]
                 for key in dict.fromkeys(samples.cell.tolist())]
    else:
        # re-render from the records, in environment order (few worlds per worker). The
        # chunks and their batches do not depend on the number of workers, so neither do
        # the percepts.
        order = np.argsort(samples.env, kind="stable")
        step = max(1, int(chunk))
        parts = [order[k : k + step] for k in range(0, n, step)]
    store = ChunkStore(out, {
        "system": name, "model": pipe.record, "source_hash": manifest.get("content_hash"),
        "image_size": size, "batch_size": int(batch_size), "stored_images": stored,
        "chunk": None if stored else max(1, int(chunk)),
    })
    todo = []
    for k, idx in enumerate(parts):  # chunks a killed run finished are read back
        done = store.load(k, idx)
        if done is None:
            todo.append(k)
        else:
            z[idx], flags[idx] = done
    bar = tqdm(total=n, initial=n - sum(len(parts[k]) for k in todo),
               desc=f"perceive {name}", unit="img", disable=not progress)

    def finished(k: int, zk: np.ndarray, fk: np.ndarray) -> None:
        idx = parts[k]
        z[idx], flags[idx] = zk, fk
        store.save(k, idx, zk, fk)
        bar.update(len(idx))

    if stored:
        from explorer.data import load_cell_images

        for k in todo:
            key = str(samples.cell[parts[k][0]])
            images = load_cell_images(data, key)
            if len(images) != len(parts[k]):
                raise ExplorerError(
                    f"{data}: cell {key} stores {len(images)} images for {len(parts[k])} samples"
                )
            finished(k, *pipe.perceive(images, batch_size=batch_size))
    elif todo:
        from explorer.executor import get_executor

        states = samples.states()
        work = [
            {"system": system, "model": model, "model_config": model_config,
             "weights": None if weights is None else str(weights),
             "image_size": manifest.get("image_size"), "batch_size": int(batch_size),
             "states": states[parts[k]], "env": samples.env[parts[k]].astype(str),
             "seed": samples.seed[parts[k]].astype(np.int64)}
            for k in todo
        ]
        with get_executor(jobs, scheduler) as executor:
            for j, (zk, fk) in executor.as_completed(render_and_perceive, work):
                finished(todo[j], zk, fk)
    bar.close()
    result = samples.with_percepts(z[:, 0], z[:, 1], flags)
    new_manifest = dict(manifest)
    for key in ("schema", "status", "content_hash", "counts", "columns"):
        new_manifest.pop(key, None)
    new_manifest["perception"] = {
        **perception_manifest(name, pipe),
        "source": str(data),
        "source_hash": manifest.get("content_hash"),
    }
    if out.resolve() != data.resolve():
        new_manifest["images"] = None  # the output folder holds the table only
        new_manifest["images_from"] = str(data)
    written = write_samples(out, result, new_manifest)
    store.clear()  # the table holds every chunk now
    return written
