"""The one model of ``abstraction.json``: read, validate, write, and what its cells claim.

Every stage that reads or writes an abstraction goes through this module: the abstraction
commands, precision, verify, the closed loop, the report, the UI and the pipeline.

* The file: :func:`read_abstraction` / :func:`write_abstraction` check it against the packaged JSON
  Schema (``explorer/schemas/abstraction.schema.json``); writes are atomic (temporary file +
  rename) and deterministic (sorted keys; NaN is refused: radii use "inf" and null).
* Radii: a finite number >= 0, the string ``"inf"`` (every percept of the percept domain Z
  keeps the invariant) or null (no safe ball; the cell's ``reason`` says why).
  :func:`parse_radius` and :func:`radius_to_json` are the only converters.
* The typed view: :class:`Abstraction` holds one :class:`CellRecord` per cell, rebuilds the
  partition (:meth:`Abstraction.partition`) and answers the ball test for many (state,
  percept) pairs at once (:meth:`Abstraction.contains`).

The ball test, stated once (:func:`in_balls`): a percept z is in the safe ball of a cell
with centre map (A, b) and radius r at ground truth z* when z is finite, lies in the percept
domain Z and ``||z - (A z* + b)|| <= r`` in the abstraction's norm; radius inf covers all
of Z; a cell without a radius (null or 0) or without a fit (A null) contains nothing.

Keys this module does not know (top level or per cell) pass through untouched in
``Abstraction.data`` and ``CellRecord.raw``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.abstraction.problem import NORMS, PERCEPT_DOMAIN, NormName, check_norm, norm_of
from explorer.errors import ExplorerError
from explorer.partition import AXES, Cell, Partition

SCHEMA = "explorer.abstraction/1"
"""The ``schema`` value of every abstraction file this version reads and writes."""
SCHEMA_FILE = "abstraction.schema.json"

__all__ = [
    "NORMS", "SCHEMA", "SCHEMA_FILE", "Abstraction", "CellRecord", "NormName", "cell_number",
    "in_balls", "norm_of", "parse_norm", "parse_radius", "radius_to_json", "read_abstraction",
    "schema", "validate", "validation_errors", "write_abstraction",
]


# --------------------------------------------------------------------------- the file
@cache
def schema() -> dict[str, Any]:
    """The JSON Schema of ``abstraction.json`` (draft 2020-12)."""
    text = resources.files("explorer").joinpath("schemas", SCHEMA_FILE).read_text("utf-8")
    return json.loads(text)


def validation_errors(document: Any) -> list[str]:
    """Every schema violation of a document, as 'path: message' lines (empty when valid)."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(document), key=lambda e: list(e.absolute_path))
    return [f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
            for e in errors]


def validate(document: Any, what: str = "abstraction") -> None:
    """Raise ExplorerError naming a wrong ``schema`` value, or the first few violations.

    The schema's name is checked first, so a file of another kind is named as such rather
    than listed as a heap of schema violations.
    """
    found = document.get("schema") if isinstance(document, Mapping) else None
    if found != SCHEMA:
        raise ExplorerError(f"{what}: schema {found!r}, expected {SCHEMA!r}")
    errors = validation_errors(document)
    if errors:
        shown = "; ".join(errors[:5])
        more = f" (and {len(errors) - 5} more)" if len(errors) > 5 else ""
        raise ExplorerError(f"{what} does not match {SCHEMA_FILE}: {shown}{more}")


def write_abstraction(path: str | os.PathLike, document: Mapping[str, Any]) -> Path:
    """Validate and write ``document`` to ``path`` atomically; returns the path."""
    from explorer.samples import write_json

    validate(document, "the abstraction to write")
    path = Path(path)
    try:
        write_json(path, dict(document))
    except ValueError as error:  # NaN or infinity somewhere
        raise ExplorerError(f"cannot write {path}: {error}") from None
    return path


def read_abstraction(path: str | os.PathLike, *, check: bool = True) -> dict[str, Any]:
    """The JSON document in ``path``, validated unless ``check`` is False."""
    from explorer.samples import read_json_object

    path = Path(path)
    if not path.is_file():
        raise ExplorerError(f"no abstraction file at {path}")
    if path.suffix.lower() in (".csv", ".tsv", ".npz"):
        # a samples file where an abstraction belongs: point to the commands that turn
        # samples into one
        raise ExplorerError(
            f"{path} is a samples file, not an abstraction.json: import it with `explorer "
            "import FILE --system SYSTEM --out DIR`, then `explorer abstract --samples DIR`")
    document = read_json_object(path)
    if check:
        validate(document, str(path))
    return document


# --------------------------------------------------------------------------- values
def parse_radius(value: Any, where: str = "abstraction") -> float | None:
    """A stored radius as a float: ``"inf"`` -> inf, null -> None, a number >= 0 as is.

    Anything else (a negative number, NaN, another string, a bool) is a clear error.
    """
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() in ("inf", "+inf", "infinity"):
            return math.inf
        raise ExplorerError(f"bad radius {value!r} in {where}: expected a number, \"inf\" or null")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ExplorerError(f"bad radius {value!r} in {where}: expected a number, \"inf\" or null")
    radius = float(value)
    if math.isnan(radius) or radius < 0:
        raise ExplorerError(f"bad radius {value!r} in {where}: a radius is >= 0")
    return radius


def radius_to_json(value: float | str | None) -> float | str | None:
    """A radius as stored: a finite float, the string "inf", or None (NaN -> None)."""
    if value is None:
        return None
    if isinstance(value, str):
        if value != "inf":
            raise ExplorerError(f"bad radius {value!r}: the only string radius is \"inf\"")
        return "inf"
    value = float(value)
    if math.isnan(value):
        return None
    return "inf" if math.isinf(value) else value


def parse_norm(value: Any) -> NormName:
    """The norm's name from a document: ``"l2"`` (also ``"L2"``, 2), ``"l1"``, ``"linf"``
    (also ``"inf"``, ``"max"``); a missing norm is l2, the paper's."""
    if value is None:
        return "l2"
    if isinstance(value, Mapping):
        value = value.get("name", value.get("order"))
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        text = "linf" if math.isinf(value) else f"l{value:g}"
    else:
        text = str(value).strip().lower().replace("_", "")
        if text in ("inf", "infinity", "max", "∞", "l∞"):
            text = "linf"
        elif text in ("1", "2"):
            text = "l" + text
    return check_norm(text)


def _interval(value: Any, what: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ExplorerError(f"bad {what} {value!r}: expected [lo, hi]") from None
    if not lo <= hi:
        raise ExplorerError(f"bad {what} {value!r}: lo > hi")
    return lo, hi


def _box(value: Any, axes: tuple[str, ...], what: str) -> dict[str, tuple[float, float]]:
    if not isinstance(value, Mapping):
        raise ExplorerError(f"bad {what} {value!r}: expected {{{', '.join(axes)}: [lo, hi]}}")
    missing = [a for a in axes if a not in value]
    if missing:
        raise ExplorerError(f"{what} lacks {', '.join(missing)}")
    return {a: _interval(value[a], f"{what} {a}") for a in axes}


def _matrix(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A cell's ``A`` or ``b``; NaN where the cell has none (too few samples to fit), so
    nothing downstream mistakes it for a fitted centre."""
    if value is None:
        return np.full(shape, np.nan)
    try:
        return np.asarray(value, dtype=float).reshape(shape)
    except (TypeError, ValueError):
        raise ExplorerError(f"bad {what} {value!r}: expected shape {shape}") from None


# --------------------------------------------------------------------------- the ball test
def in_balls(
    centres: np.ndarray,
    percepts: np.ndarray,
    radius: np.ndarray,
    norm: NormName,
    percept_domain: Mapping[str, tuple[float, float]],
    *,
    rtol: float = 0.0,
) -> np.ndarray:
    """Whether each percept (n, 2) lies in its ball: centre (n, 2), radius (n,).

    radius NaN or <= 0: no ball (False); inf: all of the percept domain Z. Every ball is
    intersected with Z, where radii are claimed. ``rtol`` widens finite radii by that
    relative amount (for points built on a ball's boundary, whose rounding may leave it).
    """
    percepts = np.asarray(percepts, float).reshape(-1, 2)
    centres = np.broadcast_to(np.asarray(centres, float), percepts.shape)
    radius = np.broadcast_to(np.asarray(radius, float), percepts.shape[:1])
    (dlo, dhi), (plo, phi) = percept_domain["d"], percept_domain["psi"]
    with np.errstate(invalid="ignore"):
        in_z = ((percepts[:, 0] >= dlo) & (percepts[:, 0] <= dhi)
                & (percepts[:, 1] >= plo) & (percepts[:, 1] <= phi))  # False for NaN
        has_ball = (radius > 0) & np.isfinite(centres).all(axis=1)
        dist = norm_of(percepts - centres, norm)
        near = np.isinf(radius) | (dist <= radius * (1.0 + rtol))
    return in_z & has_ball & near


# --------------------------------------------------------------------------- cells
# The keys CellRecord holds as fields; diagnostics() lists the others (reason, coverage, ...).
_KNOWN_CELL_KEYS = {"index", "bounds", "A", "b", "n_train", "r2", "radius", "radius_estimate",
                    "branches", "certificate", "precision", "cbmc"}


@dataclass(frozen=True)
class CellRecord:
    """One cell of an abstraction, as the JSON stores it (numbers as numpy arrays).

    Attributes:
        index: ``(i, j)`` (i along y, j along theta; refined cells have longer indices).
        bounds: ``{"y": (lo, hi), "theta": (lo, hi)}`` in metres and radians.
        A: (2, 2) regression matrix; the ball's centre is ``A @ z* + b`` (NaN: no fit).
        b: (2,) regression offset (NaN: no fit).
        radius: certified radius (inf: every percept of Z is safe; None: no safe ball).
        radius_estimate: the solver's radius (not rigorous), if any.
        reason: why the cell has no radius (or no fit), when the file says.
        raw: the cell's JSON entry, keys this model does not know included.
    """

    index: tuple[int, ...]
    bounds: dict[str, tuple[float, float]]
    A: np.ndarray
    b: np.ndarray
    radius: float | None
    radius_estimate: float | None
    reason: str | None
    n_train: int | None
    r2: Any
    branches: Any
    certificate: Any
    precision: dict[str, dict[str, Any]]
    cbmc: dict[str, Any] | None
    raw: dict[str, Any] = field(repr=False)

    @classmethod
    def from_json(cls, entry: Mapping[str, Any]) -> CellRecord:
        """From one entry of the document's ``cells`` (clear errors for bad fields)."""
        if not isinstance(entry, Mapping):
            raise ExplorerError(f"bad cell {entry!r}: expected an object")
        try:
            index = tuple(int(k) for k in entry["index"])
        except (KeyError, TypeError, ValueError):
            raise ExplorerError(f"cell without a valid index: {entry.get('index')!r}") from None
        where = f"cell {list(index)}"
        reason = entry.get("reason")
        return cls(
            index=index,
            bounds=_box(entry.get("bounds"), AXES, f"{where} bounds"),
            A=_matrix(entry.get("A"), (2, 2), f"{where} A"),
            b=_matrix(entry.get("b"), (2,), f"{where} b"),
            radius=parse_radius(entry.get("radius"), where),
            radius_estimate=parse_radius(entry.get("radius_estimate"), where),
            reason=None if reason is None else str(reason),
            n_train=entry.get("n_train"),
            r2=entry.get("r2"),
            branches=entry.get("branches"),
            certificate=entry.get("certificate"),
            precision=dict(entry.get("precision") or {}),
            cbmc=entry.get("cbmc"),
            raw=dict(entry),
        )

    @property
    def key(self) -> str:
        return "_".join(str(k) for k in self.index)

    @property
    def fitted(self) -> bool:
        """Whether the cell has a regression (A, b); cells with too few samples have none."""
        return bool(np.isfinite(self.A).all() and np.isfinite(self.b).all())

    @property
    def has_ball(self) -> bool:
        """A fit and a certified radius > 0 (finite or inf)."""
        return self.fitted and self.radius is not None and self.radius > 0

    @property
    def ball_radius(self) -> float:
        """The radius as a number for array code: NaN without a ball."""
        return float(self.radius) if self.has_ball else math.nan  # type: ignore[arg-type]

    def centres(self, truths: npt.ArrayLike) -> np.ndarray:
        """A z* + b for ground truths (n, 2)."""
        return np.asarray(truths, float).reshape(-1, 2) @ self.A.T + self.b

    def contains(self, truths: npt.ArrayLike, percepts: npt.ArrayLike, norm: NormName,
                 percept_domain: Mapping[str, tuple[float, float]] = PERCEPT_DOMAIN) -> np.ndarray:
        """Whether each percept (n, 2) lies in this cell's safe ball at ground truths (n, 2)
        (:func:`in_balls`); for a cell outside an ``Abstraction``, e.g. while it is built."""
        percepts = np.asarray(percepts, float).reshape(-1, 2)
        return in_balls(self.centres(truths), percepts, self.ball_radius, check_norm(norm),
                        percept_domain)

    def holds_state(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Whether (y, theta) lies in the cell's closed box."""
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


# --------------------------------------------------------------------------- the document
@dataclass(frozen=True)
class Abstraction:
    """An abstraction document with typed cells, its partition and the ball test.

    Build with :meth:`read` (a file, validated) or :meth:`load` (a path, a parsed document or
    an Abstraction; lenient by default, for documents of older or other tools). ``data``
    keeps the original document, keys unknown here included.
    """

    system: str
    invariant: str
    norm: NormName
    domain: dict[str, tuple[float, float]]
    percept_domain: dict[str, tuple[float, float]]
    shape: tuple[int, int]
    partition_name: str
    cells: tuple[CellRecord, ...]
    data: dict[str, Any] = field(repr=False)
    source: str | None = None

    def definition(self) -> Any:
        """The ``explorer.systems.System`` the document records (``system_record``: loaded
        from its source in any process, its definition hash checked), not a lookup of its
        name, which finds a user's system only in the process that loaded it."""
        from explorer.systems import system_for_document

        return system_for_document(self.data, None, self.source or "the abstraction")

    @classmethod
    def read(cls, path: str | os.PathLike, *, check: bool = True) -> Abstraction:
        """From ``abstraction.json``, validated against the schema unless ``check`` is False."""
        return cls.from_document(read_abstraction(path, check=check), str(path))

    @classmethod
    def load(cls, source: str | os.PathLike | Mapping[str, Any] | Abstraction, *,
             check: bool = False) -> Abstraction:
        """From a path to ``abstraction.json``, the parsed document, or an Abstraction."""
        if isinstance(source, Abstraction):
            return source
        if isinstance(source, (str, os.PathLike)):
            return cls.read(source, check=check)
        if isinstance(source, Mapping):
            if check:
                validate(source, "the abstraction")
            return cls.from_document(dict(source), None)
        raise ExplorerError(f"cannot read an abstraction from {type(source).__name__}")

    @classmethod
    def from_document(cls, doc: dict[str, Any], origin: str | None = None) -> Abstraction:
        """The typed view of a parsed document (clear errors for the fields it needs)."""
        what = origin or "the abstraction"
        found = doc.get("schema")
        if found is not None and not str(found).startswith("explorer.abstraction/"):
            raise ExplorerError(f"{what} is not an explorer abstraction (schema {found!r})")
        missing = [k for k in ("system", "partition", "cells") if k not in doc]
        if missing:
            raise ExplorerError(f"{what} lacks {', '.join(missing)}")
        system = doc["system"]
        if isinstance(system, Mapping):
            system = system.get("name")
        if not isinstance(system, str) or not system:
            raise ExplorerError(f"{what}: bad system {doc['system']!r}")
        partition = doc["partition"]
        if not isinstance(partition, Mapping):
            raise ExplorerError(f"{what}: bad partition {partition!r}")
        domain = _box(partition.get("domain"), AXES, "partition domain")
        try:
            shape = tuple(int(s) for s in partition["shape"])
        except (KeyError, TypeError, ValueError):
            raise ExplorerError(f"{what}: bad partition shape {partition.get('shape')!r}") from None
        if len(shape) != 2 or min(shape) < 1:
            raise ExplorerError(f"{what}: bad partition shape {list(shape)}")
        if not isinstance(doc["cells"], list) or not doc["cells"]:
            raise ExplorerError(f"{what} has no cells")
        invariant = doc.get("invariant", "V1")
        if isinstance(invariant, Mapping):
            invariant = invariant.get("name", "V1")
        percept_domain = _box(doc.get("percept_domain") or PERCEPT_DOMAIN, ("d", "psi"),
                              "percept_domain")
        return cls(
            system=system,
            invariant=str(invariant),
            norm=parse_norm(doc.get("norm")),
            domain=domain,
            percept_domain=percept_domain,
            shape=(shape[0], shape[1]),
            partition_name=str(partition.get("name", f"{shape[0]}x{shape[1]}")),
            cells=tuple(CellRecord.from_json(entry) for entry in doc["cells"]),
            data=doc,
            source=origin,
        )

    def write(self, path: str | os.PathLike) -> Path:
        """Write ``data`` (the document) to ``path``: validated, atomic."""
        return write_abstraction(path, self.data)

    # ----------------------------------------------------------------- lookups
    def cell(self, i: int | tuple[int, ...], j: int | None = None) -> CellRecord:
        """The cell with grid index (i, j) (or any index tuple as ``i``)."""
        return self.cells[self.position(tuple(i) if j is None else (int(i), int(j)))]  # type: ignore[arg-type]

    def position(self, index: tuple[int, ...] | list[int]) -> int:
        """The position in ``cells`` of the cell with this index."""
        wanted = tuple(int(k) for k in index)
        positions = self.__dict__.get("_positions")
        if positions is None:
            positions = {c.index: k for k, c in enumerate(self.cells)}
            object.__setattr__(self, "_positions", positions)  # frozen: a private cache
        if wanted not in positions:
            raise ExplorerError(f"the {self.partition_name} abstraction has no cell {list(wanted)}")
        return positions[wanted]

    def partition(self) -> Partition:
        """The cells as an ``explorer.partition.Partition`` (built once)."""
        cached = self.__dict__.get("_partition")
        if cached is None:
            cells = tuple(Cell(c.index, {a: c.bounds[a] for a in AXES}) for c in self.cells)
            cached = Partition(dict(self.domain), cells, self.shape)
            object.__setattr__(self, "_partition", cached)
        return cached

    def locate(self, y: npt.ArrayLike, theta: npt.ArrayLike) -> np.ndarray:
        """Position in ``cells`` of the cell holding each (y, theta); -1 outside the partition
        (``explorer.partition.Partition.locate``: half-open boxes)."""
        return self.partition().locate(y, theta)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Grid edges along y and theta of the uniform grid the partition starts from."""
        (ylo, yhi), (tlo, thi) = self.domain["y"], self.domain["theta"]
        return (np.linspace(ylo, yhi, self.shape[0] + 1), np.linspace(tlo, thi, self.shape[1] + 1))

    def test_set_names(self) -> list[str]:
        names: list[str] = []
        for cell in self.cells:
            for name in cell.precision:
                if name not in names:
                    names.append(name)
        return names

    def radius_counts(self) -> dict[str, int]:
        """How many cells have a finite radius > 0, radius 0, "inf" and none."""
        radii = [c.radius for c in self.cells]
        return {
            "positive": sum(1 for r in radii if r is not None and 0 < r < math.inf),
            "zero": sum(1 for r in radii if r == 0),
            "inf": sum(1 for r in radii if r == math.inf),
            "null": sum(1 for r in radii if r is None),
        }

    # ----------------------------------------------------------------- balls
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A (K, 2, 2), b (K, 2), radius (K,))`` over the cells; NaN where a cell has no
        fit (A, b) or no ball (radius null, 0 or no fit), inf for "inf" (built once)."""
        cached = self.__dict__.get("_arrays")
        if cached is None:
            cached = (np.stack([c.A for c in self.cells]), np.stack([c.b for c in self.cells]),
                      np.array([c.ball_radius for c in self.cells]))
            for array in cached:
                array.flags.writeable = False
            object.__setattr__(self, "_arrays", cached)
        return cached

    def centres(self, positions: np.ndarray, truths: np.ndarray) -> np.ndarray:
        """A_k z* + b_k for each row's cell position k (positions >= 0)."""
        A, b, _ = self.arrays()
        return np.einsum("nij,nj->ni", A[positions], truths) + b[positions]

    def ball_contains(self, positions: npt.ArrayLike, truths: npt.ArrayLike,
                      percepts: npt.ArrayLike, *, rtol: float = 0.0) -> np.ndarray:
        """Whether each percept lies in the safe ball of cell ``positions[n]`` at ground
        truth ``truths[n]`` (False for position -1 and for cells without a ball)."""
        positions = np.asarray(positions, np.int64).reshape(-1)
        truths = np.asarray(truths, float).reshape(-1, 2)
        percepts = np.asarray(percepts, float).reshape(-1, 2)
        if not len(positions) == len(truths) == len(percepts):
            raise ExplorerError("positions, ground truths and percepts differ in length")
        out = np.zeros(len(positions), bool)
        rows = np.flatnonzero(positions >= 0)
        if rows.size:
            k = positions[rows]
            out[rows] = in_balls(self.centres(k, truths[rows]), percepts[rows],
                                 self.arrays()[2][k], self.norm, self.percept_domain, rtol=rtol)
        return out

    def contains(self, states: npt.ArrayLike, percepts: npt.ArrayLike, *,
                 truths: npt.ArrayLike | None = None, system: Any = None,
                 rtol: float = 0.0) -> np.ndarray:
        """Whether each percept (n, 2) lies in the safe ball of its state's (n, 3) cell.

        The ground truths z* = m*(x) come from ``truths`` when given (e.g. the samples'
        d_true, psi_true), else from the system's ``ground_truth`` (``system``, default the
        system the document records: ``definition``). States outside the partition: False.
        """
        states = np.asarray(states, float).reshape(-1, 3)
        if truths is None:
            truths = (system or self.definition()).ground_truth(states)
        positions = self.locate(states[:, 1], states[:, 2])
        return self.ball_contains(positions, truths, percepts, rtol=rtol)

    # ----------------------------------------------------------------- numbers per cell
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
            out[i, j] = cell_number(cell, value, test_set)
        return out


_CBMC_NUMBER = {"proved": 1.0, "success": 1.0, "verified": 1.0,
                "failed": 0.0, "refuted": 0.0, "failure": 0.0}


def cell_number(cell: CellRecord, value: str, test_set: str | None = None) -> float:
    """One number of a cell for a map (see :meth:`Abstraction.grid`); NaN where missing."""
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
        return _CBMC_NUMBER.get(str((cell.cbmc or {}).get("result", "")).lower(), math.nan)
    raise ExplorerError(f"unknown cell value {value!r}")
