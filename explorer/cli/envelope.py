"""``explorer envelope ABSTRACTION --pool SAMPLES --out DIR``: the operating envelope.

    explorer envelope abstraction.json --pool samples/ --split test --tau 0.9 --alpha 0.05 \\
        --budget 300 --batch 100 --seed 0 --out envelope/

Per (cell, environment), draws the pool's perceived images in a seeded order, where the
next one is worth most, until an anytime-valid test decides "precise" (the percept lies in
the safe ball at least a share tau of the time) or "imprecise", or the budget is spent
("undecided"); cells without a certified ball draw nothing ("no ball"). The map's error
rule is e-BH (false discovery rate, default) or Holm / Bonferroni (family-wise, ``--rule``).
Writes envelope.json, envelope.csv and one envelope_<k>_<environment>.png per environment
(``explorer.envelope``, ``explorer.report.envelope_maps``); a killed run resumes from
DIR/state.json with the same decisions.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.envelope.sequential import RULES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json (read only)")
    parser.add_argument("--pool", type=Path, required=True,
                        help="samples folder of perceived images to draw from "
                             "(`explorer perceive` or `explorer import`)")
    parser.add_argument("--split", default="test", help="the pool's split (default test)")
    parser.add_argument("--tau", type=float, default=0.9,
                        help="precision threshold in (0, 1) (default 0.9)")
    parser.add_argument("--alpha", type=float, default=0.05,
                        help="error level in (0, 1) (default 0.05)")
    parser.add_argument("--budget", type=int, default=300,
                        help="most images per cell and environment (default 300)")
    parser.add_argument("--rule", default="ebh", choices=RULES,
                        help="the map's error rule: ebh (false discovery rate, default), "
                             "holm or bonferroni (family-wise)")
    parser.add_argument("--batch", type=int, default=100, help="images per round (100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draw order (0)")
    parser.add_argument("--max-batches", type=int, default=None, metavar="N",
                        help="stop after N rounds (the state is kept: run again to go on)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from explorer.abstraction.model import Abstraction
    from explorer.envelope import EnvelopeConfig, run_envelope
    from explorer.report.envelope_maps import write_envelope_maps

    config = EnvelopeConfig(tau=args.tau, alpha=args.alpha, budget=args.budget,
                            rule=args.rule, seed=args.seed, batch=args.batch, split=args.split)
    result = run_envelope(args.abstraction, args.pool, args.out, config,
                          max_batches=args.max_batches, progress=not args.quiet)
    if not result.complete:
        print(f"explorer envelope: stopped after round {result.rounds}; run the same command "
              f"again to go on ({args.out})")
        return 0
    document = result.document
    pictures = write_envelope_maps(document, Abstraction.read(args.abstraction), args.out)
    totals = document["totals"]
    print(f"explorer envelope: {totals['precise']} precise, {totals['imprecise']} imprecise, "
          f"{totals['undecided']} undecided, {totals['no ball']} without a ball of "
          f"{totals['pairs']} (cell, environment) pairs; {totals['images']} of "
          f"{totals['pool_images']} pool images used -> {args.out} "
          f"(envelope.json, envelope.csv, {len(pictures)} maps)")
    print(f"  {document['guarantee']}")
    return 0
