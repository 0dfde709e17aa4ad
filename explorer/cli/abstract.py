"""``explorer abstract --samples DIR --partition 8x10 --out abstraction.json``.

Partition -> per cell: regression (A_i, b_i) on the training split -> Ipopt radius estimate
(every controller branch, multi-start) -> certified radius (interval branch and bound) ->
``abstraction.json`` (validated against the packaged schema, written atomically).

Training pairs with a failed perception (flag != 0) or without percepts are left out of the
regression (their count is recorded under ``samples.excluded``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from explorer.cli._common import add_form_arguments, add_system_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from explorer.abstraction.certify import DEFAULT_ATOL, DEFAULT_MAX_BOXES, DEFAULT_RTOL
    from explorer.abstraction.engine import DEFAULT_SEED, DEFAULT_STARTS
    from explorer.abstraction.refine import DEFAULT_FRACTION
    from explorer.abstraction.regression import MIN_SAMPLES

    parser.add_argument("--samples", type=Path, required=True, help="samples folder")
    add_system_argument(parser, default_from="the samples' manifest")
    parser.add_argument("--partition", default=None,
                        help="NxM grid: N cells along y, M along theta (default: the finest "
                             "of the system's partitions, e.g. gem 8x20, agbot 20x20)")
    parser.add_argument("--invariant", default=None,
                        help="one of the system's tracking errors (default: the system's "
                             f"default invariant; {_builtin_invariants()})")
    add_form_arguments(parser)
    parser.add_argument("--certificate", type=Path, default=None, metavar="CERT.json",
                        help="a certificate of `explorer certificate`: the sublevel form with "
                             "its V and level (no --level)")
    parser.add_argument("--norm", default="l2", help="ball norm: l2, l1 or linf (default l2)")
    parser.add_argument("--starts", type=int, default=DEFAULT_STARTS,
                        help=f"Ipopt starts per controller branch (default {DEFAULT_STARTS})")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the starts")
    parser.add_argument("--min-samples", type=int, default=MIN_SAMPLES,
                        help=f"fewest training pairs for a cell's regression "
                             f"(default {MIN_SAMPLES})")
    parser.add_argument("--refine", type=int, default=0, metavar="K",
                        help="adaptive refinement rounds (default 0)")
    parser.add_argument("--refine-fraction", type=float, default=DEFAULT_FRACTION,
                        help=f"share of cells split per round (default {DEFAULT_FRACTION})")
    parser.add_argument("--rtol", type=float, default=DEFAULT_RTOL,
                        help=f"certificate relative gap (default {DEFAULT_RTOL})")
    parser.add_argument("--atol", type=float, default=DEFAULT_ATOL,
                        help=f"certificate absolute gap (default {DEFAULT_ATOL})")
    parser.add_argument("--max-boxes", type=int, default=DEFAULT_MAX_BOXES,
                        help=f"certificate box budget per cell (default {DEFAULT_MAX_BOXES})")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--scheduler", default=None,
                        help="Dask scheduler address tcp://HOST:PORT (default: local pool)")
    parser.add_argument("--out", type=Path, required=True, help="abstraction.json to write")


def main(args: argparse.Namespace) -> int:
    import json

    from explorer.pipeline.steps import AbstractSettings, abstract
    from explorer.samples import read_json_object

    certificate = None
    if args.certificate is not None:
        certificate = json.dumps(read_json_object(args.certificate), sort_keys=True)

    settings = AbstractSettings(
        partition=args.partition, invariant=args.invariant, norm=args.norm,
        starts=args.starts, seed=args.seed, min_samples=args.min_samples, refine=args.refine,
        refine_fraction=args.refine_fraction, rtol=args.rtol, atol=args.atol,
        max_boxes=args.max_boxes, form=args.form, level=args.level, certificate=certificate,
    )
    document = abstract(args.samples, args.out, settings, system=args.system, jobs=args.jobs,
                        scheduler=args.scheduler)
    _summary(document, args.out)
    return 0


def _summary(document: dict[str, Any], out: Path) -> None:
    from explorer.report.precision_maps import form_label

    cells = document["cells"]
    radii = [c["radius"] for c in cells]
    outside = sum(1 for c in cells if (c.get("invariant_set") or {}).get("status") == "outside")
    finite = [r for r in radii if isinstance(r, (int, float))]
    print(
        f"explorer abstract: {document['system']} {document['partition']['name']}"
        f" ({len(cells)} cells), {document['invariant']}{form_label(document)}, "
        f"{document['norm']}: "
        f"{sum(1 for r in finite if r > 0)} cells with a certified ball, "
        f"{sum(1 for r in radii if r == 'inf')} inf, "
        # radius 0: certified, but no ball (no percept error is allowed there)
        f"{sum(1 for r in radii if r is None or r == 0) - outside} without one"
        f"{f', {outside} outside the invariant' if outside else ''}; "
        f"{document['timing']['wall_seconds']:.1f} s -> {out}"
    )


def _builtin_invariants() -> str:
    """The built-in systems' tracking errors and default invariants, for the help text."""
    from explorer.systems import SYSTEM_NAMES, get_system

    parts = []
    for name in SYSTEM_NAMES:
        system = get_system(name)
        parts.append(f"{name}: {', '.join(system.tracking_errors)}, "
                     f"default {system.default_invariant}")
    return "; ".join(parts)
