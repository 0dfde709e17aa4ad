"""``explorer verify abstraction.json``: check each cell of an abstraction with CBMC.

Exit status: 0 when every cell checked is VERIFIED (or SKIPPED for want of a radius), 1 when
one is FAILED, TIMEOUT or ERROR (the results are in the JSON either way), 2 for a usage or
set-up error (e.g. CBMC missing).
"""

from __future__ import annotations

import argparse

from explorer.cli._common import add_system_argument
from explorer.verify import BACKENDS, SPLIT_LEVELS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", help="abstraction.json (results are written into it)")
    parser.add_argument("--cells", nargs="+", metavar="I,J",
                        help="cells to check, e.g. --cells 3,4 5,6 (default: all)")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S",
                        help="CPU seconds per CBMC run (a cell or a sub-box; CBMC and its SAT "
                             "solver together: time spent waiting for a core does not "
                             "count; default 300)")
    parser.add_argument("--jobs", type=int, default=2, metavar="N",
                        help="CBMC runs at once in local processes (default 2)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the cells on this Dask scheduler's workers instead "
                             "(they need explorer and CBMC installed)")
    parser.add_argument("--split", type=int, default=SPLIT_LEVELS, metavar="LEVELS",
                        help="split a cell that times out into 2x2 sub-boxes, each with the "
                             "same time limit, up to LEVELS times (VERIFIED only if every "
                             f"sub-box is; 0: never; default {SPLIT_LEVELS}); a box already "
                             "VERIFIED or FAILED is not run again, nor one that timed out "
                             "under at least this limit")
    parser.add_argument("--arithmetic", choices=("fixed", "double"), default="fixed",
                        help="the program's arithmetic: fixed = __CPROVER_fixedbv[32][24] "
                             "(tractable; the authors used fixed point; default), "
                             "double = the IEEE program itself (minutes per cell)")
    parser.add_argument("--mode", choices=("assume", "contract"), default="assume",
                        help="the abstraction as an assumption, or as a contract "
                             "(__CPROVER_requires/ensures, goto-instrument "
                             "--replace-call-with-contract)")
    parser.add_argument("--comparison", choices=("increment", "rounded"), default="increment",
                        help="fixed point, decrease form: check V(next) <= V(now) for the "
                             "exact V by increments (default), or compare V evaluated twice "
                             "in the program's fixed point (rounded: about twice the CPU "
                             "time on GEM cells)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="target error bound of each sin/cos/atan2 encoding")
    parser.add_argument("--max-degree", type=int, default=None,
                        help="highest polynomial degree of the encodings")
    parser.add_argument("--sat", choices=BACKENDS, default="auto",
                        help="SAT back end (auto: CaDiCaL with its --unsat preset for fixed "
                             "point, kissat for double, each when installed, else the "
                             "built-in MiniSat; cadical: CaDiCaL's default preset)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="folder for the generated C files (default: ABSTRACTION.cbmc/)")
    parser.add_argument("--report", default=None, metavar="FILE",
                        help="also write the table as Markdown to FILE")
    parser.add_argument("--force", action="store_true",
                        help="re-run cells whose stored result matches the harness")
    add_system_argument(parser, default_from="the abstraction")


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from explorer.abstraction.model import read_abstraction
    from explorer.verify import (
        HarnessOptions,
        markdown_table,
        select_cells,
        summary_lines,
        text_table,
        verify_abstraction,
    )

    options = HarnessOptions(
        arithmetic=args.arithmetic, mode=args.mode, tolerance=args.tolerance,
        max_degree=args.max_degree, comparison=args.comparison,
    )

    def progress(record):
        cell = record["cell"]
        cex = record.get("counterexample") or {}
        extra = (f" {record.get('property')} ({cex.get('replay')}: {cex.get('cause')})"
                 if cex else "")
        if record.get("subboxes"):
            extra += f" [{len(record['subboxes'])} sub-boxes]"
        print(f"cell {','.join(str(k) for k in cell['index'])}: {record['result']} "
              f"in {record['seconds']:.1f} s{extra}", flush=True)

    summary = verify_abstraction(
        args.abstraction, cells=args.cells, timeout=args.timeout, jobs=args.jobs,
        options=options, sat=args.sat, folder=args.out, force=args.force, progress=progress,
        scheduler=args.scheduler, split=args.split, system=args.system,
    )
    doc = read_abstraction(Path(args.abstraction))
    chosen = select_cells(doc, args.cells)
    print(text_table(doc, chosen))
    for line in summary_lines(summary):
        print(line)
    print(f"VERIFIED means: {summary['claim']}")
    print(f"C files in {summary['folder']}")
    if args.report:
        Path(args.report).write_text(
            "\n".join([*summary_lines(summary), "", markdown_table(doc, chosen), "",
                       f"VERIFIED means: {summary['claim']}", ""])
        )
    counts = summary["counts"]
    return 0 if set(counts) <= {"VERIFIED", "SKIPPED"} else 1
