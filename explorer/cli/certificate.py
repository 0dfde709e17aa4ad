"""``explorer certificate SYSTEM --out cert.json``: synthesize an invariant certificate.

Searches the templates for V and a level c such that Inv = {x in D : V(x) <= c} lies in the
safe set and in D and is inductive under perfect perception with a margin, proven by interval
branch and bound (``explorer.abstraction.synthesis``); writes cert.json atomically.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from explorer.cli._common import add_system_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from explorer.abstraction.synthesis.checker import DEFAULT_MARGIN
    from explorer.abstraction.synthesis.expression_template import DEFAULT_BOUNDS
    from explorer.abstraction.synthesis.learner import (
        DEFAULT_GENERATIONS,
        DEFAULT_ROUNDS,
        DEFAULT_SEED,
    )
    from explorer.abstraction.synthesis.templates import (
        DEFAULT_PIECES,
        DEFAULT_TEMPLATES,
        TEMPLATES,
    )

    add_system_argument(parser, positional=True)
    parser.add_argument("--out", type=Path, required=True, help="cert.json to write")
    parser.add_argument("--template", default=",".join(DEFAULT_TEMPLATES),
                        help=f"built-in templates to search, comma-separated ({', '.join(TEMPLATES)}; "
                             f"default {','.join(DEFAULT_TEMPLATES)}; the best proven share of D "
                             "wins), or a formula of your own with free parameters p0, p1, ... "
                             "in the certificate's syntax, e.g. \"y**2 + p0*y*theta + "
                             "p1*theta**2\"")
    parser.add_argument("--pieces", type=int, default=DEFAULT_PIECES,
                        help=f"pieces of the polytope template (default {DEFAULT_PIECES})")
    parser.add_argument("--parameter-bounds", default=f"{DEFAULT_BOUNDS[0]:g},{DEFAULT_BOUNDS[1]:g}",
                        metavar="LO,HI",
                        help="the search box of every parameter of a formula template "
                             f"(default {DEFAULT_BOUNDS[0]:g},{DEFAULT_BOUNDS[1]:g})")
    parser.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                        help=f"V(x') <= (1 - margin) c (default {DEFAULT_MARGIN})")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED,
                        help=f"seed of the learner (default {DEFAULT_SEED})")
    parser.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS,
                        help=f"learner/checker rounds per template (default {DEFAULT_ROUNDS})")
    parser.add_argument("--generations", type=int, default=DEFAULT_GENERATIONS,
                        help=f"generations of the learner's differential evolution per round "
                             f"(default {DEFAULT_GENERATIONS})")
    parser.add_argument("--cbmc-boxes", type=int, default=0, metavar="N",
                        help="also check with CBMC that Inv is inductive under perfect "
                             "perception on the generated C, D cut into N x N boxes (default 0: "
                             "no CBMC); the verdict goes into cert.json's cbmc entry")
    parser.add_argument("--cbmc-timeout", type=float, default=300.0, metavar="S",
                        help="seconds per CBMC run (default 300)")


_NAMES = re.compile(r"\s*[A-Za-z_][A-Za-z0-9_]*\s*(,\s*[A-Za-z_][A-Za-z0-9_]*\s*)*,?\s*")


def chosen_templates(text: str, system, pieces: int, bounds_text: str) -> list:
    """--template: built-in names, comma-separated, or else one formula template."""
    from explorer.abstraction.synthesis import builtin_template
    from explorer.abstraction.synthesis.expression_template import expression_template
    from explorer.errors import ExplorerError

    if not text.strip():
        raise ExplorerError("--template: give at least one template name or a formula")
    if _NAMES.fullmatch(text):
        return [builtin_template(n.strip(), system, pieces)
                for n in text.split(",") if n.strip()]
    try:
        lo, hi = (float(v) for v in bounds_text.split(","))
    except ValueError:
        raise ExplorerError(f"--parameter-bounds must be LO,HI, got {bounds_text!r}") from None
    return [expression_template(text, system, (lo, hi))]


def main(args: argparse.Namespace) -> int:
    import sys

    from tqdm.auto import tqdm

    from explorer.abstraction.synthesis import synthesize, write_certificate
    from explorer.abstraction.synthesis.record import certificate_document
    from explorer.errors import ExplorerError
    from explorer.systems import get_system

    system = get_system(args.system)
    templates = chosen_templates(args.template, system, args.pieces, args.parameter_bounds)
    with tqdm(total=len(templates) * args.rounds, desc="rounds", unit="round",
              file=sys.stderr) as bar:
        found = synthesize(system, templates, margin=args.margin, seed=args.seed,
                           rounds=args.rounds, generations=args.generations, progress=lambda _: bar.update(1))
    if args.cbmc_boxes < 0:
        raise ExplorerError(f"--cbmc-boxes must be 0 or more, got {args.cbmc_boxes}")
    document = certificate_document(system, found, args.seed)
    write_certificate(args.out, document)
    print(f"explorer certificate: {system.name}: {found.candidate.label()} <= "
          f"{found.level:.6g}, margin {found.margin:g}, {found.share:.1%} of D; proven with "
          f"{found.check.boxes} boxes in {found.check.seconds:.2f} s "
          f"(synthesis {found.seconds:.1f} s) -> {args.out}")
    if args.cbmc_boxes:
        from explorer.abstraction.invariant_form import certificate_form
        from explorer.verify import verify_invariant_set

        form = certificate_form(system, document["certificate"])
        document["cbmc"] = verify_invariant_set(system, form, boxes=args.cbmc_boxes,
                                                timeout=args.cbmc_timeout)
        write_certificate(args.out, document)
        results = [r["result"] for r in document["cbmc"]["boxes"]]
        counts = ", ".join(f"{results.count(r)} {r}" for r in sorted(set(results)))
        print(f"explorer certificate: CBMC, Inv inductive under perfect perception: "
              f"{document['cbmc']['result']} ({counts} of {args.cbmc_boxes ** 2} boxes)")
    return 0
