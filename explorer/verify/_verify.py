"""Checking every cell of an abstraction with CBMC, in parallel, and recording the results.

For each selected cell of ``abstraction.json``: build the harness (``_harness``), keep it as
``<folder>/cell_<key>.c``, run CBMC with a time limit (``_cbmc``), replay a counterexample
(``_replay``) and write the cell's ``cbmc`` object into the JSON (atomically, after every
cell, so an interrupted run keeps what it decided). A cell whose radius is null is SKIPPED.
A cell whose stored result came from the same harness text and CBMC options is reused
unless ``force``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import statistics
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from explorer.errors import ExplorerError
from explorer.systems import get_system
from explorer.verify import _cbmc, _replay
from explorer.verify._harness import HarnessOptions, build_harness

SCHEMA = "explorer.abstraction/1"
DECIDED = ("VERIFIED", "FAILED")


def load(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ExplorerError(f"no such abstraction file: {path}") from None
    except json.JSONDecodeError as error:
        raise ExplorerError(f"{path} is not JSON: {error}") from None
    if doc.get("schema") != SCHEMA:
        raise ExplorerError(f"{path}: schema {doc.get('schema')!r}, expected {SCHEMA!r}")
    for key in ("system", "invariant", "norm", "cells"):
        if key not in doc:
            raise ExplorerError(f"{path}: missing key {key!r}")
    return doc


def write_atomic(path: Path, doc: dict[str, Any]) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(doc, handle, indent=1, allow_nan=False)
            handle.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def parse_radius(value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() in ("inf", "+inf", "infinity"):
            return math.inf
        raise ExplorerError(f"bad radius {value!r}")
    radius = float(value)
    if math.isnan(radius) or radius < 0:
        raise ExplorerError(f"bad radius {value!r}")
    return radius


def cell_key(cell: dict[str, Any]) -> str:
    return cell.get("key") or "_".join(str(k) for k in cell["index"])


def select_cells(doc: dict[str, Any], wanted: Sequence[str] | None) -> list[dict[str, Any]]:
    """Cells named like ``3,4`` (grid index), all when ``wanted`` is empty."""
    cells = doc["cells"]
    if not wanted:
        return list(cells)
    by_index = {tuple(int(k) for k in cell["index"]): cell for cell in cells}
    chosen = []
    for text in wanted:
        try:
            index = tuple(int(part) for part in str(text).replace("_", ",").split(","))
        except ValueError:
            raise ExplorerError(f"bad cell {text!r}: expected I,J (e.g. 3,4)") from None
        if index not in by_index:
            raise ExplorerError(f"the abstraction has no cell {text!r}")
        chosen.append(by_index[index])
    return chosen


def _key(source: str, options: list[str], timeout: float) -> str:
    text = "\n".join([source, *options, f"timeout={timeout}"])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def verify_abstraction(
    path: Path | str,
    *,
    cells: Sequence[str] | None = None,
    timeout: float = 300.0,
    jobs: int = 2,
    options: HarnessOptions = HarnessOptions(),
    sat: str = "auto",
    folder: Path | str | None = None,
    force: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run CBMC on the cells; update ``path`` in place; return the run's summary.

    Args:
        path: abstraction.json.
        cells: cell indices like "3,4" (default: all).
        timeout: seconds per cell (the CBMC process group is killed after it).
        jobs: cells checked at once.
        options: the harness encoding.
        sat: SAT back end, "auto" (kissat if installed), "kissat" or "minisat".
        folder: where the C files go (default: ``<path without .json>.cbmc/``).
        force: re-run cells whose stored result matches the harness.
        progress: called with each cell's record as it finishes.
    """
    path = Path(path).resolve()
    doc = load(path)
    version = _cbmc.cbmc_version()  # raises MissingToolError with the set-up command
    backend = _cbmc.backend(sat, options.arithmetic)
    if options.mode == "contract":
        from explorer import tools

        tools.goto_cc_path()
        tools.goto_instrument_path()
    if jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, got {jobs}")
    if not timeout > 0:
        raise ExplorerError(f"--timeout must be positive, got {timeout}")
    system = get_system(doc["system"])
    invariant, norm = doc["invariant"], doc["norm"]
    percept_domain = doc.get("percept_domain")
    folder = Path(folder) if folder else path.with_suffix(".cbmc")
    folder.mkdir(parents=True, exist_ok=True)
    chosen = select_cells(doc, cells)
    cbmc_options = [*_cbmc.BASE_OPTIONS, backend.name, options.name, options.mode]

    tasks = []
    for cell in chosen:
        key = cell_key(cell)
        radius = parse_radius(cell.get("radius"))
        if radius is None or cell.get("A") is None or cell.get("b") is None:
            cell["cbmc"] = {"result": "SKIPPED", "seconds": 0.0, "counterexample": None,
                            "reason": "no radius" if radius is None else "no centre map",
                            "encoding": None, "harness": None}
            continue
        harness = build_harness(
            system, invariant=invariant, norm=norm, bounds=cell["bounds"], A=cell["A"],
            b=cell["b"], radius=radius, percept_domain=percept_domain, options=options,
            title=f"{path.name} cell {key}",
        )
        c_path = folder / f"cell_{key}.c"
        c_path.write_text(harness.source)
        run_key = _key(harness.source, cbmc_options, timeout)
        old = cell.get("cbmc") or {}
        if not force and old.get("key") == run_key and old.get("result") in DECIDED:
            continue
        tasks.append((cell, harness, c_path, run_key, radius))

    lock = threading.Lock()
    started = time.monotonic()

    def check(task):
        cell, harness, c_path, run_key, radius = task
        outcome = _cbmc.run(c_path, mode=options.mode, timeout=timeout, sat=backend)
        record: dict[str, Any] = {
            "result": outcome.result,
            "seconds": round(outcome.seconds, 3),
            # after a time-out the killed solver's CPU time is unknown
            "cpu_seconds": None if outcome.result == "TIMEOUT" else round(outcome.cpu_seconds, 3),
            "counterexample": None,
            "encoding": harness.encoding_summary(),
            "harness": os.path.relpath(c_path, path.parent),
            "key": run_key,
            "timeout": timeout,
        }
        if outcome.message:
            record["message"] = outcome.message
        if outcome.result == "FAILED":
            kind = harness.properties.get(outcome.failed_description or "", None)
            if kind is None:
                text = outcome.failed_description or ""
                kind = "encoding-range" if text.startswith("encoding") else "harness"
            record["failed_property"] = outcome.failed_description
            record["counterexample"] = _replay.classify(
                system, invariant=invariant, norm=norm, A=cell["A"], b=cell["b"],
                radius=radius, kind=kind, values=outcome.values,
                arithmetic=options.arithmetic,
            )
        return cell, record

    if tasks:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(check, task) for task in tasks]
            for future in as_completed(futures):
                cell, record = future.result()
                with lock:
                    cell["cbmc"] = record
                    write_atomic(path, doc)
                if progress is not None:
                    progress({"cell": cell, **record})
    wall = time.monotonic() - started
    summary = summarise(doc, chosen, wall=wall, jobs=jobs)
    summary.update(
        cbmc=version, backend=backend.description, encoding=options.name,
        claim=build_claim(options), timeout=timeout, folder=str(folder),
    )
    doc["cbmc"] = summary
    write_atomic(path, doc)
    return summary


def build_claim(options: HarnessOptions) -> str:
    from explorer.verify._harness import claim

    return claim(options)


def summarise(doc: dict[str, Any], chosen: list[dict[str, Any]], *, wall: float,
              jobs: int) -> dict[str, Any]:
    records = [cell.get("cbmc") or {} for cell in chosen]
    counts: dict[str, int] = {}
    for record in records:
        result = record.get("result", "NOT RUN")
        counts[result] = counts.get(result, 0) + 1
    ran = [r["seconds"] for r in records if r.get("result") not in (None, "SKIPPED")]
    cpu = [r["cpu_seconds"] for r in records
           if r.get("result") not in (None, "SKIPPED") and r.get("cpu_seconds") is not None]
    real = sum(1 for r in records if (r.get("counterexample") or {}).get("replay") == "real")
    return {
        "cells": len(chosen),
        "counts": counts,
        "failed_real": real,
        "failed_artefact": counts.get("FAILED", 0) - real,
        "seconds_median": statistics.median(ran) if ran else None,
        "seconds_max": max(ran) if ran else None,
        "seconds_total": sum(ran),
        "cpu_seconds_median": statistics.median(cpu) if cpu else None,
        "cpu_seconds_max": max(cpu) if cpu else None,
        "cpu_seconds_total": sum(cpu),
        "wall_seconds": round(wall, 3),
        "jobs": jobs,
    }
