"""Does a smaller training set give the same abstraction? Fits at several counts per cell.

    .venv/bin/python benchmarks/bench_train_count.py SAMPLES [SAMPLES ...] --system agbot \\
        --partition 5x5 --per-cell 300,100,50 [--invariant V1] [--jobs 2] [--json OUT]

``SAMPLES``: perceived samples folders of one system (``explorer run``'s
``steps/perceive-*/samples``; rows of any split, every row an independent draw uniform in
its data cell). The rows are pooled and located in ``--partition``'s cells; each cell's
rows are put in one order (by the sha256 of their seed), and the abstraction at count n
is fitted (``explorer.abstraction.engine.compute_abstraction``: regression, Ipopt radius,
certificate) on each cell's first n rows, so a smaller count's rows are a subset of a
larger one's. Each count is compared with the largest: per cell fitted at both, the
largest change of A and of b, and of the centre A z* + b over the cell's training z*
(also in radii of the largest count's ball); the certified radii (median relative
change); the cells with a certified ball, and those that have one at one count only.
Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.model import parse_radius
from explorer.abstraction.training import training_pairs
from explorer.partition import uniform_grid
from explorer.samples import Samples, concat, read_samples
from explorer.systems import get_system


def pooled(folders: list[str]) -> Samples:
    """Every row of the folders, labelled as training rows."""
    table = concat([read_samples(folder)[0] for folder in folders])
    return Samples.from_columns(**{**table.columns(), "split": ["train"] * len(table)})


def per_cell_rows(table: Samples, partition, count: int) -> np.ndarray:
    """The first ``count`` rows of each cell in the seed-hash order (all when fewer)."""
    where = partition.locate(table.y, table.theta)
    rank = np.array([int.from_bytes(hashlib.sha256(str(int(s)).encode()).digest()[:8],
                                    "little") for s in table.seed], np.uint64)
    chosen = []
    for k in range(len(partition.cells)):
        rows = np.flatnonzero(where == k)
        chosen.append(rows[np.argsort(rank[rows], kind="stable")][:count])
    return np.sort(np.concatenate(chosen))


def fit(table: Samples, system: str, partition, count: int, invariant: str,
        jobs: int) -> tuple[dict, float]:
    states, zstar, z, _ = training_pairs(table.take(per_cell_rows(table, partition, count)))
    begin = time.perf_counter()
    document = compute_abstraction(system, partition, zstar, z, states, invariant=invariant,
                                   jobs=jobs)
    return document, time.perf_counter() - begin


def compare(reference: dict, other: dict, table: Samples, partition) -> dict:
    """``other`` against ``reference``, cell by cell."""
    where = partition.locate(table.y, table.theta)
    zstar = table.ground_truth()
    d_a, d_b, d_centre, d_radius, d_share = [], [], [], [], []
    ball_ref = ball_other = differ = 0
    for k, (a, b) in enumerate(zip(reference["cells"], other["cells"])):
        ra, rb = parse_radius(a.get("radius")), parse_radius(b.get("radius"))
        has_a, has_b = bool(ra and ra > 0), bool(rb and rb > 0)
        ball_ref, ball_other, differ = ball_ref + has_a, ball_other + has_b, differ + (has_a != has_b)
        if not (a.get("A") and b.get("A")):
            continue
        A_a, A_b = np.array(a["A"]), np.array(b["A"])
        b_a, b_b = np.array(a["b"]), np.array(b["b"])
        d_a.append(float(np.abs(A_a - A_b).max()))
        d_b.append(float(np.abs(b_a - b_b).max()))
        points = zstar[where == k]
        shift = points @ (A_a - A_b).T + (b_a - b_b)
        d_centre.append(float(np.linalg.norm(shift, axis=1).max()))
        if has_a and has_b and np.isfinite(ra) and np.isfinite(rb):
            d_radius.append(abs(rb - ra) / ra)
            d_share.append(d_centre[-1] / ra)  # the centre's move in radii of the ball
    radii = [r for r in (parse_radius(c.get("radius")) for c in reference["cells"])
             if r and 0 < r < np.inf]
    summary = {"cells_fitted_both": len(d_a), "ball_reference": ball_ref, "ball": ball_other,
               "ball_differs": differ,
               "reference_median_radius": round(float(np.median(radii)), 4) if radii else None}
    for name, values in (("max_dA", d_a), ("max_db", d_b), ("max_centre_shift", d_centre),
                         ("radius_relative_change", d_radius),
                         ("centre_shift_over_radius", d_share)):
        summary[name] = {"median": round(float(np.median(values)), 4),
                         "max": round(float(np.max(values)), 4)} if values else None
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("samples", nargs="+", help="perceived samples folders (one system)")
    parser.add_argument("--system", required=True)
    parser.add_argument("--partition", required=True, help="NxM")
    parser.add_argument("--per-cell", default="300,100,50", help="counts, largest first")
    parser.add_argument("--invariant", default="V1")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None, help="also write results here")
    args = parser.parse_args()
    counts = sorted({int(c) for c in args.per_cell.split(",")}, reverse=True)
    partition = uniform_grid(get_system(args.system).domain, args.partition)
    table = pooled(args.samples)
    located = np.bincount(partition.locate(table.y, table.theta), minlength=len(partition.cells))
    results = {"rows_per_cell": {"min": int(located.min()), "max": int(located.max())},
               "load_average_before": round(os.getloadavg()[0], 2), "counts": {}}
    documents = {}
    for count in counts:
        documents[count], wall = fit(table, args.system, partition, count, args.invariant,
                                     args.jobs)
        results["counts"][count] = {"wall_s": round(wall, 1)}
        if count != counts[0]:
            results["counts"][count].update(compare(documents[counts[0]], documents[count],
                                                    table, partition))
        print(json.dumps({count: results["counts"][count]}), flush=True)
    results["load_average_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(results, indent=2))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
