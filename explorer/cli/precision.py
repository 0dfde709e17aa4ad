"""``explorer precision abstraction.json --samples DIR --name NAME --out heatmap.png``.

Per cell, the share of test pairs (z*, z) of the samples (``--split``, default test;
optionally one environment, ``--env``) whose percept lies inside the cell's certified ball.
Writes the values into the abstraction (``cells[k].precision.NAME`` and the summary
``precision.NAME``; the file is rewritten atomically and validated) and draws the heatmap.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.errors import ExplorerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json (updated in place)")
    parser.add_argument("--samples", type=Path, required=True, help="samples folder")
    parser.add_argument("--split", default="test", help="train or test (default test)")
    parser.add_argument("--env", default=None,
                        help="only this environment: a label or part of one, e.g. road=2lane")
    parser.add_argument("--name", required=True,
                        help="name of this test set in the abstraction, e.g. two_lane")
    parser.add_argument("--out", type=Path, required=True, help="heatmap PNG to write")



def main(args: argparse.Namespace) -> int:
    from explorer.abstraction.heatmap import write_heatmap
    from explorer.abstraction.io import read_abstraction, write_abstraction
    from explorer.abstraction.precision import (
        add_precision,
        cell_precision,
        check_name,
        select_rows,
    )
    from explorer.cli._common import resolve_system

    name = check_name(args.name)
    document = read_abstraction(args.abstraction)
    from explorer.samples import read_samples

    samples, manifest = read_samples(args.samples)
    if manifest.get("system") is not None:
        resolve_system(document["system"], manifest)
    table = select_rows(samples, args.split, args.env)
    if len(table) == 0:
        what = f"split {args.split}" + (f" and env {args.env}" if args.env else "")
        raise ExplorerError(f"the samples hold no rows of {what}")
    per_cell = cell_precision(document, table.states(), table.ground_truth(), table.percepts(),
                              table.flag)
    summary = add_precision(document, name, per_cell, {
        "split": args.split,
        "env": args.env,
        "samples": {"path": str(Path(args.samples).resolve()),
                    "hash": manifest.get("content_hash")},
        "heatmap": str(Path(args.out).resolve()),
    })
    write_heatmap(document, name, args.out)
    write_abstraction(args.abstraction, document)
    value = summary["value"]
    shown = "n/a" if value is None else f"{100 * value:.1f} %"
    print(f"explorer precision: {name}: {shown} of {summary['n']} test pairs inside their "
          f"cell's safe ball"
          + (f" ({summary['outside_invariant']} more outside the invariant set, not counted)"
             if "outside_invariant" in summary else "")
          + f" -> {args.out}, {args.abstraction}")
    return 0
