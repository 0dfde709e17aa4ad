"""The samples table: one row per labelled (and later perceived) camera image.

Columns:

    split     str      "train" or "test"
    cell      str      cell key of the partition the sample was drawn in, e.g. "3_4"
    x, y, theta float  the state (metres, radians)
    env       str      environment label, e.g. "road=2lane,light=day" (explorer.scene)
    d_true, psi_true   float  ground truth m*(x) = (d*, psi*)
    d, psi    float    the percept of the CNN; NaN until perception fills them
    seed      int64    the sample's own seed (re-renders the image exactly); -1 when unknown
    flag      int32    0 = ok; non-zero = perception failed on this image (see ``FLAGS``)

A dataset folder holds ``samples.npz`` (one array per column; strings are fixed-width
unicode; written with ``allow_pickle=False`` and read back the same way, never pickle) and
``manifest.json`` (configuration, content hash, counts, versions; ``system_record``, how to
load the samples' system again, from ``explorer.systems.system_record``). Both are written
atomically (temporary file, then ``os.replace``); the npz bytes depend only on the table, so
the same table always gives the same file.

    >>> from explorer.samples import Samples, read_samples, write_samples
    >>> table = Samples.from_columns(split="train", cell=["0_0"], x=[1.0], y=[0.1],
    ...                              theta=[0.0], env=["field=baby"], d_true=[-0.1],
    ...                              psi_true=[0.0])
    >>> write_samples("out/ds", table, {"system": "agbot"})
    >>> table, manifest = read_samples("out/ds")

This module depends on numpy only.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError

SCHEMA = "explorer.samples/1"
SPLITS = ("train", "test")
SAMPLES_FILE = "samples.npz"
MANIFEST_FILE = "manifest.json"
FLAGS = {0: "ok", 1: "no lane or row found", 2: "perception error"}

_FLOAT_COLUMNS = ("x", "y", "theta", "d_true", "psi_true", "d", "psi")
_STRING_COLUMNS = ("split", "cell", "env")
COLUMNS = (
    "split",
    "cell",
    "x",
    "y",
    "theta",
    "env",
    "d_true",
    "psi_true",
    "d",
    "psi",
    "seed",
    "flag",
)
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: identical tables give identical bytes


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _file_mode()  # what open() would give; mkstemp makes 0600 files


class SamplesError(ExplorerError, ValueError):
    """A samples table or dataset folder that is malformed, missing or corrupt."""


def _strings(values: Any, name: str, n: int | None) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim == 0:
        arr = np.full(n if n is not None else 1, arr.item())
    if arr.dtype.kind not in "UO" and arr.size:
        raise SamplesError(f"column {name!r} must hold strings, not {arr.dtype}")
    arr = arr.astype(str) if arr.size else np.zeros(0, dtype="<U1")
    width = max(1, max((len(s) for s in arr.tolist()), default=1))
    return np.ascontiguousarray(arr, dtype=f"<U{width}")


@dataclass(frozen=True, eq=False)
class Samples:
    """A samples table: one 1-D numpy array per column, all of the same length.

    Build it with ``from_columns`` (which fills defaults and checks everything) rather than
    the constructor. Tables are immutable; methods return new tables.
    """

    split: npt.NDArray[np.str_]
    cell: npt.NDArray[np.str_]
    x: npt.NDArray[np.float64]
    y: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    env: npt.NDArray[np.str_]
    d_true: npt.NDArray[np.float64]
    psi_true: npt.NDArray[np.float64]
    d: npt.NDArray[np.float64]
    psi: npt.NDArray[np.float64]
    seed: npt.NDArray[np.int64]
    flag: npt.NDArray[np.int32]

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_columns(cls, **columns: Any) -> Samples:
        """A checked table from column arrays (lists or arrays).

        Required: ``split, cell, x, y, theta, env, d_true, psi_true``. Optional: ``d, psi``
        (NaN), ``seed`` (-1), ``flag`` (0). A scalar ``split`` (e.g. ``"test"``) applies to
        every row.

        Raises:
            SamplesError: unknown or missing columns, wrong lengths or types, unknown splits,
                non-finite states or ground truths.
        """
        unknown = set(columns) - set(COLUMNS)
        if unknown:
            raise SamplesError(f"unknown sample columns {sorted(unknown)}; known: {COLUMNS}")
        required = ("split", "cell", "x", "y", "theta", "env", "d_true", "psi_true")
        missing = [c for c in required if c not in columns]
        if missing:
            raise SamplesError(f"missing sample columns {missing}")
        n = int(np.asarray(columns["x"]).shape[0]) if np.ndim(columns["x"]) else 1
        out: dict[str, np.ndarray] = {}
        for name in _FLOAT_COLUMNS:
            if name in columns:
                try:
                    out[name] = np.ascontiguousarray(columns[name], dtype=np.float64).reshape(-1)
                except (TypeError, ValueError) as error:
                    raise SamplesError(f"column {name!r} must be numeric: {error}") from None
            else:
                out[name] = np.full(n, np.nan)
        for name in _STRING_COLUMNS:
            out[name] = _strings(columns[name], name, n)
        out["seed"] = (
            np.ascontiguousarray(columns["seed"], dtype=np.int64).reshape(-1)
            if "seed" in columns
            else np.full(n, -1, dtype=np.int64)
        )
        out["flag"] = (
            np.ascontiguousarray(columns["flag"], dtype=np.int32).reshape(-1)
            if "flag" in columns
            else np.zeros(n, dtype=np.int32)
        )
        table = cls(**{name: out[name] for name in COLUMNS})
        table.validate()
        return table

    @classmethod
    def empty(cls) -> Samples:
        return cls.from_columns(
            split=[], cell=[], x=[], y=[], theta=[], env=[], d_true=[], psi_true=[]
        )

    def validate(self) -> None:
        """Check shapes, dtypes and values; raise ``SamplesError`` on the first problem."""
        n = len(self.x)
        for name in COLUMNS:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.ndim != 1:
                raise SamplesError(f"column {name!r} must be a 1-D array")
            if arr.shape[0] != n:
                raise SamplesError(f"column {name!r} has {arr.shape[0]} rows, column 'x' has {n}")
        for name in _FLOAT_COLUMNS:
            if getattr(self, name).dtype != np.float64:
                raise SamplesError(f"column {name!r} must be float64")
        for name in _STRING_COLUMNS:
            if getattr(self, name).dtype.kind != "U":
                raise SamplesError(f"column {name!r} must be a unicode string array")
        if self.seed.dtype != np.int64 or self.flag.dtype != np.int32:
            raise SamplesError("columns 'seed' and 'flag' must be int64 and int32")
        bad = sorted(set(self.split.tolist()) - set(SPLITS))
        if bad:
            raise SamplesError(f"unknown splits {bad}; known splits: {', '.join(SPLITS)}")
        for name in ("x", "y", "theta", "d_true", "psi_true"):
            if not np.isfinite(getattr(self, name)).all():
                raise SamplesError(f"column {name!r} holds NaN or infinite values")
        if (self.cell == "").any():
            raise SamplesError("column 'cell' holds empty cell keys")

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return int(self.x.shape[0])

    def columns(self) -> dict[str, np.ndarray]:
        """The columns as a dict of arrays (in ``COLUMNS`` order)."""
        return {name: getattr(self, name) for name in COLUMNS}

    def row(self, index: int) -> dict[str, Any]:
        """One sample as plain Python values (a *record*; enough to re-render its image)."""
        return {name: getattr(self, name)[index].item() for name in COLUMNS}

    def states(self) -> np.ndarray:
        """``(N, 3)`` array of [x, y, theta]."""
        return np.stack([self.x, self.y, self.theta], axis=1)

    def ground_truth(self) -> np.ndarray:
        """``(N, 2)`` array of [d_true, psi_true]."""
        return np.stack([self.d_true, self.psi_true], axis=1)

    def percepts(self) -> np.ndarray:
        """``(N, 2)`` array of [d, psi] (NaN where perception has not run)."""
        return np.stack([self.d, self.psi], axis=1)

    @property
    def has_percepts(self) -> bool:
        return len(self) > 0 and bool(np.isfinite(self.d).all() and np.isfinite(self.psi).all())

    def take(self, index: npt.ArrayLike) -> Samples:
        """Rows by integer index or boolean mask."""
        index = np.asarray(index)
        return Samples.from_columns(**{n: a[index] for n, a in self.columns().items()})

    def select(
        self,
        split: str | None = None,
        env: str | Mapping[str, str | Sequence[str]] | None = None,
        cell: str | Iterable[str] | None = None,
    ) -> Samples:
        """Rows of one split, an environment, and/or some cells.

        Args:
            split: "train" or "test".
            env: a full label (``"road=2lane,light=day"``), a partial one (``"road=2lane"``)
                or a mapping ``{"road": "2lane"}`` / ``{"road": ["2lane", "4lane"]}``; a row
                matches when its label agrees on every named parameter.
            cell: a cell key or several.
        """
        from explorer.scene import env_matches, parse_selection

        mask = np.ones(len(self), dtype=bool)
        if split is not None:
            if split not in SPLITS:
                raise SamplesError(f"unknown split {split!r}; known splits: {', '.join(SPLITS)}")
            mask &= self.split == split
        if env is not None:
            wanted = parse_selection(env)
            labels = np.unique(self.env)
            keep = {lab for lab in labels.tolist() if env_matches(lab, wanted)}
            mask &= np.isin(self.env, list(keep)) if keep else False
        if cell is not None:
            cells = [cell] if isinstance(cell, str) else list(cell)
            mask &= np.isin(self.cell, cells)
        return self.take(mask)

    def with_percepts(
        self, d: npt.ArrayLike, psi: npt.ArrayLike, flag: npt.ArrayLike | None = None
    ) -> Samples:
        """A copy with the percept columns (and optionally ``flag``) replaced."""
        cols = self.columns()
        cols["d"], cols["psi"] = d, psi
        if flag is not None:
            cols["flag"] = flag
        return Samples.from_columns(**cols)

    def counts(self) -> dict[str, Any]:
        """Rows per split and per cell, and how many have percepts and flags."""
        return {
            "samples": len(self),
            "splits": {s: int((self.split == s).sum()) for s in SPLITS},
            "cells": int(np.unique(self.cell).size),
            "envs": {e: int((self.env == e).sum()) for e in np.unique(self.env).tolist()},
            "perceived": int((np.isfinite(self.d) & np.isfinite(self.psi)).sum()),
            "flagged": int((self.flag != 0).sum()),
        }


def concat(tables: Iterable[Samples]) -> Samples:
    """The rows of several tables, one after the other."""
    tables = list(tables)
    if not tables:
        return Samples.empty()
    return Samples.from_columns(
        **{name: np.concatenate([getattr(t, name) for t in tables]) for name in COLUMNS}
    )


# ---------------------------------------------------------------------- files
def write_npz(
    path: str | os.PathLike,
    arrays: Mapping[str, np.ndarray],
    *,
    compress: bool = False,
    level: int = 1,
) -> str:
    """Write arrays as an ``.npz`` atomically with deterministic bytes; returns its sha256.

    Unlike ``np.savez`` this fixes the zip timestamps, so equal arrays give equal files.
    The arrays stream straight into a temporary file beside ``path`` (no copy in memory),
    which then replaces ``path``. ``compress`` deflates members (zlib ``level``). Object
    arrays are refused.
    """
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    for name, array in arrays.items():
        if np.asarray(array).dtype.kind == "O":
            raise SamplesError(f"array {name!r} is an object array; refusing to pickle")

    def write(handle) -> None:
        with zipfile.ZipFile(
            handle,
            "w",
            compression=mode,
            compresslevel=level if compress else None,
            allowZip64=True,
        ) as archive:
            for name, array in arrays.items():
                array = np.asarray(array)
                if not array.flags.c_contiguous:  # (ascontiguousarray makes 0-d arrays 1-d)
                    array = np.ascontiguousarray(array)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
                info.compress_type = mode
                info.external_attr = 0o644 << 16
                with archive.open(info, "w", force_zip64=array.nbytes > 2**30) as member:
                    np.lib.format.write_array(member, array, allow_pickle=False)

    _atomic_write(path, write)
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _atomic_write(path: str | os.PathLike, write) -> None:
    """Call ``write(handle)`` on a temporary file in ``path``'s folder, then rename it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, _FILE_MODE)
        with os.fdopen(fd, "w+b") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder + ``os.replace``."""
    _atomic_write(path, lambda handle: handle.write(data))


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Atomic, deterministic JSON (sorted keys, two-space indent, trailing newline)."""
    text = json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json_object(path: str | os.PathLike,
                     error: type[ExplorerError] = ExplorerError) -> dict[str, Any]:
    """The JSON object in ``path``; ``error`` with a one-line message when it is unreadable,
    not JSON, or not an object."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as cause:
        raise error(f"{path} is unreadable or corrupt: {cause}") from None
    if not isinstance(document, dict):
        raise error(f"{path} does not hold a JSON object")
    return document


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` (``allow_pickle=False``) as a dict."""
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def samples_from_arrays(arrays: Mapping[str, np.ndarray], source: str = "table") -> Samples:
    """A checked table from arrays read from a file (``flag`` optional for old files)."""
    missing = [c for c in COLUMNS if c not in arrays and c != "flag"]
    if missing:
        raise SamplesError(f"{source}: missing columns {missing}")
    return Samples.from_columns(**{c: arrays[c] for c in COLUMNS if c in arrays})


def write_samples(
    folder: str | os.PathLike, samples: Samples, manifest: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Write ``samples.npz`` and ``manifest.json`` into ``folder`` (created if needed).

    The manifest is the caller's (configuration: system, partition, seed, ...) with these
    keys added or replaced: ``schema``, ``status`` ("complete"), ``content_hash`` (sha256
    of ``samples.npz``), ``counts``, ``columns`` and ``versions``. The table is written
    first, then the manifest, each atomically. Returns the manifest written.
    """
    samples.validate()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    digest = write_npz(folder / SAMPLES_FILE, samples.columns())
    out = dict(manifest or {})
    out.update(
        schema=SCHEMA,
        status="complete",
        content_hash=f"sha256:{digest}",
        counts=samples.counts(),
        columns=list(COLUMNS),
        versions={**dict(out.get("versions", {})), **_versions()},
    )
    write_json(folder / MANIFEST_FILE, out)
    return out


def read_manifest(folder: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a dataset folder (clear errors when missing or unreadable)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SamplesError(f"no dataset folder at {folder}")
    path = folder / MANIFEST_FILE
    if not path.is_file():
        raise SamplesError(f"{folder} is not a dataset folder: it has no {MANIFEST_FILE}")
    return read_json_object(path, SamplesError)


def read_samples(folder: str | os.PathLike, *, verify: bool = True) -> tuple[Samples, dict]:
    """``(samples, manifest)`` of a dataset folder written by ``write_samples``.

    Raises:
        SamplesError: the folder, manifest or table is missing, incomplete (an interrupted
            ``explorer data`` run: re-run it to finish), corrupt, or fails its content hash.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    if manifest.get("status") != "complete":
        raise SamplesError(
            f"dataset {folder} is incomplete (status {manifest.get('status')!r}); "
            "re-run the command that made it to finish it"
        )
    path = folder / SAMPLES_FILE
    if not path.is_file():
        raise SamplesError(f"dataset {folder} has a manifest but no {SAMPLES_FILE}")
    data = path.read_bytes()
    expected = manifest.get("content_hash")
    if verify and expected and expected != f"sha256:{hashlib.sha256(data).hexdigest()}":
        raise SamplesError(
            f"{path} does not match the content hash in its manifest (corrupt or changed)"
        )
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise SamplesError(f"{path} is unreadable or corrupt: {error}") from None
    return samples_from_arrays(arrays, str(path)), manifest


def _versions() -> dict[str, str]:
    from explorer import __version__

    return {"explorer": __version__, "numpy": np.__version__}


__all__ = [
    "COLUMNS",
    "FLAGS",
    "MANIFEST_FILE",
    "SAMPLES_FILE",
    "SCHEMA",
    "SPLITS",
    "Samples",
    "SamplesError",
    "atomic_write_bytes",
    "concat",
    "read_manifest",
    "read_npz",
    "read_samples",
    "samples_from_arrays",
    "write_json",
    "write_npz",
    "write_samples",
]
