"""``explorer run SYSTEM [--scale tiny|small|medium|paper] [--scheduler tcp://HOST:PORT]
[--adaptive [--tau T] [--alpha A] [--batch N]]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.cli._common import add_form_arguments, add_model_arguments, add_system_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_system_argument(parser, positional=True)
    parser.add_argument("--scale", default="small",
                        help="ci (notebook tests), tiny (tests), small (minutes; default), "
                             "medium (the paper's partitions, fewer samples) or paper (the "
                             "paper's sizes); the table: explorer/pipeline/scales.py")
    parser.add_argument("--train-per-cell", type=int, default=None, metavar="N",
                        help="training samples per cell of the finest partition "
                             "(default: the scale's)")
    parser.add_argument("--test-per-cell", type=int, default=None, metavar="N",
                        help="samples per cell of the finest partition in each test set")
    parser.add_argument("--cbmc-cells", default=None, metavar="N|all",
                        help="cells of each V1 abstraction checked with CBMC, those with the "
                             "largest certified radius (0: none; all: every cell; default: "
                             "the scale's)")
    parser.add_argument("--root", type=Path, default=Path("runs"),
                        help="folder of the cached steps (default runs/)")
    parser.add_argument("--jobs", type=int, default=2, help="local worker processes (2)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run per-cell work on this Dask distributed scheduler")
    parser.add_argument("--train", action="store_true",
                        help="train the CNN on the run's data instead of the shipped weights")
    add_form_arguments(parser)
    parser.add_argument("--certificate", default=None, metavar="auto|CERT.json",
                        help="every abstraction uses the sublevel form with this certificate's "
                             "V and level: auto (synthesized by a cached certificate step, as "
                             "`explorer certificate` does with its defaults) or a cert.json")
    add_model_arguments(parser, weights=False)
    parser.add_argument("--adaptive", action="store_true",
                        help="adaptive test sets: render and perceive test images only where "
                             "the operating envelope of the finest V1 abstraction is "
                             "undecided (explorer envelope's rule, e-BH), at most "
                             "--test-per-cell per (cell, environment), none where no ball "
                             "(with --form sublevel or --certificate: states drawn in Inv); "
                             "summary run-adaptive.json, report report-adaptive.html (with "
                             "a form: run-sublevel-adaptive.json, ...)")
    parser.add_argument("--tau", type=float, default=None,
                        help="with --adaptive: precision threshold in (0, 1) (default 0.9)")
    parser.add_argument("--alpha", type=float, default=None,
                        help="with --adaptive: error level in (0, 1) (default 0.05)")
    parser.add_argument("--batch", type=int, default=None, metavar="N",
                        help="with --adaptive: images per round (default 100)")


def main(args: argparse.Namespace) -> int:
    from explorer.errors import ExplorerError
    from explorer.pipeline.run import run_pipeline
    from explorer.systems import get_system, require_scene

    system = get_system(args.system)
    require_scene(system, "explorer run")

    overrides = {}
    for name in ("train_per_cell", "test_per_cell"):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise ExplorerError(f"--{name.replace('_', '-')} must be at least 1, not {value}")
            overrides[name] = value
    if args.cbmc_cells is not None:
        overrides["cbmc_cells"] = _cbmc_cells(args.cbmc_cells)
    summary = run_pipeline(system.source or system.name, args.scale, root=args.root, jobs=args.jobs,
                           scheduler=args.scheduler, train=args.train, overrides=overrides,
                           model=args.model, model_config=args.model_config,
                           form=args.form, level=args.level, certificate=args.certificate,
                           adaptive=_adaptive(args))
    cached = sum(1 for s in summary["steps"] if s["cached"])
    print(f"explorer run: {args.system} --scale {args.scale}: {len(summary['steps'])} steps "
          f"({cached} cached) in {summary['wall_seconds']:.1f} s; report {summary['report']}")
    design = summary["test_design"]
    if design["design"] == "adaptive":
        print(f"  adaptive test sets: {design['images']} images rendered (the fixed design: "
              f"{design['fixed_images']}); decisions in "
              + ", ".join(s["table"] for s in design["sets"].values()))
    return 0


def _adaptive(args: argparse.Namespace):
    """``--adaptive`` and its settings (None without it; --tau, --alpha, --batch alone are
    an error: they set nothing for the fixed design)."""
    from explorer.errors import ExplorerError
    from explorer.pipeline.adaptive import AdaptiveDesign

    given = {name: getattr(args, name) for name in ("tau", "alpha", "batch")
             if getattr(args, name) is not None}
    if not args.adaptive:
        if given:
            raise ExplorerError(f"--{', --'.join(given)} set the adaptive design: give "
                                "--adaptive too")
        return None
    return AdaptiveDesign(**given)


def _cbmc_cells(text: str) -> int | None:
    """``--cbmc-cells``: a count (0 or more) or ``all`` (None, as the scales write it)."""
    from explorer.errors import ExplorerError

    if text == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise ExplorerError(f"--cbmc-cells must be a count (0 or more) or 'all', not {text!r}")
    return value
