"""``explorer envelope ABSTRACTION [--pool SAMPLES] --out DIR``: the operating envelope.

    explorer envelope abstraction.json --pool samples/ --split test --tau 0.9 --alpha 0.05 \\
        --budget 300 --batch 100 --seed 0 --out envelope/
    explorer envelope abstraction.json --env road=2lane --out envelope/   # renders

Per (cell, environment), takes the pool's perceived images in a seeded order (or, without
``--pool``, renders and perceives new test images, each from its own seed), where the next
one is worth most, until an anytime-valid test decides "precise" (the percept lies in
the safe ball more than a share tau of the time) or "imprecise", or the budget is spent
("undecided"); cells without a certified ball draw nothing ("no ball"). The map's error
rule is e-BH (false discovery rate, default) or Holm / Bonferroni (family-wise, ``--rule``).
Writes envelope.json, envelope.csv, one envelope_<k>_<environment>.png per environment and
envelope_worst.png, each cell's worst environment (``explorer.envelope``,
``explorer.report.envelope_maps``); a killed run resumes from DIR/state.json with the same
decisions.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from explorer.cli._common import add_model_arguments
from explorer.envelope.sequential import RULES
from explorer.errors import ExplorerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json (read only)")
    parser.add_argument("--pool", type=Path, default=None,
                        help="samples folder of perceived images to draw from "
                             "(`explorer perceive` or `explorer import`; default: render and "
                             "perceive new test images, kept in DIR/rendered)")
    parser.add_argument("--split", default="test", help="the pool's split (default test)")
    parser.add_argument("--env", default=None, metavar="NAME=VALUE",
                        help="without --pool: only these environments, e.g. road=2lane "
                             "(default: every environment of the scene)")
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
    add_model_arguments(parser)  # without --pool: the perception of the rendered images
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from explorer.abstraction.model import Abstraction
    from explorer.envelope import EnvelopeConfig, run_envelope
    from explorer.report.envelope_maps import write_envelope_maps

    if args.pool is not None and (args.env or args.model or args.weights or args.model_config):
        raise ExplorerError("--env, --model, --weights and --model-config choose what is "
                            "rendered; with --pool nothing is")
    pool: Any = args.pool
    if pool is None:
        from explorer.envelope.render import RenderSource

        pool = RenderSource(args.env, model=args.model, weights=args.weights,
                            model_config=args.model_config)

    config = EnvelopeConfig(tau=args.tau, alpha=args.alpha, budget=args.budget,
                            rule=args.rule, seed=args.seed, batch=args.batch, split=args.split)
    result = run_envelope(args.abstraction, pool, args.out, config,
                          max_batches=args.max_batches, progress=not args.quiet)
    if not result.complete:
        print(f"explorer envelope: stopped after round {result.rounds}; run the same command "
              f"again to go on ({args.out})")
        return 0
    document = result.document
    pictures = write_envelope_maps(document, Abstraction.read(args.abstraction), args.out)
    totals = document["totals"]
    used = (f"{totals['images']} images rendered" if totals["pool_images"] is None else
            f"{totals['images']} of {totals['pool_images']} pool images used")
    print(f"explorer envelope: {totals['precise']} precise, {totals['imprecise']} imprecise, "
          f"{totals['undecided']} undecided, {totals['no ball']} without a ball of "
          f"{totals['pairs']} (cell, environment) pairs; {used} -> {args.out} "
          f"(envelope.json, envelope.csv, {len(pictures)} maps)")
    print(f"  {document['guarantee']}")
    return 0
