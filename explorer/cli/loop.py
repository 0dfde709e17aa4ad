"""``explorer loop ABSTRACTION.json --out DIR``: closed-loop Monte Carlo from every cell.

    explorer loop abstraction.json --samples 20 --steps 50 \\
        --modes real,random,adversarial,perfect --env road=2lane --jobs 2 --seed 0 --out loop/

Modes: ``real`` renders each state's camera image and runs the CNN in the loop;
``random`` / ``adversarial`` choose percepts in the abstraction's safe balls (uniform /
worst on the boundary); ``perfect`` uses m*(x). Writes summary.json, trajectories.npz,
heatmap_<mode>.png, trajectories.png and timing.json (``explorer.closedloop.runner``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.cli._common import add_model_arguments, add_system_argument
from explorer.errors import ExplorerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path, help="abstraction.json")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--modes", default="real,random,adversarial,perfect",
                        help="comma-separated: real, random, adversarial, perfect (all)")
    parser.add_argument("--samples", type=int, default=20,
                        help="initial states per cell for the abstract modes (20)")
    parser.add_argument("--real-samples", type=int, default=1,
                        help="initial states per cell and environment for the real loop (1)")
    parser.add_argument("--real-cells", type=int, default=None,
                        help="run the real loop from this many cells drawn at random "
                        "(seeded) from the partition (default: every cell)")
    parser.add_argument("--steps", type=int, default=50, help="control periods (50)")
    parser.add_argument("--env", action="append", default=None, metavar="NAME=VALUE",
                        help="real loop environments, e.g. road=2lane (repeatable); "
                        "default: every environment value")
    parser.add_argument("--seed", type=int, default=0, help="base seed (0)")
    parser.add_argument("--directions", type=int, default=64,
                        help="points tried on each ball's boundary by the adversary (64)")
    add_model_arguments(parser)  # the real loop's perception (--model SPEC, --weights)
    parser.add_argument("--jobs", type=int, default=1,
                        help="local worker processes for the real loop (1)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the real loop on a Dask distributed cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    add_system_argument(parser, default_from="the abstraction")


def main(args: argparse.Namespace) -> int:
    from explorer.closedloop.runner import LoopConfig, run_loops
    from explorer.report.loop_figures import write_loop_figures

    if args.jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, not {args.jobs}")
    config = LoopConfig(
        modes=args.modes, samples=args.samples, real_samples=args.real_samples,
        real_cells=args.real_cells, steps=args.steps, env=tuple(args.env or ()),
        seed=args.seed, directions=args.directions, weights=args.weights,
        model=args.model, model_config=args.model_config,
    )
    summary = run_loops(args.abstraction, config, args.out, jobs=args.jobs,
                        scheduler=args.scheduler, progress=not args.quiet,
                        system=args.system)
    write_loop_figures(args.out, args.abstraction)
    for mode, entry in summary["modes"].items():
        overall = entry["overall"]
        safe = overall["safe"]
        line = (f"{mode:>11}: safe {_pct(safe['rate'])} of {safe['n']} "
                f"[{_pct(safe['ci95'][0])}, {_pct(safe['ci95'][1])}], in partition "
                f"{_pct(overall['in_partition']['rate'])}, covered {overall['covered']}")
        if mode != "real":
            line += f", V kept {_pct(overall['v_kept']['rate'])}"
        else:
            t = summary["timing"]["real"]
            line += (f", flagged steps {entry['steps']['flagged']}; "
                     f"{t['steps_per_second']:.1f} steps/s")
        print(f"explorer loop: {line}")
    print(f"explorer loop: wrote {args.out}/summary.json, trajectories.npz, heatmaps")
    return 0


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"
