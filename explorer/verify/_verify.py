"""Checking every cell of an abstraction with CBMC, in parallel, and recording the results.

For each selected cell of ``abstraction.json``: build the harness (``_harness``), keep it as
``<folder>/cell_<key>.c``, run CBMC with a time limit (``_cbmc``) through the executor
interface (``explorer.executor.get_executor``: a local process pool or a Dask cluster; the
work function ``check_box`` is module level and its task picklable), replay a
counterexample (``_replay``) and write the cell's ``cbmc`` object into the JSON (validated
against the schema and written atomically after every cell, so an interrupted run keeps what
it decided).

A cell with no certified ball (radius null or 0, or no centre map) is SKIPPED: there is no
abstraction to check. A cell that times out is split into 2 x 2 sub-boxes (``split`` levels
deep), each checked with the same harness restricted to the sub-box and the same time limit:
the cell is VERIFIED only when every sub-box is, FAILED as soon as one sub-box is (its
counterexample is a state of the cell), and TIMEOUT otherwise. A cell whose stored result
came from the same harness text, CBMC options and split settings is reused unless ``force``;
so is each box's own run (``<folder>/<name>.verdict.json``, keyed by its harness and the
options, with the time limit it ran under, written atomically as it ends): a VERIFIED or
FAILED box is never run again, a TIMEOUT only under a larger limit, and then not the box
itself when its sub-boxes were run (they decide it). So an interrupted run, a deeper
``split`` after a shallower one, or a larger ``timeout`` after a smaller one runs only what
is still undecided, at the finest level reached.
"""

from __future__ import annotations

import hashlib
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from explorer.abstraction.invariant_form import DECREASE, InvariantForm, form_from_json
from explorer.abstraction.model import parse_radius, read_abstraction, write_abstraction
from explorer.errors import ExplorerError
from explorer.samples import read_json_object, write_json
from explorer.systems import System, get_system, system_for_document
from explorer.verify import _cbmc, _replay
from explorer.verify._harness import HarnessOptions, build_harness

DECIDED = ("VERIFIED", "FAILED")
SPLIT_LEVELS = 1
"""Default depth of the 2 x 2 splitting of a cell that timed out."""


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


def _key(source: str, options: list[str], timeout: float, split: int) -> str:
    text = "\n".join([source, *options, f"timeout={timeout}", f"split={split}"])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class BoxTask:
    """One CBMC run: a cell, or a sub-box of one (picklable, for any executor)."""

    name: str  # file stem: cell_<key>, cell_<key>_s<path>
    source: str  # the harness C
    properties: dict[str, str]  # assertion description -> "invariant" | "unsafe"
    system: str
    invariant: str
    norm: str
    A: list
    b: list
    radius: float
    mode: str
    arithmetic: str
    sat: str  # back-end name, resolved again where the task runs
    timeout: float
    form: InvariantForm = DECREASE
    perfect: bool = False  # the percept is m*(x) (``_harness.inductive_harness``)


def check_box(task: BoxTask, system: System | None = None) -> dict[str, Any]:
    """Run CBMC on one harness and replay a counterexample (runs in a worker process).

    Works in a temporary folder (a Dask worker may not share the caller's disk) and returns
    the record plus the CBMC log and JSON output for the caller to keep. ``system``: the
    system to replay with, where the caller has it (default: loaded from ``task.system``).
    """
    sat = _cbmc.backend(task.sat, task.arithmetic)
    with tempfile.TemporaryDirectory(prefix="explorer-cbmc-") as tmp:
        c_path = Path(tmp) / f"{task.name}.c"
        c_path.write_text(task.source)
        outcome = _cbmc.run(c_path, mode=task.mode, timeout=task.timeout, sat=sat)
        log = _read(c_path.with_suffix(".log"))
        output = _read(c_path.with_suffix(".json"))
    record: dict[str, Any] = {
        "result": outcome.result,
        "seconds": round(outcome.seconds, 3),
        # after a time-out the killed solver's CPU time is unknown
        "cpu_seconds": None if outcome.result == "TIMEOUT" else round(outcome.cpu_seconds, 3),
        "property": None,
        "counterexample": None,
    }
    if outcome.message:
        record["message"] = outcome.message
    if outcome.result == "FAILED":
        text = outcome.failed_description or ""
        kind = task.properties.get(text)
        if kind is None:
            kind = "encoding-range" if text.startswith("encoding") else "harness"
        record["property"] = kind
        record["failed_property"] = text
        record["counterexample"] = _replay.classify(
            system or get_system(task.system), invariant=task.invariant, norm=task.norm, A=task.A,
            b=task.b, radius=task.radius, kind=kind, values=outcome.values,
            arithmetic=task.arithmetic, form=task.form, perfect=task.perfect,
        )
    return {"record": record, "log": log, "output": output}


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


def split_bounds(bounds: dict[str, Sequence[float]]) -> list[dict[str, list[float]]]:
    """The 2 x 2 sub-boxes of a cell (y halves x theta halves); they cover it exactly."""
    (y0, y1), (t0, t1) = bounds["y"], bounds["theta"]
    ym, tm = (y0 + y1) / 2, (t0 + t1) / 2
    return [{"y": list(ys), "theta": list(ts)}
            for ys in ((y0, ym), (ym, y1)) for ts in ((t0, tm), (tm, t1))]


def combine_results(records: list[dict[str, Any]]) -> str:
    """A box's verdict from its sub-boxes': any FAILED, all VERIFIED, else ERROR/TIMEOUT."""
    results = [r["result"] for r in records]
    if "FAILED" in results:
        return "FAILED"
    if all(r == "VERIFIED" for r in results):
        return "VERIFIED"
    return "ERROR" if "ERROR" in results else "TIMEOUT"


@dataclass
class _Box:
    """A box of a cell being checked: the whole cell (path "") or a sub-box."""

    cell: dict[str, Any]
    path: str  # "" for the cell, "0".."3" its sub-boxes, "03" sub-box 3 of sub-box 0, ...
    bounds: dict[str, list[float]]
    harness: Any = None
    record: dict[str, Any] | None = None
    children: list[_Box] | None = None  # the sub-boxes that decide it, once it is split
    quarters: list[_Box] | None = None  # its 2 x 2 sub-boxes, built once (``sub_boxes``)


def verify_abstraction(
    path: Path | str,
    *,
    cells: Sequence[str] | None = None,
    timeout: float = 300.0,
    jobs: int = 2,
    options: HarnessOptions | None = None,
    sat: str = "auto",
    folder: Path | str | None = None,
    force: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    scheduler: str | None = None,
    split: int = SPLIT_LEVELS,
    system: str | None = None,
) -> dict[str, Any]:
    """Run CBMC on the cells; update ``path`` in place; return the run's summary.

    Args:
        path: abstraction.json.
        cells: cell indices like "3,4" (default: all).
        timeout: CPU seconds per CBMC run (CBMC and its SAT solver; the process group is
            killed when it has used them).
        jobs: CBMC runs at once (local process pool; ignored with a scheduler).
        options: the harness encoding (default ``HarnessOptions()``).
        sat: SAT back end, one of ``_cbmc.BACKENDS`` (``_cbmc.backend``; "auto" by default).
        folder: where the C files go (default: ``<path without .json>.cbmc/``).
        force: re-run cells whose stored result matches the harness.
        progress: called with each cell's record as it is decided.
        scheduler: a Dask scheduler address ``tcp://HOST:PORT`` (default: local processes).
        split: how many times a box that timed out is split into 2 x 2 sub-boxes (0: never).
        system: where to load the system from instead of the source the file records
            (``--system``); its definition must hash as recorded.
    """
    from explorer.executor import get_executor

    options = options or HarnessOptions()
    path = Path(path).resolve()
    doc = read_abstraction(path)
    system = system_for_document(doc, system)  # a moved or changed system: say so first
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
    if split < 0:
        raise ExplorerError(f"--split must be 0 or more, got {split}")
    invariant, norm = doc["invariant"], doc["norm"]
    form = form_from_json(doc)
    percept_domain = doc.get("percept_domain")
    folder = Path(folder) if folder else path.with_suffix(".cbmc")
    folder.mkdir(parents=True, exist_ok=True)
    chosen = select_cells(doc, cells)
    cbmc_options = [*_cbmc.BASE_OPTIONS, backend.name, options.name, options.mode]

    def file_name(box: _Box) -> str:
        key = cell_key(box.cell)
        return f"cell_{key}" + (f"_s{box.path}" if box.path else "")

    def new_box(cell: dict[str, Any], box_path: str, bounds: dict[str, list[float]]) -> _Box:
        """A box with its harness, kept as ``<folder>/<file_name>.c``."""
        label = f"cell {cell_key(cell)}" + (f" sub-box {box_path}" if box_path else "")
        box = _Box(cell, box_path, bounds)
        box.harness = build_harness(
            system, invariant=invariant, norm=norm, bounds=bounds, A=cell["A"], b=cell["b"],
            radius=parse_radius(cell["radius"]), percept_domain=percept_domain,
            options=options, title=f"{path.name} {label}", form=form,
        )
        (folder / f"{file_name(box)}.c").write_text(box.harness.source)
        return box

    def task_for(box: _Box) -> BoxTask:
        cell = box.cell
        return BoxTask(
            name=file_name(box), source=box.harness.source,
            properties=dict(box.harness.properties), system=system.source or system.name,
            invariant=invariant, norm=norm, A=cell["A"], b=cell["b"],
            radius=parse_radius(cell["radius"]), mode=options.mode,
            arithmetic=options.arithmetic, sat=backend.name, timeout=timeout, form=form,
        )

    pending: list[_Box] = []
    run_keys: dict[int, str] = {}  # id(cell) -> key, for the cells still to decide
    for cell in chosen:
        radius = parse_radius(cell.get("radius"))
        reason = None
        if cell.get("A") is None or cell.get("b") is None:
            reason = "no centre map (A, b): nothing to check"
        elif radius is None:
            reason = "no certified ball (radius null): nothing to check"
        elif radius == 0:
            reason = "no certified ball (radius 0: only the exact centre): nothing to check"
        if reason is not None:
            cell["cbmc"] = {"result": "SKIPPED", "seconds": 0.0, "cpu_seconds": None,
                            "property": None, "counterexample": None, "reason": reason,
                            "encoding": None, "harness": None}
            continue
        bounds = {a: [float(v) for v in cell["bounds"][a]] for a in ("y", "theta")}
        box = new_box(cell, "", bounds)
        run_key = _key(box.harness.source, cbmc_options, timeout, split)
        old = cell.get("cbmc") or {}
        if not force and old.get("key") == run_key and old.get("result") in DECIDED:
            continue
        run_keys[id(cell)] = run_key
        pending.append(box)

    started = time.monotonic()

    def finish(root: _Box) -> None:
        """The cell's record from its box tree; into the document, the file and progress."""
        cell = root.cell
        record = _tree_record(root)
        record.update(
            encoding={**root.harness.encoding_summary(), "backend": backend.description},
            harness=os.path.relpath(folder / f"{file_name(root)}.c", path.parent),
            log=os.path.relpath(folder / f"{file_name(root)}.log", path.parent),
            key=run_keys.pop(id(cell)),
            timeout=timeout,
            split=split,
        )
        cell["cbmc"] = record
        write_abstraction(path, doc)
        if progress is not None:
            progress({"cell": cell, **record})

    def sub_boxes(box: _Box) -> list[_Box]:
        """The box's 2 x 2 sub-boxes with their harnesses, built on first use."""
        if box.quarters is None:
            box.quarters = [new_box(box.cell, f"{box.path}{k}", sub)
                            for k, sub in enumerate(split_bounds(box.bounds))]
        return box.quarters

    def box_key(box: _Box) -> str:
        """What a box's own verdict depends on: its harness and the options (not its split
        depth, and not the time limit: VERIFIED and FAILED hold under any limit)."""
        return _key(box.harness.source, cbmc_options, 0.0, 0)

    def stored(box: _Box) -> dict[str, Any] | None:
        """``<name>.verdict.json`` of an earlier run of the box, if of the same key."""
        try:
            data = read_json_object(folder / f"{file_name(box)}.verdict.json")
        except ExplorerError:
            return None
        return None if force or data.get("key") != box_key(box) else data

    def stored_record(box: _Box, level: int) -> dict[str, Any] | None:
        """The box's earlier record where it still holds: a verdict; a TIMEOUT under at
        least this limit; or a TIMEOUT under a smaller one whose sub-boxes have records
        (it is not run again: its sub-boxes, run again where they timed out, decide it)."""
        data = stored(box)
        if data is None:
            return None
        record = data["record"]
        if record["result"] in DECIDED:
            return record
        if record["result"] == "TIMEOUT" and float(data.get("limit", 0.0)) >= timeout:
            return record
        if record["result"] == "TIMEOUT" and level < split and any(
                stored(child) is not None for child in sub_boxes(box)):
            return record
        return None

    def settle(box: _Box, record: dict[str, Any], level: int, running: dict[int, int],
               following: list[_Box]) -> None:
        """Take a box's record in round ``level``: split it (its sub-boxes go to
        ``following``) or, when it was its cell's last box of the round (``running`` counts
        them), decide the cell."""
        box.record = record
        if record["result"] == "TIMEOUT" and level < split:
            # split what timed out, one level deeper, for the next round
            box.children = sub_boxes(box)
            following.extend(box.children)
        running[id(box.cell)] -= 1
        if running[id(box.cell)] == 0 and not any(
            child.cell is box.cell for child in following
        ):
            finish(roots_by_cell[id(box.cell)])

    roots_by_cell = {id(box.cell): box for box in pending}
    executor = get_executor(jobs, scheduler)
    with executor:
        level = 0
        while pending:
            # boxes of each cell still to settle in this round; a cell is decided (and
            # written, and reported) as soon as its last box is in and none is split
            running: dict[int, int] = {}
            for box in pending:
                running[id(box.cell)] = running.get(id(box.cell), 0) + 1
            following: list[_Box] = []
            # a box whose earlier record still holds (stored_record) is not run again:
            # only the others go to CBMC
            to_run = []
            for box in pending:
                record = stored_record(box, level)
                if record is None:
                    to_run.append(box)
                else:
                    settle(box, record, level, running, following)
            tasks = [task_for(box) for box in to_run]
            for index, result in executor.as_completed(check_box, tasks):
                box = to_run[index]
                (folder / f"{file_name(box)}.log").write_text(result["log"])
                (folder / f"{file_name(box)}.json").write_text(result["output"])
                write_json(folder / f"{file_name(box)}.verdict.json",
                           {"key": box_key(box), "limit": timeout,
                            "record": result["record"]})
                settle(box, result["record"], level, running, following)
            pending = following
            level += 1
    wall = time.monotonic() - started
    summary = summarise(doc, chosen, wall=wall, jobs=executor.jobs)
    summary.update(
        cbmc=version, backend=backend.description, encoding=options.name,
        claim=build_claim(options, form, system, invariant), timeout=timeout, split=split,
        folder=str(folder),
    )
    doc["cbmc"] = summary
    write_abstraction(path, doc)
    return summary


def _tree_record(box: _Box) -> dict[str, Any]:
    """A box's record: its own run, or (after a time-out) its sub-boxes' combined."""
    own = dict(box.record)
    if not box.children:
        return own
    subs = [_tree_record(child) for child in box.children]
    result = combine_results(subs)
    failed = next((s for s in subs if s["result"] == "FAILED"), None)
    # CPU seconds of the sub-box runs (the timed-out run's own CPU time is unknown)
    cpu = [s.get("cpu_seconds") for s in subs]
    return {
        "result": result,
        # every CBMC run of the cell: the whole cell's that timed out, then the sub-boxes'
        "seconds": round(own["seconds"] + sum(s["seconds"] for s in subs), 3),
        "cpu_seconds": None if None in cpu else round(sum(cpu), 3),
        "property": failed["property"] if failed else None,
        "counterexample": failed["counterexample"] if failed else None,
        **({"failed_property": failed["failed_property"]} if failed else {}),
        "subboxes": [
            {"box": child.path, "bounds": child.bounds,
             **{k: v for k, v in sub.items() if k != "counterexample"}}
            for child, sub in zip(box.children, subs)
        ],
    }


def build_claim(options: HarnessOptions, form: InvariantForm = DECREASE,
                system: System | None = None, invariant: str | None = None) -> str:
    """The claim of a run (with the system and invariant: whether it checks by increments)."""
    from explorer.verify._harness import claim, uses_increments

    increments = system is not None and invariant is not None and uses_increments(
        options, form, system, invariant)
    return claim(options, form, increments=increments)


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
    by_property: dict[str, int] = {}  # which assertion failed: invariant, unsafe, ...
    for record in records:
        if record.get("result") == "FAILED":
            name = record.get("property") or "unknown"
            by_property[name] = by_property.get(name, 0) + 1
    return {
        "cells": len(chosen),
        "counts": counts,
        "failed_real": real,
        "failed_artefact": counts.get("FAILED", 0) - real,
        "failed_property": by_property,
        "seconds_median": statistics.median(ran) if ran else None,
        "seconds_max": max(ran) if ran else None,
        "seconds_total": sum(ran),
        "cpu_seconds_median": statistics.median(cpu) if cpu else None,
        "cpu_seconds_max": max(cpu) if cpu else None,
        "cpu_seconds_total": sum(cpu),
        "wall_seconds": round(wall, 3),
        "jobs": jobs,
    }
