"""Sample tables the explorer reads, and the samples an abstraction records.

Nothing here draws. The abstraction itself is ``explorer.abstraction.model.Abstraction``.
``SampleTable`` is a column table of samples (``split, cell, x, y, theta, env, d_true,
psi_true, d, psi, seed`` and optionally ``flag``), built from whatever the samples module
returns, a dict of columns, a numpy structured array or a CSV file.

Conventions: states (x, y, theta) in metres and radians, percepts z = (d, psi).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.abstraction.model import Abstraction
from explorer.errors import ExplorerError
from explorer.samples import COLUMNS

SAMPLE_COLUMNS = tuple(c for c in COLUMNS if c != "flag")  # what a user's table may hold
_NUMERIC = ("x", "y", "theta", "d_true", "psi_true", "d", "psi")


# --------------------------------------------------------------------------- samples
@dataclass
class SampleTable:
    """Samples as named columns of equal length (numpy arrays).

    Numeric columns are float arrays; ``split`` and ``env`` are string arrays; ``seed`` is int.
    """

    columns: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise ExplorerError(f"sample columns differ in length: {sorted(lengths)}")
        missing = [c for c in ("y", "theta", "d", "psi") if c not in self.columns]
        if missing:
            raise ExplorerError(f"samples lack the columns {missing}")

    def __len__(self) -> int:
        return len(self.columns["y"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def states(self, rows: npt.ArrayLike | slice = slice(None)) -> np.ndarray:
        x = self.columns.get("x")
        y = self.columns["y"][rows]
        x = np.zeros_like(y) if x is None else x[rows]
        return np.column_stack([x, y, self.columns["theta"][rows]])

    def percepts(self, rows: npt.ArrayLike | slice = slice(None)) -> np.ndarray:
        return np.column_stack([self.columns["d"][rows], self.columns["psi"][rows]])

    def truths(self, rows: npt.ArrayLike | slice = slice(None), system: Any = None) -> np.ndarray:
        """Ground truths z* (n, 2): the ``d_true, psi_true`` columns, or else ``system``'s
        ``ground_truth`` m*(x) of the rows' states."""
        if "d_true" in self.columns and "psi_true" in self.columns:
            return np.column_stack([self.columns["d_true"][rows], self.columns["psi_true"][rows]])
        if system is None:
            raise ExplorerError("the samples have no d_true, psi_true columns and no system "
                                "was given to compute the ground truth m*(x)")
        return np.asarray(system.ground_truth(self.states(rows)), float).reshape(-1, 2)

    def record(self, row: int) -> dict[str, Any]:
        """One sample as a plain dict (what the renderer takes)."""
        out: dict[str, Any] = {}
        for name, column in self.columns.items():
            value = column[row]
            out[name] = value.item() if isinstance(value, np.generic) else value
        return out

    def select(self, rows: npt.ArrayLike) -> SampleTable:
        return SampleTable({k: v[rows] for k, v in self.columns.items()})

    def where(self, column: str, value: Any) -> SampleTable:
        return self.select(np.flatnonzero(self.columns[column] == value))


def as_sample_table(source: Any) -> SampleTable:
    """A ``SampleTable`` from a table-like object.

    Accepts a ``SampleTable``; a mapping of columns; a numpy structured array; an object
    with ``to_dict("list")`` (pandas) or ``columns``/``as_dict()``; a path to a CSV file
    (the ``explorer import`` format) or to a samples folder (read with
    ``explorer.samples.read_samples``).
    """
    if isinstance(source, SampleTable):
        return source
    if isinstance(source, (str, Path)):
        return _read_path(Path(source))
    if isinstance(source, np.ndarray) and source.dtype.names:
        return _normalise({n: source[n] for n in source.dtype.names})
    if isinstance(source, Mapping):
        return _normalise(dict(source))
    for attr in ("as_dict", "to_columns"):
        if callable(getattr(source, attr, None)):
            return _normalise(dict(getattr(source, attr)()))
    if callable(getattr(source, "to_dict", None)):
        try:
            return _normalise(dict(source.to_dict("list")))
        except TypeError:
            return _normalise(dict(source.to_dict()))
    columns = getattr(source, "columns", None)
    if callable(columns):  # explorer.samples.Samples.columns()
        columns = columns()
    if isinstance(columns, Mapping):
        return _normalise(dict(columns))
    if columns is not None and hasattr(source, "__getitem__"):
        return _normalise({str(c): source[c] for c in columns})
    raise ExplorerError(f"cannot read samples from {type(source).__name__}")


def _normalise(columns: dict[str, Any]) -> SampleTable:
    out: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        array = np.asarray(values)
        if name in _NUMERIC:
            array = array.astype(float)
        elif name in ("split", "env"):
            array = array.astype(str)
        elif name == "seed":
            array = array.astype(np.int64)
        elif name == "flag":
            array = array.astype(np.int32)
        out[str(name)] = array
    return SampleTable(out)


def _read_path(path: Path) -> SampleTable:
    if path.is_file() and path.suffix.lower() == ".csv":
        import csv

        with path.open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        if not rows:
            raise ExplorerError(f"{path} holds no samples")
        return _normalise({k: [r[k] for r in rows] for k in rows[0]})
    if path.is_file() and path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as data:
            return _normalise({k: data[k] for k in data.files})
    if path.is_dir():
        try:
            from explorer.samples import read_samples
        except ImportError:
            read_samples = None
        if read_samples is not None:
            result = read_samples(path)
            if isinstance(result, tuple):  # (Samples, manifest)
                result = result[0]
            return as_sample_table(result)
        for candidate in ("samples.npz", "samples.csv"):
            if (path / candidate).is_file():
                return _read_path(path / candidate)
    raise ExplorerError(f"no samples at {path} (expected a samples folder, .npz or .csv)")


def recorded_samples(abstraction: Abstraction) -> tuple[SampleTable | None, dict[str, SampleTable]]:
    """(training samples, test sets by name) from the paths ``abstraction.json`` records.

    ``explorer abstract`` records ``samples.path`` (split train) and ``explorer precision``
    records ``precision[NAME].samples.path`` with its ``split`` and ``env`` filter. Paths
    that no longer exist are skipped.
    """
    doc = abstraction.data
    train = None
    tests: dict[str, SampleTable] = {}
    try:
        from explorer.samples import read_samples
    except ImportError:
        return None, {}
    cache: dict[str, Any] = {}

    def load(path: str) -> Any:
        if path not in cache:
            cache[path] = read_samples(path)[0] if Path(path).is_dir() else None
        return cache[path]

    source = doc.get("samples") or {}
    if isinstance(source, Mapping) and source.get("path"):
        samples = load(str(source["path"]))
        if samples is not None:
            train = as_sample_table(samples.select(split=source.get("split", "train")))
    for name, entry in (doc.get("precision") or {}).items():
        info = entry.get("samples") if isinstance(entry, Mapping) else None
        if not isinstance(info, Mapping) or not info.get("path"):
            continue
        samples = load(str(info["path"]))
        if samples is None:
            continue
        selection: dict[str, Any] = {"split": entry.get("split", "test")}
        if entry.get("env"):
            selection["env"] = entry["env"]
        tests[str(name)] = as_sample_table(samples.select(**selection))
    return train, tests


def split_sets(table: SampleTable, names: Iterable[str] | None = None) -> dict[str, SampleTable]:
    """The table's rows grouped by its ``split`` column (all rows as "test" if none)."""
    if "split" not in table:
        return {"test": table}
    wanted = list(names) if names is not None else sorted(set(table["split"].tolist()))
    return {name: table.where("split", name) for name in wanted}
