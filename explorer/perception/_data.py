"""Datasets for training and evaluation: made by the data generator, read with their images.

``generate`` asks ``explorer.data`` (the ``explorer data`` command's module) for a dataset;
``load`` reads a dataset folder's samples table and its images, re-rendering (from each
record's state, environment and seed, ``explorer.scene.render_sample``) the images a folder
does not store (test sets keep none).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError


def generate(
    system: str,
    section: Mapping[str, Any],
    split: str,
    folder: Path,
    *,
    jobs: int = 1,
    progress: bool = True,
) -> Path:
    """Render the dataset of a configuration section (``partition, per_cell, seed, env``)
    into ``folder`` with the data generator (``explorer.data.generate``, the code of
    ``explorer data``); a complete dataset of the same configuration there is reused, an
    interrupted one resumed. Training sets store their images, test sets do not."""
    from explorer.data import DataConfig
    from explorer.data import generate as data_generate

    config = DataConfig(
        system=system,
        partition=str(section["partition"]),
        per_cell=int(section["per_cell"]),
        split=split,
        seed=int(section["seed"]),
        env=section.get("env"),
        images=(split == "train"),
        thumbnails=0,
    )
    data_generate(config, folder, jobs=max(1, int(jobs)), progress=progress)
    return Path(folder)


def load(system: str, folder: Path, *, progress: bool = True) -> tuple[Any, dict, np.ndarray]:
    """``(samples, manifest, images (N, H, W, 3) uint8)`` of a dataset folder."""
    from explorer.samples import read_samples
    from explorer.systems import get_system

    folder = Path(folder)
    samples, manifest = read_samples(folder)
    name = get_system(system).name
    if manifest.get("system") not in (None, name):
        raise ExplorerError(f"{folder} holds {manifest.get('system')} samples, not {name}")
    images = _stored_images(folder, manifest, samples)
    if images is None:
        images = render_images(system, samples, manifest, progress=progress)
    return samples, manifest, images


def _stored_images(folder: Path, manifest: Mapping[str, Any], samples: Any) -> np.ndarray | None:
    """The images a dataset folder stores, in the table's row order (None: it stores none)."""
    from explorer.data import load_cell_images

    if not manifest.get("images"):
        return None
    spec = manifest.get("image_size") or (None, None)
    out: np.ndarray | None = None
    for key in dict.fromkeys(samples.cell.tolist()):
        rows = np.nonzero(samples.cell == key)[0]
        images = load_cell_images(folder, key)
        if len(images) != len(rows):
            raise ExplorerError(
                f"{folder}: cell {key} stores {len(images)} images for {len(rows)} samples"
            )
        if out is None:
            out = np.empty((len(samples),) + images.shape[1:], dtype=np.uint8)
        out[rows] = images
    if out is not None and spec[0] is not None and out.shape[1:3] != (spec[1], spec[0]):
        raise ExplorerError(f"{folder}: stored images are not the manifest's image_size")
    return out


def render_images(
    system: str, samples: Any, manifest: Mapping[str, Any] | None = None, *, progress: bool = True
) -> np.ndarray:
    """Re-render every sample's image from its record (in environment order)."""
    from tqdm.auto import tqdm

    from explorer.scene import load_scene
    from explorer.systems import get_system, require_scene

    size = (manifest or {}).get("image_size")
    scene = load_scene(require_scene(get_system(system), "rendering its samples"),
                       tuple(size) if size else None)
    spec = scene.camera_spec()
    images = np.zeros((len(samples), spec.height, spec.width, 3), dtype=np.uint8)
    states = samples.states()
    bar = tqdm(total=len(samples), desc="render", unit="img", disable=not progress, leave=False)
    for env in np.unique(samples.env):
        for k in np.nonzero(samples.env == env)[0]:
            images[k] = scene.render(states[k], str(env), int(samples.seed[k]))
            bar.update(1)
    bar.close()
    return images
