"""``explorer corners ABSTRACTION --out DIR``: the worst percepts of chosen cells.

    explorer corners abstraction.json --out corners/                  # 4 worst-measured pairs
    explorer corners abstraction.json --cells 4,4 0,3 --env field=late --budget 60 --out corners/

Per (cell, environment), a seeded CMA-ES search over the state in the cell, the position
along the row or road and the scene's lighting jitter for the percept furthest outside the
cell's safe ball, under a budget of renders; as many uniform draws are the comparison.
Writes DIR/corners.json (both methods' renders to the first failure, worst margin and
witness per pair) and DIR/images (each witness's image); a witness re-renders from its
record. Witnesses are not uniform samples: no precision estimate counts them
(``explorer.envelope.corners``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from explorer.cli._common import add_model_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json (read only)")
    parser.add_argument("--cells", nargs="+", default=None, metavar="I,J",
                        help="cells to search, e.g. 4,4 0,3 (default: the --pairs pairs of "
                             "cells with a ball and the lowest measured precision)")
    parser.add_argument("--env", nargs="+", default=None, metavar="NAME=VALUE",
                        help="environments, e.g. field=late (default: every environment of "
                             "the scene)")
    parser.add_argument("--pairs", type=int, default=4,
                        help="without --cells: how many (cell, environment) pairs (4)")
    parser.add_argument("--budget", type=int, default=40,
                        help="renders per pair for the search, and as many uniform draws "
                             "to compare with (40)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search and draws (0)")
    parser.add_argument("--popsize", type=int, default=5,
                        help="CMA-ES population (5); its first step is half of each axis")
    parser.add_argument("--patience", type=int, default=3,
                        help="generations without a new worst before CMA-ES starts again "
                             "from a random point (3; 0: never)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    add_model_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no line per pair")


def _found(method: dict[str, Any]) -> str:
    first = method["first_failure"]
    worst = "none" if method["worst"] is None else f"{method['worst']:.3g}"
    where = f"first failure at render {first}" if first else "no failure"
    return f"worst {worst}, {where} of {method['renders']}"


def main(args: argparse.Namespace) -> int:
    from explorer.envelope.corners import CornersConfig, run_corners

    def report(row: dict[str, Any]) -> None:
        if not args.quiet:
            print(f"  cell {row['cell']} {row['environment']}: CMA-ES {_found(row['search'])}; "
                  f"uniform {_found(row['uniform'])}")

    start = time.perf_counter()
    config = CornersConfig(budget=args.budget, seed=args.seed, pairs=args.pairs,
                           popsize=args.popsize, patience=args.patience)
    document = run_corners(args.abstraction, args.out, config, envs=args.env, cells=args.cells,
                           model=args.model, weights=args.weights,
                           model_config=args.model_config, progress=report)
    rows = document["pairs"]
    search = sum(r["search"]["first_failure"] is not None for r in rows)
    uniform = sum(r["uniform"]["first_failure"] is not None for r in rows)
    renders = sum(r["search"]["renders"] + r["uniform"]["renders"] for r in rows)
    print(f"explorer corners: {len(rows)} pairs, a failure found in {search} by CMA-ES and in "
          f"{uniform} by uniform sampling; {renders} renders in "
          f"{time.perf_counter() - start:.0f} s -> {args.out} (corners.json, images/)")
    return 0
