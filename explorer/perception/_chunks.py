"""Finished chunks of one ``perceive_dataset`` run, so a killed run resumes inside its step.

Each chunk's percepts go to ``<out>/perceive-chunks/<k>-<key>.npz`` (arrays ``index``, ``z``
and ``flag``), written atomically as soon as the chunk is done. ``key`` hashes what decides
the chunk's percepts: the run's identity (system, the model's record with its sha256, the
source table's content hash, image size, batch size, chunk size) and the chunk's sample
indices. A re-run with the same identity reads the files that are there and computes only
the others; files of another identity are never read (their key differs). The folder is
deleted once the samples table is written, so a finished folder holds the table only.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from explorer.samples import read_npz, write_npz

CHUNKS_FOLDER = "perceive-chunks"


class ChunkStore:
    """Per-chunk percepts of one run (``identity``: JSON-able, what decides the percepts)."""

    def __init__(self, out: str | Path, identity: dict[str, Any]) -> None:
        self.folder = Path(out) / CHUNKS_FOLDER
        text = json.dumps(identity, sort_keys=True, default=str)
        self._identity = hashlib.sha256(text.encode("utf-8")).hexdigest()
        if self.folder.is_dir():  # temporary files of a write a kill interrupted
            for stray in self.folder.glob(".*.tmp"):
                stray.unlink(missing_ok=True)

    def _path(self, k: int, index: np.ndarray) -> Path:
        digest = hashlib.sha256(self._identity.encode("ascii"))
        digest.update(np.ascontiguousarray(index, dtype=np.int64).tobytes())
        return self.folder / f"{k:05d}-{digest.hexdigest()[:16]}.npz"

    def load(self, k: int, index: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(z, flags)`` of chunk ``k`` when a valid file holds it, else None."""
        path = self._path(k, index)
        if not path.is_file():
            return None
        try:
            arrays = read_npz(path)
            z, flags = arrays["z"], arrays["flag"]
            ok = (np.array_equal(arrays["index"], index) and z.shape == (len(index), 2)
                  and flags.shape == (len(index),))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            # truncated or foreign: compute the chunk again
            return None
        return (z, flags) if ok else None

    def save(self, k: int, index: np.ndarray, z: np.ndarray, flags: np.ndarray) -> None:
        write_npz(self._path(k, index), {
            "index": np.asarray(index, dtype=np.int64),
            "z": np.asarray(z, dtype=np.float64).reshape(-1, 2),
            "flag": np.asarray(flags, dtype=np.int32).reshape(-1),
        })

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
