"""Closed-loop trajectories started in a cell, under three kinds of perception.

* ``perfect``: z = m*(x), the controller's design case.
* ``cnn``: the real perception in the loop (a ``perceive(states) -> percepts`` callable,
  e.g. render + CNN), or any stand-in the caller passes. A failed percept (NaN) is replaced
  by the trajectory's last good one, (0, 0) before the first (as ``explorer.closedloop.real``
  does), and marked in ``flagged``.
* ``worst_case``: the abstraction's adversary, ``explorer.closedloop``'s ``adversarial``
  mode: the point on the current cell's ball boundary that shrinks the invariant margin
  most. Outside the partition the abstraction says nothing and perfect perception is used;
  in cells without a certified radius the ball's centre (both marked per step in
  ``status``). In cells with radius inf a ball of ``inf_radius`` stands in for "anywhere",
  so that the pictures stay readable.

A certified radius means the worst case keeps V non-increasing while the state stays in
certified cells: a quick visual check of the certificate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from explorer.abstraction.model import Abstraction
from explorer.closedloop.abstract import abstract_loop
from explorer.closedloop.balls import Balls
from explorer.closedloop.trajectories import Trajectories
from explorer.systems import System

Perceive = Callable[[np.ndarray], np.ndarray]
MODES = ("perfect", "cnn", "worst_case")
LABELS = {  # what the panel, the viewer and the legends call each mode
    "perfect": "perfect perception",
    "cnn": "CNN in the loop",
    "worst_case": "abstraction worst case",
}
WORST_NOTE = ("worst percept on each ball's boundary; the ball's centre where no radius is "
              "certified; perfect perception outside the partition")

__all__ = ["MODES", "Trajectories", "closed_loop", "default_steps", "initial_states", "run",
           "worst_case"]


def initial_states(
    abstraction: Abstraction, position: int, count: int, *, x: float = 0.0, seed: int = 0
) -> np.ndarray:
    """``count`` states of a cell: its centre, then corners pulled 10 % in, then draws."""
    cell = abstraction.cells[position]
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    yc, tc = cell.centre_state()
    hy, ht = 0.4 * (yhi - ylo), 0.4 * (thi - tlo)
    points = [
        (yc, tc),
        (yc - hy, tc - ht),
        (yc + hy, tc + ht),
        (yc - hy, tc + ht),
        (yc + hy, tc - ht),
    ]
    rng = np.random.default_rng(seed)
    while len(points) < count:
        points.append((rng.uniform(ylo, yhi), rng.uniform(tlo, thi)))
    return np.array([[x, y, t] for y, t in points[:count]])


def _hold(seen: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(percepts with failures replaced by ``held``, failed rows); updates ``held``."""
    ok = np.isfinite(seen).all(axis=1)
    held[ok] = seen[ok]
    return held.copy(), ~ok


def run(
    system: System,
    x0: npt.ArrayLike,
    steps: int,
    perceive: Perceive | None = None,
    *,
    mode: str = "perfect",
) -> Trajectories:
    """Closed loop from ``x0`` (N, 3) with ``perceive`` (default m*)."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = x0.shape[0]
    states = np.empty((n, steps + 1, 3))
    percepts = np.empty((n, steps, 2))
    flagged = np.zeros((n, steps), bool)
    held = np.zeros((n, 2))
    states[:, 0] = x0
    perceive = perceive or system.ground_truth
    for t in range(steps):
        seen = np.asarray(perceive(states[:, t]), dtype=float).reshape(-1, 2)
        percepts[:, t], flagged[:, t] = _hold(seen, held)
        states[:, t + 1] = system.step(states[:, t], percepts[:, t])
    unsafe = system.is_unsafe(states.reshape(-1, 3)).reshape(states.shape[:2]).any(axis=1)
    return Trajectories(mode, states, unsafe, percepts=percepts, flagged=flagged)


def _balls(abstraction: Abstraction, inf_radius: float | None) -> Balls:
    """The abstraction's balls; radius-inf cells get ``inf_radius`` (default: the largest
    finite radius, or 1)."""
    finite = [
        c.radius for c in abstraction.cells
        if c.radius is not None and math.isfinite(c.radius) and c.radius > 0
    ]
    cap = inf_radius if inf_radius is not None else (max(finite) if finite else 1.0)
    return Balls.from_abstraction(abstraction, inf_radius=cap)


def worst_case(
    system: System,
    abstraction: Abstraction,
    x0: npt.ArrayLike,
    steps: int,
    *,
    directions: int = 48,
    inf_radius: float | None = None,
) -> Trajectories:
    """Trajectories under the abstraction's worst percept on each ball's boundary.

    Args:
        directions: points tried on the ball's boundary per step.
        inf_radius: radius used where the certified radius is infinite (any percept is
            safe there); default the largest finite radius of the abstraction, or 1.
    """
    balls = _balls(abstraction, inf_radius)
    out = abstract_loop(system, balls, x0, steps, "adversarial", directions=directions)
    return dataclasses.replace(out, mode="worst_case", note=WORST_NOTE)


def closed_loop(
    system: System,
    abstraction: Abstraction,
    x0: npt.ArrayLike,
    steps: int,
    modes: tuple[str, ...] = ("perfect", "worst_case"),
    perceive: Perceive | None = None,
    *,
    directions: int = 32,
    inf_radius: float | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> dict[str, Trajectories]:
    """All requested kinds from the same initial states, batched into one step per period.

    One call of the system's step per control period for all kinds together (the
    expression evaluator's cost is mostly per call, not per row). ``cancelled()`` is asked
    before each period: when it says True the runs stop and ``{}`` is returned (a panel's
    background runs for a cell the user has left would only hold the GIL).
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = x0.shape[0]
    modes = tuple(m for m in modes if m != "cnn" or perceive is not None)
    if not modes:
        return {}
    m = len(modes)
    balls = _balls(abstraction, inf_radius)
    states = np.empty((m * n, steps + 1, 3))
    percepts = np.empty((m * n, steps, 2))
    status = np.zeros((m * n, steps), np.int8)
    flagged = np.zeros((m * n, steps), bool)
    held = np.zeros((n, 2))
    states[:, 0] = np.tile(x0, (m, 1))
    rows = {mode: slice(k * n, (k + 1) * n) for k, mode in enumerate(modes)}
    for t in range(steps):
        if cancelled is not None and cancelled():
            return {}
        x = states[:, t]
        z = system.ground_truth(x)
        status[:, t] = balls.status(balls.locate(x))
        if "cnn" in rows:
            sl = rows["cnn"]
            seen = np.asarray(perceive(x[sl]), dtype=float).reshape(-1, 2)
            z[sl], flagged[sl, t] = _hold(seen, held)
        if "worst_case" in rows:
            sl = rows["worst_case"]
            z[sl], _ = balls.choose("adversarial", system, abstraction.invariant, x[sl],
                                    directions=directions)
        percepts[:, t] = z
        states[:, t + 1] = system.step(x, z)
    unsafe = system.is_unsafe(states.reshape(-1, 3)).reshape(states.shape[:2]).any(axis=1)
    return {
        mode: Trajectories(
            mode,
            states[sl],
            unsafe[sl],
            percepts=percepts[sl],
            status=status[sl],
            flagged=flagged[sl],
            note=WORST_NOTE if mode == "worst_case" else "",
        )
        for mode, sl in rows.items()
    }


def default_steps(system: System, seconds: float = 8.0) -> int:
    return max(1, round(seconds / system.constants["dT"]))
