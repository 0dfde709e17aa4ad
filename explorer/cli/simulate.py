"""``explorer simulate SYSTEM``: closed loop with perfect perception, drawn to a PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from explorer.cli._common import add_system_argument
from explorer.errors import ExplorerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_system_argument(parser, positional=True)
    parser.add_argument("--out", type=Path, default=None,
                        help="PNG to write (default out/SYSTEM_trajectories.png)")
    parser.add_argument("--steps", type=int, default=None,
                        help="control periods (default: 10 s of simulated time)")
    parser.add_argument("--initial", type=int, default=8, help="number of initial states")
    parser.add_argument("--seed", type=int, default=0, help="seed for the random initial states")


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from explorer.simulate import initial_states, plot_trajectories
    from explorer.systems import get_system

    system = get_system(args.system)
    steps = args.steps if args.steps is not None else round(10.0 / system.constants["dT"])
    if steps < 1:
        raise ExplorerError(f"--steps must be at least 1, got {steps}")
    x0 = initial_states(system, args.initial, args.seed)
    trajectories = system.simulate(x0, steps)
    out = args.out or Path("out") / f"{system.name}_trajectories.png"
    plot_trajectories(system, trajectories, out)
    unsafe = system.is_unsafe(trajectories.reshape(-1, 3)).reshape(trajectories.shape[:2])
    final_y = np.abs(trajectories[:, -1, 1]).max()
    print(
        f"{system.name}: {len(x0)} trajectories of {steps} steps; "
        f"{int(unsafe.any(axis=1).sum())} entered the unsafe set; "
        f"max |y| at the end {final_y:.3f} m; wrote {out}"
    )
    return 0
