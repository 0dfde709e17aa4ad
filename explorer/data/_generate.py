"""Render and label a dataset: states uniform per cell, environments from the distribution.

A dataset folder (one system, one split, one configuration):

    manifest.json        configuration, its hash, status, counts, content hash, versions
    samples.npz          the samples table (explorer.samples), written when every cell is done
    cells/<key>.npz      one cell's rows; written last for its cell, so it marks the cell done
    images/<key>.npz     one cell's images (training sets by default): arrays ``data``
                         (uint8, the compressed RGB images one after another), ``offsets``
                         (int64, n + 1), ``shape`` (int64: H, W, 3) and ``codec``
                         (``"zstd-rgb8"``: Zstandard level 1 of the raw H x W x 3 bytes, or
                         ``"zlib-rgb8"`` where zstandard is missing); read them with
                         ``load_cell_images`` (lossless; about 0.4 ms per image to decode)
    thumbs/<key>.png     the cell's first few images at half size, side by side

Determinism: sample k of cell (i, j) gets the seed ``sample_seed(seed, split, (i, j), k)``
(numpy ``SeedSequence``); that seed draws the state (y, theta uniform in the cell, x
uniform in the system's ``x_range``) and the environment value, and the renderer draws the
lighting jitter from it. Cells do not share anything, so any number of workers writes the
same bytes, and ``rerender`` reproduces any image from its row.

Resuming: the manifest is written first; a re-run with the same configuration skips the
cells whose files are present and valid; every file is written atomically (temporary file,
then rename), and stray temporary files from a killed run are removed. Another
configuration in the folder is refused.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError
from explorer.partition import Cell, Partition, parse_shape, uniform_grid
from explorer.samples import (
    MANIFEST_FILE,
    SPLITS,
    Samples,
    SamplesError,
    atomic_write_bytes,
    concat,
    read_manifest,
    read_npz,
    read_samples,
    samples_from_arrays,
    write_json,
    write_npz,
    write_samples,
)
from explorer.scene import parse_selection

FORMAT = "explorer.dataset/1"
SPLIT_CODES = {"train": 0, "test": 1}
CODEC_LEVELS = {"zstd-rgb8": 1, "zlib-rgb8": 1}  # fast levels: the renderer stays the cost
THUMB_SCALE = 2


def image_codec() -> str:
    """``"zstd-rgb8"`` when the zstandard package is importable, else ``"zlib-rgb8"``.

    Zstandard level 1 compresses a 512x256 road image in about 1 ms (zlib level 1: 4 ms,
    a tenth of the rendering time) to about 200 KiB of 384, and decodes it in 0.4 ms.
    """
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return "zlib-rgb8"
    return "zstd-rgb8"


def _compressor(codec: str):
    if codec == "zstd-rgb8":
        import zstandard

        return zstandard.ZstdCompressor(level=CODEC_LEVELS[codec]).compress
    if codec == "zlib-rgb8":
        return lambda raw: zlib.compress(raw, CODEC_LEVELS[codec])
    raise ExplorerError(f"unknown image codec {codec!r}")


def _decompressor(codec: str):
    if codec == "zstd-rgb8":
        try:
            import zstandard
        except ImportError:
            raise ExplorerError(
                "these images are Zstandard-compressed; install the zstandard package"
            ) from None
        return zstandard.ZstdDecompressor().decompress
    if codec == "zlib-rgb8":
        return zlib.decompress
    raise ExplorerError(f"unknown image codec {codec!r}")


@dataclass(frozen=True)
class DataConfig:
    """Everything that decides a dataset's bytes.

    Args:
        system: its spec (``"gem"``, ``"agbot"``, ``FILE.py:build``...); it needs a scene.
        partition: uniform grid ``"NxM"`` over the system's domain (y cells x theta cells).
        per_cell: samples per cell (at least 1).
        split: ``"train"`` or ``"test"``.
        seed: base seed (a non-negative integer).
        env: environment filter, e.g. ``"road=2lane"`` (``None``: the full distribution).
        image_size: ``(width, height)``; ``None``: the scene's own size.
        images: store the images; ``None``: for training sets only.
        thumbnails: images per cell in the cell's thumbnail strip.
    """

    system: str
    partition: str
    per_cell: int = 300
    split: str = "train"
    seed: int = 0
    env: str | None = None
    image_size: tuple[int, int] | None = None
    images: bool | None = None
    thumbnails: int = 4

    def checked(self) -> DataConfig:
        """A normalised copy; raises ``ExplorerError`` for any bad value."""
        from explorer.scene import load_spec
        from explorer.systems import get_system, require_scene

        system = get_system(self.system)
        scene = require_scene(system, "explorer data")
        n_y, n_theta = parse_shape(self.partition)
        if isinstance(self.per_cell, bool) or int(self.per_cell) != self.per_cell:
            raise ExplorerError(f"--per-cell must be a whole number, not {self.per_cell!r}")
        if int(self.per_cell) < 1:
            raise ExplorerError(f"--per-cell must be at least 1, not {self.per_cell}")
        if self.split not in SPLITS:
            raise ExplorerError(f"unknown split {self.split!r}; choose {' or '.join(SPLITS)}")
        if int(self.seed) != self.seed or int(self.seed) < 0 or int(self.seed) >= 2**63:
            raise ExplorerError(f"--seed must be an integer in [0, 2^63), not {self.seed!r}")
        if int(self.thumbnails) < 0:
            raise ExplorerError(f"thumbnails must be >= 0, not {self.thumbnails}")
        spec = load_spec(scene)
        selection = parse_selection(self.env)
        spec.space.restrict(selection)  # unknown names or values raise here
        env = None
        if selection:
            order = [n for n in spec.space.names if n in selection]
            env = ",".join(f"{n}={'|'.join(selection[n])}" for n in order)
        size = None
        if self.image_size is not None:
            w, h = (int(v) for v in self.image_size)
            spec.camera.resized(w, h)  # range check
            size = (w, h)
        images = (self.split == "train") if self.images is None else bool(self.images)
        return DataConfig(
            system.source or system.name,  # workers load it again from its source
            f"{n_y}x{n_theta}",
            int(self.per_cell),
            self.split,
            int(self.seed),
            env,
            size,
            images,
            int(self.thumbnails),
        )

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["image_size"] = list(self.image_size) if self.image_size else None
        return out


def sample_seed(seed: int, split: str, cell_index: Sequence[int], k: int) -> int:
    """The seed of sample ``k`` of a cell: 63 bits from ``SeedSequence``."""
    key = (SPLIT_CODES[split], len(cell_index), *(int(i) for i in cell_index), int(k))
    state = np.random.SeedSequence(int(seed), spawn_key=key).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def draw_sample(
    seed: int, cell: Cell, x_range: Sequence[float], space: Any
) -> tuple[float, float, float, str]:
    """(x, y, theta, env) of a sample from its seed: uniform in the cell and ``x_range``."""
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0,)))
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    y = float(rng.uniform(ylo, yhi))
    theta = float(rng.uniform(tlo, thi))
    x = float(rng.uniform(*x_range))
    return x, y, theta, space.sample(rng)


# ---------------------------------------------------------------------- one cell
def _cell_files(out: Path, key: str) -> dict[str, Path]:
    return {
        "rows": out / "cells" / f"{key}.npz",
        "images": out / "images" / f"{key}.npz",
        "thumbs": out / "thumbs" / f"{key}.png",
    }


def render_cell(job: Mapping[str, Any]) -> dict[str, Any]:
    """Render, label and write one cell (runs in a worker).

    Returns ``{"cell", "n", "seconds", "build_seconds", "cpu_seconds",
    "build_cpu_seconds"}``: the cell key, its sample count, the wall and CPU time the call
    took and the parts spent building worlds (first use in a process). Timings go to the
    caller only, never into the files.
    """
    import cv2

    from explorer.scene import load_scene
    from explorer.systems import get_system

    config = DataConfig(
        **{
            **job["config"],
            "image_size": tuple(job["config"]["image_size"])
            if job["config"]["image_size"]
            else None,
        }
    )
    cell = Cell(tuple(job["index"]), {k: tuple(v) for k, v in job["bounds"].items()})
    out = Path(job["out"])
    files = _cell_files(out, cell.key)
    system = get_system(config.system)
    scene = load_scene(system.scene, config.image_size)
    space = scene.space.restrict(config.env)
    n = config.per_cell
    rows: dict[str, list] = {c: [] for c in ("x", "y", "theta", "env", "seed")}
    blobs, thumbs = [], []
    codec = job["codec"]
    compress = _compressor(codec) if config.images else None
    start, cpu_start = time.perf_counter(), time.process_time()
    build, build_cpu, built = 0.0, 0.0, set()
    for k in range(n):
        seed = sample_seed(config.seed, config.split, cell.index, k)
        x, y, theta, env = draw_sample(seed, cell, system.x_range, space)
        for name, value in zip(("x", "y", "theta", "env", "seed"), (x, y, theta, env, seed)):
            rows[name].append(value)
        if not config.images and k >= config.thumbnails:
            # nothing of this image is kept: labels come from the state, and the perception
            # step renders it from the record (rendering is the cost; do it once)
            continue
        if env not in built:  # first use in this process builds the world: time it
            t, c = time.perf_counter(), time.process_time()
            scene.world(env)
            scene.sky(env)  # the sky image too (a ray per pixel), once per process
            build += time.perf_counter() - t
            build_cpu += time.process_time() - c
            built.add(env)
        image = scene.render((x, y, theta), env, seed)
        if config.images:
            blobs.append(compress(image.tobytes()))
        if k < config.thumbnails:
            h, w = image.shape[:2]
            thumbs.append(
                cv2.resize(
                    image, (w // THUMB_SCALE, h // THUMB_SCALE), interpolation=cv2.INTER_AREA
                )
            )
    states = np.stack([rows["x"], rows["y"], rows["theta"]], axis=1)
    truth = system.ground_truth(states)
    table = Samples.from_columns(
        split=config.split,
        cell=[cell.key] * n,
        x=rows["x"],
        y=rows["y"],
        theta=rows["theta"],
        env=rows["env"],
        d_true=truth[:, 0],
        psi_true=truth[:, 1],
        seed=rows["seed"],
    )
    if config.images:
        h, w = scene.camera_spec().height, scene.camera_spec().width
        offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(np.int64)
        write_npz(
            files["images"],
            {
                "data": np.frombuffer(b"".join(blobs), dtype=np.uint8),
                "offsets": offsets,
                "shape": np.array([h, w, 3], dtype=np.int64),
                "codec": np.array(codec),
            },
        )
    if thumbs:
        ok, png = cv2.imencode(".png", np.concatenate(thumbs, axis=1)[:, :, ::-1])
        if not ok:  # pragma: no cover
            raise ExplorerError(f"could not encode the thumbnails of cell {cell.key}")
        atomic_write_bytes(files["thumbs"], png.tobytes())
    write_npz(files["rows"], table.columns())  # last: marks the cell as done
    return {
        "cell": cell.key,
        "n": n,
        "seconds": time.perf_counter() - start,
        "build_seconds": build,
        "cpu_seconds": time.process_time() - cpu_start,
        "build_cpu_seconds": build_cpu,
    }


def _cell_done(out: Path, config: DataConfig, cell: Cell) -> bool:
    """Whether a cell's files are all present and valid (so a re-run may skip it)."""
    files = _cell_files(out, cell.key)
    try:
        rows = samples_from_arrays(read_npz(files["rows"]), str(files["rows"]))
        if len(rows) != config.per_cell or not (rows.cell == cell.key).all():
            return False
        if config.images:
            images = read_npz(files["images"])
            if (
                images["offsets"].shape != (config.per_cell + 1,)
                or int(images["offsets"][-1]) != images["data"].size
            ):
                return False
        if config.thumbnails and not files["thumbs"].is_file():
            return False
    except Exception:  # noqa: BLE001 - missing, truncated or foreign files: render the cell again
        return False
    return True


# ---------------------------------------------------------------------- the folder
@dataclass
class Dataset:
    """What ``generate`` made: the folder, its manifest and the rendering counts."""

    folder: Path
    manifest: dict[str, Any]
    rendered_cells: list[str] = field(default_factory=list)
    skipped_cells: list[str] = field(default_factory=list)
    timings: list[dict[str, Any]] = field(default_factory=list)  # render_cell's results

    def samples(self) -> Samples:
        return read_samples(self.folder)[0]


def _versions() -> dict[str, str]:
    from explorer import __version__
    from explorer.tools import import_pybullet

    import_pybullet()  # (the renderer that made the images), without its banner

    try:
        from importlib.metadata import version

        pb = version("pybullet")
    except Exception:  # noqa: BLE001  # pragma: no cover
        pb = "unknown"
    out = {
        "explorer": __version__,
        "numpy": np.__version__,
        "pybullet": pb,
        "zlib": zlib.ZLIB_VERSION,
    }
    try:
        import zstandard

        out["zstandard"] = zstandard.__version__
    except ImportError:
        pass
    return out


def plan(config: DataConfig) -> tuple[DataConfig, Partition, dict[str, Any]]:
    """Check a configuration; return it normalised, its partition and its manifest."""
    from explorer.scene import load_spec
    from explorer.systems import get_system, system_record

    config = config.checked()
    system = get_system(config.system)
    partition = uniform_grid(system.domain, config.partition)
    spec = load_spec(system.scene)
    camera = spec.camera.resized(*config.image_size) if config.image_size else spec.camera
    space = spec.space.restrict(config.env)
    codec = image_codec()
    identity = {
        "format": FORMAT,
        "codec": codec if config.images else None,
        "config": config.to_json(),
        "scene_hash": spec.hash,
        "versions": _versions(),
    }
    config_hash = hashlib.sha256(json.dumps(identity, sort_keys=True).encode("utf-8")).hexdigest()
    manifest = {
        "format": FORMAT,
        "status": "incomplete",
        "config": config.to_json(),
        "config_hash": f"sha256:{config_hash}",
        "system": system.name,
        "system_record": system_record(system),
        "split": config.split,
        "seed": config.seed,
        "partition": partition.to_json(),
        "cells": [c.key for c in partition.cells],
        "per_cell": config.per_cell,
        "env_filter": config.env,
        "environment": space.to_json(),
        "x_range": list(system.x_range),
        "image_size": [camera.width, camera.height],
        "camera": {k: getattr(camera, k) for k in camera.__dataclass_fields__},
        "images": (
            {"folder": "images", "format": codec, "level": CODEC_LEVELS[codec]}
            if config.images
            else None
        ),
        "thumbnails": (
            {"folder": "thumbs", "per_cell": config.thumbnails, "scale": 1 / THUMB_SCALE}
            if config.thumbnails
            else None
        ),
        "scene": {"spec": f"scenes/{system.scene}.json", "hash": spec.hash},
        "seeding": "sample_seed(seed, split, cell index, k) via numpy SeedSequence",
        "versions": identity["versions"],
    }
    return config, partition, manifest


def _differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    out = []
    for key in sorted(set(old.get("config", {})) | set(new["config"])):
        a, b = old.get("config", {}).get(key), new["config"].get(key)
        if a != b:
            out.append(f"{key}: {a!r} there, {b!r} asked")
    if old.get("scene", {}).get("hash") != new["scene"]["hash"]:
        out.append("the scene specification changed")
    if old.get("versions") != new["versions"]:
        out.append(f"versions {old.get('versions')} there, {new['versions']} here")
    return out or ["configuration hash differs"]


def _only_thumbnails_differ(old: Mapping[str, Any], new: Mapping[str, Any]) -> bool:
    """Whether two manifests describe the same samples and images, thumbnails aside.

    Thumbnails are a view of the data, not data: an interrupted folder made with other
    thumbnail settings is finished with the new ones (its cells stay valid).
    """
    def data_part(manifest: Mapping[str, Any]) -> list[Any]:
        config = {k: v for k, v in manifest.get("config", {}).items() if k != "thumbnails"}
        return [manifest.get("format"), config, manifest.get("images"),
                manifest.get("scene"), manifest.get("versions")]

    return data_part(old) == data_part(new)


def _prepare_folder(out: Path, manifest: dict[str, Any]) -> bool:
    """Create or check the folder; returns True when a complete dataset is already there."""
    if out.exists() and not out.is_dir():
        raise ExplorerError(f"--out {out} exists and is not a folder")
    if out.is_dir() and (out / MANIFEST_FILE).exists():
        old = read_manifest(out)
        if old.get("config_hash") != manifest["config_hash"] and not _only_thumbnails_differ(
            old, manifest
        ):
            raise ExplorerError(
                f"{out} holds another dataset configuration ("
                + "; ".join(_differences(old, manifest))
                + "); nothing was changed. Choose another --out, or delete that folder."
            )
        _remove_temporaries(out)
        if old.get("config_hash") != manifest["config_hash"]:  # thumbnails only: go on
            write_json(out / MANIFEST_FILE, manifest)
            return False
        if old.get("status") == "complete":
            try:
                read_samples(out)
                return True
            except SamplesError:
                pass  # finish it again below
        return False
    if out.is_dir() and any(out.iterdir()):
        raise ExplorerError(
            f"{out} is not empty and holds no {MANIFEST_FILE}: not a dataset folder; "
            "nothing was changed. Choose an empty or new --out."
        )
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / MANIFEST_FILE, manifest)
    return False


def _remove_temporaries(out: Path) -> None:
    """Delete temporary files left by a killed run (``.NAME.XXXX.tmp``, ours only)."""
    for folder in (out, out / "cells", out / "images", out / "thumbs"):
        if folder.is_dir():
            for path in folder.glob(".*.tmp"):
                path.unlink(missing_ok=True)


def generate(
    config: DataConfig,
    out: str | Path,
    *,
    jobs: int = 1,
    scheduler: Any = None,
    progress: bool = True,
) -> Dataset:
    """Render and label a dataset into ``out`` (resumes an interrupted run).

    Raises:
        ExplorerError: a bad configuration, or ``out`` holding something else.
    """
    from explorer.executor import get_executor

    config, partition, manifest = plan(config)
    codec = manifest["images"]["format"] if manifest["images"] else image_codec()
    out = Path(out)
    if _prepare_folder(out, manifest):
        return Dataset(out, read_manifest(out), [], [c.key for c in partition.cells])
    todo, skipped = [], []
    for cell in partition.cells:
        (skipped if _cell_done(out, config, cell) else todo).append(cell)
    jobs_list = [
        {
            "config": config.to_json(),
            "index": list(c.index),
            "codec": codec,
            "bounds": {k: list(v) for k, v in c.bounds.items()},
            "out": str(out),
        }
        for c in todo
    ]
    timings: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm  # notebook bars in Jupyter, text bars elsewhere

        bar = tqdm(
            total=len(partition.cells) * config.per_cell,
            initial=len(skipped) * config.per_cell,
            unit="img",
            desc=f"{config.system} {config.split}",
            dynamic_ncols=True,
        )
    try:
        if jobs_list:
            with get_executor(min(jobs, len(jobs_list)), scheduler) as executor:
                for _, result in executor.as_completed(render_cell, jobs_list):
                    timings.append(result)
                    if bar is not None:
                        bar.update(result["n"])
    finally:
        if bar is not None:
            bar.close()
    tables = [
        samples_from_arrays(read_npz(_cell_files(out, c.key)["rows"])) for c in partition.cells
    ]
    written = write_samples(out, concat(tables), manifest)
    return Dataset(out, written, [c.key for c in todo], [c.key for c in skipped], timings)


# ---------------------------------------------------------------------- reading back
def load_cell_images(folder: str | Path, cell: str) -> np.ndarray:
    """The stored images of one cell, ``(n, H, W, 3)`` uint8, in the cell's row order."""
    path = _cell_files(Path(folder), cell)["images"]
    if not path.is_file():
        raise ExplorerError(
            f"no stored images for cell {cell} in {folder} (test sets store none: "
            "re-render them with explorer.data.rerender)"
        )
    arrays = read_npz(path)
    data, offsets = arrays["data"], arrays["offsets"]
    shape = tuple(int(v) for v in arrays["shape"])
    codec = str(arrays["codec"].reshape(-1)[0]) if "codec" in arrays else "zlib-rgb8"
    decompress = _decompressor(codec)
    out = np.empty((len(offsets) - 1, *shape), dtype=np.uint8)
    for k in range(len(offsets) - 1):
        raw = decompress(data[offsets[k] : offsets[k + 1]].tobytes())
        out[k] = np.frombuffer(raw, dtype=np.uint8).reshape(shape)
    return out


def iter_images(
    folder: str | Path, samples: Samples | None = None
) -> Iterator[tuple[Samples, np.ndarray]]:
    """``(rows, images)`` cell by cell over a dataset's stored images.

    With ``samples`` (a table read from ``folder``, possibly a ``select``-ion) only those
    cells are read; the rows are the table's rows of that cell, in order.
    """
    table, _ = read_samples(folder)
    cells = list(dict.fromkeys(table.cell.tolist()))
    for key in cells:
        rows = table.select(cell=key)
        if samples is not None:
            wanted = samples.select(cell=key)
            if not len(wanted):
                continue
        images = load_cell_images(folder, key)
        if samples is not None:
            mask = np.isin(rows.seed, wanted.seed)
            yield rows.take(mask), images[mask]
        else:
            yield rows, images


def rerender(folder: str | Path, row: int | Mapping[str, Any]) -> np.ndarray:
    """Re-render the image of a sample of a dataset, exactly as it was made.

    Args:
        folder: the dataset folder (its manifest gives system and image size).
        row: a row index into its samples table, or a record (``Samples.row``).
    """
    from explorer.scene import render_sample

    manifest = read_manifest(folder)
    if isinstance(row, Mapping):
        record = row
    else:
        record = read_samples(folder)[0].row(int(row))
    size = tuple(manifest["image_size"]) if manifest.get("image_size") else None
    scene = manifest.get("scene", {}).get("spec")
    return render_sample(Path(scene).stem if scene else manifest["system"], record,
                         image_size=size)
