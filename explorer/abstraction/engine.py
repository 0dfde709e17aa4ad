"""ComputeAbstraction (Algorithm 1) over a whole partition: regression, radius, certificate.

Per cell: the training pairs (z*, z) whose state lies in the cell give A_i, b_i
(``regression.py``); then, in a worker, the cell's question (``problem.CellProblem``) is
answered in four steps:

1. the centre check: if the centre percept itself breaks the invariant at some state of the
   cell, there is no safe ball (``radius: null``; r_hat = 0);
2. a numpy ray scan (``scan.py``) for nearby unsafe percepts, which seeds Ipopt's starts;
3. Ipopt multi-start on every controller branch (``radius.py``): ``radius_estimate`` r_hat;
4. the interval branch and bound (``certify.py``): ``radius``, the certified value.

Cells are independent and run through the project's executor (``explorer.executor``, a local
process pool or Dask) with ``jobs`` workers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from explorer.abstraction import certify as C
from explorer.abstraction.invariant_form import DECREASE, InvariantForm, form_from_json
from explorer.abstraction.model import SCHEMA, CellRecord, radius_to_json
from explorer.abstraction.problem import PERCEPT_DOMAIN, CellProblem, check_norm
from explorer.abstraction.radius import MARGIN, estimate_radius
from explorer.abstraction.regression import MIN_SAMPLES, fit_affine
from explorer.abstraction.scan import ray_scan
from explorer.errors import ExplorerError
from explorer.partition import Cell, Partition
from explorer.systems import System, get_system, system_record

DEFAULT_STARTS = 3
DEFAULT_SEED = 0


def solve_cell(task: dict[str, Any]) -> dict[str, Any]:
    """Radius estimate and certificate of one cell (runs in a worker; plain data in and out).

    ``task`` keys: system, invariant, norm, bounds, A, b, starts, seed, and the certificate
    settings rtol, atol, max_boxes, use_ipopt.
    """
    begin = time.perf_counter()
    cpu_begin = time.process_time()
    system = get_system(task["system"])
    bounds = {k: tuple(v) for k, v in task["bounds"].items()}
    form = form_from_json(task)
    problem = CellProblem(system, task["invariant"], task["norm"], bounds,
                          np.asarray(task["A"]), np.asarray(task["b"]), form=form)
    out: dict[str, Any] = {"key": task["key"]}
    if form.sublevel:
        outside = problem.outside_form()
        share = 0.0 if outside else problem.form_share()
        out["invariant_set"] = {
            "status": "outside" if outside else ("inside" if share == 1.0 else "partial"),
            "share": share,
        }
        if outside:  # no state of the cell is asked about: not "no ball"
            out.update(
                radius=None, radius_estimate=None, branches={},
                reason="outside the invariant: no state of the cell lies in Inv_c",
                certificate={"status": "outside_invariant", "seconds": 0.0, "boxes": 0,
                             "lower_bound": None, "upper_bound": None,
                             "counterexample": None},
                scan_radius=None,
            )
            out["seconds"] = time.perf_counter() - begin
            out["cpu_seconds"] = time.process_time() - cpu_begin
            return out

    def centre_unsafe(bad: dict[str, float]) -> dict[str, Any]:
        out.update(
            radius=None,
            radius_estimate=0.0,
            reason=(
                "the centre percept itself breaks the invariant at state "
                f"y={bad['y']:.6g}, theta={bad['theta']:.6g} of the cell"
            ),
            branches={
                b: {"status": "skipped", "radius": None, "seconds": 0.0, "starts": 0,
                    "point": None, "ipopt": {}}
                for b in system.branches
            },
            certificate={"status": "centre_unsafe", "seconds": time.perf_counter() - begin,
                         "boxes": 0, "lower_bound": 0.0, "upper_bound": 0.0,
                         "counterexample": bad},
            scan_radius=0.0,
        )
        out["seconds"] = time.perf_counter() - begin
        out["cpu_seconds"] = time.process_time() - cpu_begin
        return out

    centre_bad = C.check_centre(problem)
    if centre_bad is not None:
        return centre_unsafe(centre_bad)
    cap = problem.domain_cap()
    t0 = time.perf_counter()
    scan = ray_scan(problem, cap) if cap > 0 else None
    scan_seconds = time.perf_counter() - t0
    incumbent, point = math.inf, None
    if scan is not None and scan.distance.size and scan.distance[0] == 0.0:
        c = problem.centre(scan.y[0], scan.theta[0])
        return centre_unsafe({"y": float(scan.y[0]), "theta": float(scan.theta[0]),
                              "d": float(c[0]), "psi": float(c[1])})
    if scan is not None and scan.distance.size:
        incumbent = float(scan.distance[0])
        point = {"y": float(scan.y[0]), "theta": float(scan.theta[0]),
                 "d": float(scan.percepts[0, 0]), "psi": float(scan.percepts[0, 1])}
    branches: dict[str, Any] = {}
    r_hat = math.inf
    radius_seconds = 0.0
    radius_cpu = time.process_time()
    if task.get("use_ipopt", True):
        estimate = estimate_radius(problem, starts=int(task["starts"]), scan=scan,
                                   seed=int(task["seed"]))
        branches = {k: v.to_json() for k, v in estimate.branches.items()}
        r_hat = estimate.radius
        radius_seconds = estimate.seconds
        if estimate.radius < incumbent:
            incumbent, point = estimate.radius, estimate.point
    radius_cpu = time.process_time() - radius_cpu
    cert_cpu = time.process_time()
    cert = C.certify_cell(
        problem,
        incumbent if math.isfinite(incumbent) else None,
        point,
        rtol=float(task["rtol"]), atol=float(task["atol"]), max_boxes=int(task["max_boxes"]),
    )
    cert_cpu = time.process_time() - cert_cpu
    out.update(
        radius=radius_to_json(cert.radius),
        radius_estimate=radius_to_json(r_hat) if task.get("use_ipopt", True) else None,
        branches=branches,
        certificate=cert.to_json(),
        scan_radius=radius_to_json(scan.radius) if scan is not None else None,
        radius_seconds=radius_seconds,
        scan_seconds=scan_seconds,
        radius_cpu_seconds=radius_cpu,
        certificate_cpu_seconds=cert_cpu,
    )
    if cert.radius is None:
        out["reason"] = {
            "centre_unsafe": "the centre percept itself breaks the invariant at a state of "
                             "the cell",
            "outside_domain": "the centre leaves the percept domain for some state",
        }.get(cert.status, cert.status)
    out["seconds"] = time.perf_counter() - begin
    out["cpu_seconds"] = time.process_time() - cpu_begin
    return out


def _map(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int,
         scheduler: Any, progress: Callable[[int, int], None] | None) -> list[Any]:
    """fn over items through the project's executor, in input order."""
    from explorer.executor import get_executor

    results: list[Any] = [None] * len(items)
    with get_executor(jobs, scheduler=scheduler) as executor:
        for done, (index, result) in enumerate(executor.as_completed(fn, items), start=1):
            results[index] = result
            if progress:
                progress(done, len(items))
    return results


def fit_cells(
    cells: Iterable[Cell], partition: Partition, zstar: np.ndarray, z: np.ndarray,
    states: np.ndarray, min_samples: int,
) -> dict[str, dict[str, Any]]:
    """Regression per cell: {cell key: regression JSON (+ reason)}."""
    where = partition.locate(states[:, 1], states[:, 2])
    index_of = {c.key: k for k, c in enumerate(partition.cells)}
    out = {}
    for cell in cells:
        mask = where == index_of[cell.key]
        reg = fit_affine(zstar[mask], z[mask], min_samples=min_samples)
        entry = reg.to_json()
        if reg.reason:
            entry["reason"] = reg.reason
        out[cell.key] = entry
    return out


def compute_abstraction(
    system_name: str | System,
    partition: Partition,
    zstar: np.ndarray,
    z: np.ndarray,
    states: np.ndarray,
    *,
    invariant: str = "V1",
    norm: str = "l2",
    starts: int = DEFAULT_STARTS,
    seed: int = DEFAULT_SEED,
    min_samples: int = MIN_SAMPLES,
    rtol: float = C.DEFAULT_RTOL,
    atol: float = C.DEFAULT_ATOL,
    max_boxes: int = C.DEFAULT_MAX_BOXES,
    jobs: int = 1,
    scheduler: str | None = None,
    use_ipopt: bool = True,
    progress: Callable[[int, int], None] | None = None,
    previous: dict[str, dict[str, Any]] | None = None,
    form: InvariantForm = DECREASE,
) -> dict[str, Any]:
    """The abstraction document (``abstraction.json`` minus the samples reference).

    Args:
        system_name: the system, or its spec ("gem", "FILE.py:build", ...).
        partition: the cells.
        zstar, z, states: training pairs (n, 2), (n, 2) and their states (n, 3).
        invariant, norm, starts, seed, min_samples: see the command line.
        rtol, atol, max_boxes: certificate settings (``certify.py``).
        jobs, scheduler: executor settings.
        use_ipopt: False skips Ipopt (radius_estimate null; the certificate still runs,
            seeded by the numpy scan). For tests and machines without Ipopt.
        previous: cells already solved (by key, with identical bounds and fit), reused as
            they are (adaptive refinement re-solves only new cells).
        form: the invariant form (``invariant_form.make_form``; default the paper's).
    """
    system = get_system(system_name)
    # workers load the system again from its source (plain data crosses the process line)
    source = system.source or system.name
    system.check_invariant(invariant)
    check_norm(norm)
    if starts < 1:
        raise ExplorerError(f"--starts must be at least 1, got {starts}")
    if use_ipopt:
        from explorer.abstraction.radius import require_ipopt

        require_ipopt()
    begin = time.perf_counter()
    fits = fit_cells(partition.cells, partition, zstar, z, states, min_samples)
    tasks, cells_json = [], []
    for cell in partition.cells:
        fit = fits[cell.key]
        entry: dict[str, Any] = {
            "index": list(cell.index),
            "key": cell.key,
            "bounds": {a: [float(v) for v in cell.bounds[a]] for a in ("y", "theta")},
            **{k: v for k, v in fit.items() if k != "reason"},
            "precision": {},
        }
        if "reason" in fit:
            entry.update(radius=None, radius_estimate=None, reason=fit["reason"],
                         branches={}, certificate=None)
        else:
            old = (previous or {}).get(cell.key)
            if old is not None and old.get("A") == fit["A"] and old.get("b") == fit["b"] \
                    and old.get("bounds") == entry["bounds"]:
                for k, v in old.items():
                    if k not in entry:
                        entry[k] = v
            else:
                tasks.append({
                    "key": cell.key, "system": source, "invariant": invariant,
                    "norm": norm, "bounds": entry["bounds"], "A": fit["A"], "b": fit["b"],
                    "starts": starts, "seed": seed + len(tasks), "rtol": rtol, "atol": atol,
                    "max_boxes": max_boxes, "use_ipopt": use_ipopt,
                    "invariant_form": form.to_json(),
                })
        cells_json.append(entry)
    results = {r["key"]: r for r in _map(solve_cell, tasks, jobs, scheduler, progress)}
    for entry in cells_json:
        result = results.get(entry["key"])
        if result is not None:
            entry.update({k: v for k, v in result.items() if k != "key"})
    where = partition.locate(states[:, 1], states[:, 2])
    asked = form.contains(system, invariant, states)  # the pairs the form makes a claim for
    for k, entry in enumerate(cells_json):
        mask = (where == k) & asked
        if entry.get("A") is None or not mask.any():
            entry["train_coverage"] = None
            continue
        inside = CellRecord.from_json(entry).contains(zstar[mask], z[mask], norm)
        entry["train_coverage"] = float(np.mean(inside))
    radius_times = [e.get("radius_seconds", 0.0) for e in cells_json if e["key"] in results]
    cert_times = [e["certificate"]["seconds"] for e in cells_json
                  if e["key"] in results and e.get("certificate")]
    return {
        "schema": SCHEMA,
        "system": system.name,
        "system_record": system_record(system),
        "system_description": system.describe(),
        "constants": dict(system.constants),
        "invariant": invariant,
        "invariant_form": form.to_json(),
        "norm": norm,
        "partition": {**partition.to_json(), "cells": len(partition.cells),
                      "uniform": partition.is_uniform},
        "percept_domain": {k: [float(v[0]), float(v[1])] for k, v in PERCEPT_DOMAIN.items()},
        "settings": {
            "starts": starts, "seed": seed, "min_samples": min_samples,
            "ipopt_margin": MARGIN, "certificate_rtol": rtol, "certificate_atol": atol,
            "certificate_max_boxes": max_boxes, "certificate_shrink": C.SHRINK,
            "ipopt": use_ipopt,
        },
        "timing": {
            "wall_seconds": time.perf_counter() - begin,
            "cells_solved": len(results),
            "radius_seconds_median": float(np.median(radius_times)) if radius_times else None,
            "certificate_seconds_median": float(np.median(cert_times)) if cert_times else None,
            "radius_seconds_total": float(np.sum(radius_times)),
            "certificate_seconds_total": float(np.sum(cert_times)),
            "jobs": jobs,
        },
        "cells": cells_json,
        "precision": {},
    }
