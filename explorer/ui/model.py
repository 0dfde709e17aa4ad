"""Plain data the explorer reads: an abstraction (``abstraction.json``) and sample tables.

Nothing here draws. ``Abstraction`` wraps the JSON document (schema
``explorer.abstraction/1``) with typed per-cell records and the lookups the UI needs
(cell of a state, grids of numbers for heatmaps). ``SampleTable`` is a column table of
samples (``split, cell, x, y, theta, env, d_true, psi_true, d, psi, seed`` and optionally
``flag``), built from whatever the samples module returns, a dict of columns, a numpy
structured array or a CSV file.

Conventions: states (x, y, theta) in metres and radians, percepts z = (d, psi); a cell's
safe ball around the ground truth z* is ``{z : ||z - (A z* + b)|| <= r}`` in the
abstraction's norm.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError
from explorer.partition import Cell, Partition
from explorer.samples import COLUMNS

SCHEMA = "explorer.abstraction/1"
SAMPLE_COLUMNS = tuple(c for c in COLUMNS if c != "flag")  # what a user's table may hold
_NUMERIC = ("x", "y", "theta", "d_true", "psi_true", "d", "psi")
_KNOWN_CELL_KEYS = {
    "index",
    "bounds",
    "A",
    "b",
    "n_train",
    "r2",
    "radius",
    "radius_estimate",
    "branches",
    "certificate",
    "precision",
    "cbmc",
}


# --------------------------------------------------------------------------- norms
def norm_order(norm: str | float | None) -> float:
    """The order p of a norm name: ``"l2"``/``"L2"``/``2`` -> 2, ``"linf"``/``"inf"`` -> inf."""
    if norm is None:
        return 2.0
    if isinstance(norm, (int, float)):
        return float(norm)
    text = str(norm).strip().lower().replace("_", "")
    for prefix in ("l", "norm"):
        if text.startswith(prefix) and text != "l":
            text = text[len(prefix) :]
    if text in ("inf", "infinity", "max", "∞"):
        return math.inf
    try:
        return float(text)
    except ValueError:
        raise ExplorerError(f"unknown norm {norm!r}; expected l1, l2 or linf") from None


def percept_norm(residuals: npt.ArrayLike, order: float) -> np.ndarray:
    """||r|| of each row of ``residuals`` (N, 2) in the p-norm ``order``."""
    r = np.abs(np.asarray(residuals, dtype=float))
    if order == math.inf:
        return r.max(axis=-1)
    if order == 1:
        return r.sum(axis=-1)
    if order == 2:
        return np.hypot(r[..., 0], r[..., 1])
    return (r**order).sum(axis=-1) ** (1.0 / order)


def unit_sphere(order: float, count: int = 64) -> np.ndarray:
    """``count`` points (count, 2) on the unit sphere of the p-norm, in angular order."""
    angle = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    directions = np.column_stack([np.cos(angle), np.sin(angle)])
    return directions / percept_norm(directions, order)[:, None]


def _matrix(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A cell's ``A`` or ``b``; NaN where the cell has none (too few samples to fit), so
    nothing downstream mistakes it for a fitted centre."""
    if value is None:
        return np.full(shape, np.nan)
    return np.asarray(value, dtype=float).reshape(shape)


def _radius(value: Any) -> float | None:
    """JSON radius -> float (``"inf"`` -> inf); null or missing -> None."""
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() in ("inf", "+inf", "infinity"):
            return math.inf
        try:
            return float(value)
        except ValueError:
            raise ExplorerError(f"bad radius {value!r} in abstraction") from None
    return float(value)


# --------------------------------------------------------------------------- abstraction
@dataclass(frozen=True)
class CellRecord:
    """One cell of an abstraction, as the JSON stores it (with numbers as numpy arrays).

    Attributes:
        index: ``(i, j)`` (i along y, j along theta; refined cells have longer indices).
        bounds: ``{"y": (lo, hi), "theta": (lo, hi)}``.
        A: (2, 2) regression matrix; the ball's centre is ``A @ z* + b``.
        b: (2,) regression offset.
        radius: certified radius (inf: every percept is safe; None: no safe ball).
        radius_estimate: the solver's radius (not rigorous), if any.
        raw: the cell's JSON entry, for keys the UI does not know.
    """

    index: tuple[int, ...]
    bounds: dict[str, tuple[float, float]]
    A: np.ndarray
    b: np.ndarray
    radius: float | None
    radius_estimate: float | None
    n_train: int | None
    r2: Any
    branches: Any
    certificate: Any
    precision: dict[str, dict[str, Any]]
    cbmc: dict[str, Any] | None
    raw: dict[str, Any] = field(repr=False)

    @property
    def key(self) -> str:
        return "_".join(str(k) for k in self.index)

    def contains(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        (ylo, yhi), (tlo, thi) = self.bounds["y"], self.bounds["theta"]
        return (y >= ylo) & (y <= yhi) & (theta >= tlo) & (theta <= thi)

    def centre_state(self) -> tuple[float, float]:
        (ylo, yhi), (tlo, thi) = self.bounds["y"], self.bounds["theta"]
        return 0.5 * (ylo + yhi), 0.5 * (tlo + thi)

    def diagnostics(self) -> dict[str, Any]:
        """Regression diagnostics and any keys beyond the schema's core ones."""
        out: dict[str, Any] = {"n_train": self.n_train, "r2": self.r2}
        for key, value in self.raw.items():
            if key not in _KNOWN_CELL_KEYS:
                out[key] = value
        return out


@dataclass(frozen=True)
class Abstraction:
    """An abstraction document with typed cells and lookups.

    Build with ``Abstraction.load(path_or_dict)``. ``data`` keeps the original document.
    """

    system: str
    invariant: str
    norm: str
    order: float
    domain: dict[str, tuple[float, float]]
    shape: tuple[int, int]
    partition_name: str
    cells: tuple[CellRecord, ...]
    data: dict[str, Any] = field(repr=False)
    source: str | None = None

    @classmethod
    def load(cls, source: str | Path | Mapping[str, Any] | Abstraction) -> Abstraction:
        """From a path to ``abstraction.json``, the parsed document, or an Abstraction."""
        if isinstance(source, Abstraction):
            return source
        origin = None
        if isinstance(source, (str, Path)):
            from explorer.abstraction.io import read_abstraction

            # Lenient: the viewer also opens documents from older or other tools; the
            # fields it draws are checked in _from_document.
            document = read_abstraction(source, check=False)
            origin = str(source)
        elif isinstance(source, Mapping):
            document = dict(source)
        else:
            raise ExplorerError(f"cannot read an abstraction from {type(source).__name__}")
        return cls._from_document(document, origin)

    @classmethod
    def _from_document(cls, doc: dict[str, Any], origin: str | None) -> Abstraction:
        schema = doc.get("schema")
        if schema is not None and not str(schema).startswith("explorer.abstraction/"):
            raise ExplorerError(f"not an explorer abstraction (schema {schema!r})")
        try:
            partition = doc["partition"]
            raw_cells = doc["cells"]
            system = str(doc["system"] if isinstance(doc["system"], str) else doc["system"]["name"])
        except (KeyError, TypeError) as error:
            raise ExplorerError(f"abstraction lacks {error}") from None
        domain = {a: (float(v[0]), float(v[1])) for a, v in partition["domain"].items()}
        shape = tuple(int(s) for s in partition["shape"])
        cells = []
        for entry in raw_cells:
            cells.append(
                CellRecord(
                    index=tuple(int(k) for k in entry["index"]),
                    bounds={a: (float(v[0]), float(v[1])) for a, v in entry["bounds"].items()},
                    A=_matrix(entry.get("A"), (2, 2)),
                    b=_matrix(entry.get("b"), (2,)),
                    radius=_radius(entry.get("radius")),
                    radius_estimate=_radius(entry.get("radius_estimate")),
                    n_train=entry.get("n_train"),
                    r2=entry.get("r2"),
                    branches=entry.get("branches"),
                    certificate=entry.get("certificate"),
                    precision=dict(entry.get("precision") or {}),
                    cbmc=entry.get("cbmc"),
                    raw=dict(entry),
                )
            )
        norm = doc.get("norm", "l2")
        if isinstance(norm, Mapping):
            norm = norm.get("name", norm.get("order", "l2"))
        invariant = doc.get("invariant", "V1")
        if isinstance(invariant, Mapping):
            invariant = invariant.get("name", "V1")
        return cls(
            system=system,
            invariant=str(invariant),
            norm=str(norm),
            order=norm_order(norm),
            domain=domain,
            shape=(shape[0], shape[1]),
            partition_name=str(partition.get("name", f"{shape[0]}x{shape[1]}")),
            cells=tuple(cells),
            data=doc,
            source=origin,
        )

    # ----------------------------------------------------------------- lookups
    def cell(self, i: int, j: int | None = None) -> CellRecord:
        """The cell with grid index (i, j) (or any index tuple as ``i``)."""
        index = tuple(int(k) for k in i) if j is None else (int(i), int(j))  # type: ignore[arg-type]
        for cell in self.cells:
            if cell.index == index:
                return cell
        raise ExplorerError(f"the {self.partition_name} abstraction has no cell {list(index)}")

    def position(self, index: tuple[int, ...]) -> int:
        for k, cell in enumerate(self.cells):
            if cell.index == tuple(index):
                return k
        raise ExplorerError(f"no cell {list(index)}")

    def locate(self, y: npt.ArrayLike, theta: npt.ArrayLike) -> np.ndarray:
        """Position in ``cells`` of the cell holding each (y, theta); -1 outside the partition
        (``explorer.partition.Partition.locate``: half-open boxes)."""
        return self.partition().locate(y, theta)

    def partition(self) -> Partition:
        """The cells as an ``explorer.partition.Partition`` (built once)."""
        cached = self.__dict__.get("_partition")
        if cached is None:
            cells = tuple(
                Cell(tuple(int(k) for k in c.index),
                     {a: (float(c.bounds[a][0]), float(c.bounds[a][1])) for a in ("y", "theta")})
                for c in self.cells
            )
            domain = {a: (float(self.domain[a][0]), float(self.domain[a][1]))
                      for a in ("y", "theta")}
            cached = Partition(domain, cells, self.shape)
            self.__dict__["_partition"] = cached
        return cached

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Grid edges along y and theta of the uniform grid the partition starts from."""
        (ylo, yhi), (tlo, thi) = self.domain["y"], self.domain["theta"]
        return (np.linspace(ylo, yhi, self.shape[0] + 1), np.linspace(tlo, thi, self.shape[1] + 1))

    def grid(self, value: str, test_set: str | None = None) -> np.ndarray:
        """A (shape) grid of one number per cell, NaN where missing.

        ``value``: ``"precision"`` (needs ``test_set``), ``"radius"``, ``"radius_estimate"``,
        ``"r2"``, ``"n_train"`` or ``"cbmc"`` (1 proved, 0 failed, NaN otherwise).
        Refined cells are not drawn on the uniform grid (their parent's square stays NaN).
        """
        out = np.full(self.shape, np.nan)
        for cell in self.cells:
            if len(cell.index) != 2:
                continue
            i, j = cell.index
            out[i, j] = _cell_number(cell, value, test_set)
        return out

    def test_set_names(self) -> list[str]:
        names: list[str] = []
        for cell in self.cells:
            for name in cell.precision:
                if name not in names:
                    names.append(name)
        return names


def _cell_number(cell: CellRecord, value: str, test_set: str | None) -> float:
    if value == "precision":
        entry = cell.precision.get(test_set or "")
        if entry is None:
            return math.nan
        number = entry.get("value") if isinstance(entry, Mapping) else entry
        return math.nan if number is None else float(number)
    if value in ("radius", "radius_estimate"):
        r = getattr(cell, value)
        return math.nan if r is None else float(r)
    if value == "r2":
        r2 = cell.r2
        if isinstance(r2, (list, tuple)):
            r2 = min(float(v) for v in r2) if r2 else None
        elif isinstance(r2, Mapping):
            r2 = min((float(v) for v in r2.values()), default=None)
        return math.nan if r2 is None else float(r2)
    if value == "n_train":
        return math.nan if cell.n_train is None else float(cell.n_train)
    if value == "cbmc":
        result = str((cell.cbmc or {}).get("result", "")).lower()
        return {
            "proved": 1.0,
            "success": 1.0,
            "verified": 1.0,
            "failed": 0.0,
            "refuted": 0.0,
            "failure": 0.0,
        }.get(result, math.nan)
    raise ExplorerError(f"unknown cell value {value!r}")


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

    def truths(self, rows: npt.ArrayLike | slice = slice(None)) -> np.ndarray:
        if "d_true" in self.columns and "psi_true" in self.columns:
            return np.column_stack([self.columns["d_true"][rows], self.columns["psi_true"][rows]])
        # The project's convention m*(x, y, theta) = (-y, -theta).
        return -np.column_stack([self.columns["y"][rows], self.columns["theta"][rows]])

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
