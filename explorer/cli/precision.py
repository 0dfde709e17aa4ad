"""``explorer precision abstraction.json --samples DIR --name NAME --out heatmap.png``.

Per cell, the share of test pairs (z*, z) of the samples (``--split``, default test;
optionally one environment, ``--env``) whose percept lies inside the cell's certified ball.
Writes the values into the abstraction (``cells[k].precision.NAME`` and the summary
``precision.NAME``; the file is rewritten atomically and validated) and draws the heatmap.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.cli._common import add_system_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json (updated in place)")
    parser.add_argument("--samples", type=Path, required=True, help="samples folder")
    parser.add_argument("--split", default="test", help="train or test (default test)")
    parser.add_argument("--env", default=None,
                        help="only this environment: a label or part of one, e.g. road=2lane")
    parser.add_argument("--name", required=True,
                        help="name of this test set in the abstraction, e.g. two_lane")
    parser.add_argument("--out", type=Path, required=True, help="heatmap PNG to write")
    add_system_argument(parser, default_from="the abstraction")


def main(args: argparse.Namespace) -> int:
    from explorer.pipeline.steps import precision

    summary = precision(args.abstraction, args.samples, args.name, args.out, split=args.split,
                        env=args.env, system=args.system)
    value = summary["value"]
    shown = "n/a" if value is None else f"{100 * value:.1f} %"
    print(f"explorer precision: {args.name}: {shown} of {summary['n']} test pairs inside their "
          f"cell's safe ball"
          + (f" ({summary['outside_invariant']} more outside the invariant set, not counted)"
             if "outside_invariant" in summary else "")
          + f" -> {args.out}, {args.abstraction}")
    return 0
