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
    from explorer.abstraction.synthesis.objective import DEFAULT_OBJECTIVE, OBJECTIVES
    from explorer.abstraction.synthesis.templates import (
        DEFAULT_PIECES,
        DEFAULT_TEMPLATES,
        TEMPLATES,
    )

    add_system_argument(parser, positional=True)
    parser.add_argument("--out", type=Path, required=True, help="cert.json to write")
    parser.add_argument("--template", default=",".join(DEFAULT_TEMPLATES),
                        help=f"built-in templates to search, comma-separated ({', '.join(TEMPLATES)}; "
                             f"default {','.join(DEFAULT_TEMPLATES)}; the best proven by "
                             "--objective wins), or a formula of your own with free parameters p0, p1, ... "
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
    parser.add_argument("--objective", default=DEFAULT_OBJECTIVE, metavar="NAME",
                        help=f"what chooses among the proven certificates ({', '.join(OBJECTIVES)};"
                             f" default {DEFAULT_OBJECTIVE}): share, the share of D in Inv; "
                             "radii, the total certified radius over --partition's cells of "
                             "the abstraction each one makes from --samples; precision, the "
                             "share of the training pairs in Inv and inside their cell's ball")
    parser.add_argument("--samples", type=Path, default=None, metavar="DIR",
                        help="training samples of SYSTEM (--objective radii, precision)")
    parser.add_argument("--partition", default=None, metavar="NxM",
                        help="the abstraction's grid for --objective radii, precision "
                             "(default: the system's coarsest partition, e.g. agbot 5x5)")
    parser.add_argument("--levels", type=int, default=1, metavar="K",
                        help="--objective radii, precision: also try each proven V at the "
                             "levels c k / K, k = 1 .. K-1, each proven again (default 1: "
                             "only the proven level)")
    parser.add_argument("--jobs", type=int, default=2,
                        help="worker processes of those abstractions (default 2)")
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
    from explorer.abstraction.synthesis.objective import choose_certificate, objective_inputs
    from explorer.abstraction.synthesis.readable import readable_formula
    from explorer.abstraction.synthesis.record import certificate_document
    from explorer.errors import ExplorerError
    from explorer.systems import get_system

    system = get_system(args.system)
    templates = chosen_templates(args.template, system, args.pieces, args.parameter_bounds)
    if args.cbmc_boxes < 0:
        raise ExplorerError(f"--cbmc-boxes must be 0 or more, got {args.cbmc_boxes}")
    if args.jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, got {args.jobs}")
    # the objective's input is checked before the search, which takes minutes
    pairs, partition = objective_inputs(system, args.objective, args.samples,
                                         args.partition, args.levels)
    with tqdm(total=len(templates) * args.rounds, desc="rounds", unit="round",
              file=sys.stderr) as bar:
        found = synthesize(system, templates, margin=args.margin, seed=args.seed,
                           rounds=args.rounds, generations=args.generations, progress=lambda _: bar.update(1))
    chosen = choose_certificate(system, found, args.objective, samples=pairs,
                                partition=partition, jobs=args.jobs, levels=args.levels)
    document = certificate_document(system, chosen, args.seed)
    write_certificate(args.out, document)
    print(f"explorer certificate: {system.name}: {chosen.candidate.label()} <= "
          f"{chosen.level:.6g}, margin {chosen.margin:g}, {chosen.share:.1%} of D; proven with "
          f"{chosen.check.boxes} boxes in {chosen.check.seconds:.2f} s "
          f"(synthesis {chosen.seconds:.1f} s) -> {args.out}")
    print(f"explorer certificate: {readable_formula(document['certificate'])}")
    if pairs is not None:
        print(_objective_line(chosen, document["synthesis"]["candidates"]))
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


def _objective_line(chosen, candidates: list[dict]) -> str:
    """What the objective chose and why: its value and share against the best share's."""
    what = {"radii": "total certified radius", "precision": "training pairs covered"}
    objective = chosen.objective
    name = what[objective["name"]]
    top = max(range(len(candidates)), key=lambda k: (candidates[k]["share"], -k))
    line = (f"explorer certificate: objective {objective['name']} ({name}, "
            f"{objective['partition']} cells, candidates proven: {len(candidates)}): chose "
            f"{chosen.candidate.template} at c = {chosen.level:.6g}, {chosen.share:.1%} of D, "
            f"{name} {objective['value']:.4g}")
    best = candidates[top]
    if best["value"] == objective["value"] and best["share"] == chosen.share:
        return line + "; it is also the one of the largest share of D"
    return (line + f"; the largest share of D, {best['template']} at c = {best['level']:.6g} "
            f"({best['share']:.1%} of D), has {name} {best['value']:.4g}")
