"""The abstract closed loop: percepts chosen by the abstraction instead of the CNN.

Modes (``balls.Balls.choose``): ``perfect`` z = m*(x); ``random`` uniform in the current
cell's ball (seeded); ``adversarial`` the point of the ball's boundary that shrinks the
invariant margin most. A certified radius means the adversarial loop keeps V non-increasing
at every step taken in a certified cell: the certificate's promise, checked by simulation.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from explorer.closedloop.balls import STATUS_TEXT, Balls
from explorer.closedloop.trajectories import Trajectories
from explorer.systems import System

NOTES = {
    "perfect": "z = m*(x)",
    "random": "z uniform in the current cell's safe ball",
    "adversarial": "z on the ball's boundary, minimising the one-step invariant margin",
}


def abstract_loop(
    system: System,
    balls: Balls,
    x0: npt.ArrayLike,
    steps: int,
    mode: str,
    *,
    seed: int = 0,
    directions: int = 64,
    cell: np.ndarray | None = None,
    invariant: str | None = None,
) -> Trajectories:
    """Trajectories (N, steps + 1, 3) from ``x0`` (N, 3) with percepts chosen by ``mode``."""
    invariant = invariant or balls.abstraction.invariant
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = len(x0)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(7,)))
    states = np.empty((n, steps + 1, 3))
    percepts = np.empty((n, steps, 2))
    status = np.empty((n, steps), np.int8)
    in_ball = np.zeros((n, steps), bool)
    states[:, 0] = x0
    for t in range(steps):
        x = states[:, t]
        z, status[:, t] = balls.choose(mode, system, invariant, x, rng, directions=directions)
        percepts[:, t] = z
        in_ball[:, t] = balls.contains(system, x, z)
        states[:, t + 1] = system.step(x, z)
    in_partition = (balls.locate(states.reshape(-1, 3)) >= 0).reshape(n, steps + 1).all(axis=1)
    note = f"{NOTES.get(mode, mode)}; elsewhere: {STATUS_TEXT['no_radius']}; {STATUS_TEXT['outside']}"
    return Trajectories.build(
        mode, system, invariant, states, percepts, status, in_ball=in_ball,
        in_partition=in_partition, cell=cell, note=note,
    )
