"""Samples from a CSV file (``explorer import``).

The CSV has the header ``split,x,y,theta,env,d_true,psi_true,d,psi`` (any column order;
``split`` may be missing, and an empty split means ``train``; ``env`` is any label). Every
row is checked; a row is bad when a value is missing, not a finite number, its split is not
train or test, or its state (y, theta) lies outside the system's domain. Bad rows are
reported with their line numbers (the header is line 1), and the import fails unless
``--drop-bad`` is given (then they are left out and listed in the manifest).

Each sample's ``cell`` is its cell in the system's finest default partition (e.g. 20x20 for
agbot); ``seed`` is -1 (no image to re-render). Rows whose ground truth differs from the
system's m*(x) are imported as they are, with a warning: regression and precision use the
file's d_true, psi_true, while radii use m*(x).
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from explorer.errors import ExplorerError

if TYPE_CHECKING:
    from explorer.systems import System

REQUIRED = ("x", "y", "theta", "env", "d_true", "psi_true", "d", "psi")
NUMERIC = ("x", "y", "theta", "d_true", "psi_true", "d", "psi")
OPTIONAL = ("split",)
SHOW_BAD = 20
TRUTH_TOLERANCE = 1e-6

@dataclass
class CsvImport:
    """Rows read from a CSV: good columns and bad lines (line number, problem)."""

    columns: dict[str, list[Any]] = field(default_factory=dict)
    lines: list[int] = field(default_factory=list)
    bad: list[tuple[int, str]] = field(default_factory=list)
    extra_columns: list[str] = field(default_factory=list)


def read_csv(path: str | Path, system_name: str | System) -> CsvImport:
    """Parse and check a samples CSV (see the module docstring); never raises for bad rows."""
    import numpy as np

    from explorer.systems import get_system

    system = get_system(system_name)
    path = Path(path)
    if not path.is_file():
        raise ExplorerError(f"no CSV file at {path}")
    out = CsvImport(columns={name: [] for name in ("split", *REQUIRED)})
    try:
        handle = path.open(newline="", encoding="utf-8-sig")
    except OSError as error:
        raise ExplorerError(f"cannot read {path}: {error}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise ExplorerError(f"{path} is empty: expected a header line "
                                f"split,{','.join(REQUIRED)}") from None
        except csv.Error as error:
            raise ExplorerError(f"{path}: line 1: {error}") from None
        header = [h.strip() for h in header]
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise ExplorerError(
                f"{path}: line 1: the header lacks the column(s) {', '.join(missing)} "
                f"(expected split,{','.join(REQUIRED)})"
            )
        duplicated = sorted({h for h in header if header.count(h) > 1})
        if duplicated:
            raise ExplorerError(f"{path}: line 1: duplicated column(s) {', '.join(duplicated)}")
        position = {h: k for k, h in enumerate(header)}
        out.extra_columns = [h for h in header if h not in REQUIRED + OPTIONAL]
        (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
        while True:
            try:
                row = next(reader)
            except StopIteration:
                break
            except csv.Error as error:
                out.bad.append((reader.line_num, f"unreadable CSV ({error})"))
                continue
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                what = "missing values" if len(row) < len(header) else "extra values"
                out.bad.append((line, (f"{what}: {len(row)} fields, the header has "
                                       f"{len(header)}")))
                continue
            values: dict[str, Any] = {}
            problems = []
            for name in NUMERIC:
                text = row[position[name]].strip()
                try:
                    value = float(text)
                except ValueError:
                    problems.append(f"{name}={text!r} is not a number")
                    continue
                if not math.isfinite(value):
                    problems.append(f"{name}={text!r} is not finite")
                    continue
                values[name] = value
            split = row[position["split"]].strip() if "split" in position else ""
            split = split or "train"
            if split not in ("train", "test"):
                problems.append(f"split={split!r} is neither train nor test")
            if not problems:
                y, theta = values["y"], values["theta"]
                if not (ylo <= y <= yhi and tlo <= theta <= thi):
                    problems.append(
                        f"state y={y:g}, theta={theta:g} lies outside the {system.name} "
                        f"domain y in [{ylo:g}, {yhi:g}], theta in [{tlo:.6g}, {thi:.6g}]"
                    )
            if problems:
                out.bad.append((line, "; ".join(problems)))
                continue
            out.columns["split"].append(split)
            out.columns["env"].append(row[position["env"]].strip())
            for name in NUMERIC:
                out.columns[name].append(values[name])
            out.lines.append(line)
    for name in NUMERIC:
        out.columns[name] = np.asarray(out.columns[name], dtype=float)
    return out


def format_bad(bad: list[tuple[int, str]], limit: int = SHOW_BAD) -> str:
    lines = [f"  line {line}: {problem}" for line, problem in bad[:limit]]
    if len(bad) > limit:
        lines.append(f"  ... and {len(bad) - limit} more bad lines")
    return "\n".join(lines)


def import_csv(path: str | Path, system_name: str | System, out: str | Path, *,
               drop_bad: bool = False, warn=print) -> dict[str, Any]:
    """Import a CSV into a samples folder; returns the manifest written."""
    import numpy as np

    from explorer.partition import uniform_grid
    from explorer.samples import Samples, write_samples
    from explorer.systems import get_system, system_record

    system = get_system(system_name)
    parsed = read_csv(path, system)
    if parsed.bad and not drop_bad:
        raise ExplorerError(
            f"{path}: {len(parsed.bad)} bad line(s); fix them or pass --drop-bad to leave "
            f"them out:\n{format_bad(parsed.bad)}"
        )
    if parsed.bad:
        warn(f"explorer import: leaving out {len(parsed.bad)} bad line(s):\n"
             f"{format_bad(parsed.bad)}")
    if parsed.extra_columns:
        warn(f"explorer import: ignoring unknown column(s) {', '.join(parsed.extra_columns)}")
    cols = parsed.columns
    n = len(parsed.lines)
    if n == 0:
        raise ExplorerError(f"{path}: no usable rows")
    states = np.stack([cols["x"], cols["y"], cols["theta"]], axis=1)
    truth = system.ground_truth(states).reshape(-1, 2)
    given = np.stack([cols["d_true"], cols["psi_true"]], axis=1)
    differ = int((np.abs(truth - given).max(axis=1) > TRUTH_TOLERANCE).sum())
    if differ:
        warn(f"explorer import: {differ} row(s) have d_true, psi_true that differ from the "
             f"system's m*(x) by more than {TRUTH_TOLERANCE:g}; regression and precision use "
             "the file's values, radii use m*(x)")
    partition = uniform_grid(system.domain, system.partitions[-1])
    where = partition.locate(cols["y"], cols["theta"])
    cell = [partition.cells[k].key for k in where]
    samples = Samples.from_columns(
        split=np.asarray(cols["split"]), cell=np.asarray(cell), x=cols["x"], y=cols["y"],
        theta=cols["theta"], env=np.asarray(cols["env"]), d_true=cols["d_true"],
        psi_true=cols["psi_true"], d=cols["d"], psi=cols["psi"],
    )
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    manifest = {
        "system": system.name,
        "system_record": system_record(system),
        "partition": partition.name,
        "source": {
            "kind": "csv",
            "file": str(Path(path).resolve()),
            "sha256": digest,
            "rows": n,
            "dropped_lines": [line for line, _ in parsed.bad],
            "truth_differs": differ,
        },
    }
    return write_samples(out, samples, manifest)
