"""Closed-loop trajectories started in a cell, under three kinds of perception.

* ``perfect``: z = m*(x), the controller's design case.
* ``cnn``: the real perception in the loop (a ``perceive(states) -> percepts`` callable,
  e.g. render + CNN), or any stand-in the caller passes.
* ``worst_case``: the abstraction's adversary. At each step the state's cell gives the ball
  ``{z : ||z - (A m*(x) + b)|| <= r}``; the percept is the point on the ball's boundary that
  makes the next tracking error largest. Outside the partition the abstraction says
  nothing, and perfect perception is used (reported per step in ``outside``).

A certified radius means the worst case keeps V non-increasing while the state stays in
the partition: a quick visual check of the certificate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from explorer.systems import System
from explorer.ui.model import Abstraction, unit_sphere

Perceive = Callable[[np.ndarray], np.ndarray]
MODES = ("perfect", "cnn", "worst_case")


@dataclass
class Trajectories:
    """Trajectories of one kind: ``states`` (N, T+1, 3), ``unsafe`` (N,) ever unsafe."""

    mode: str
    states: np.ndarray
    unsafe: np.ndarray
    outside: np.ndarray | None = None  # (N, T) step taken outside the partition
    note: str = ""
    percepts: np.ndarray | None = field(default=None, repr=False)  # (N, T, 2)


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
    states = np.empty((x0.shape[0], steps + 1, 3))
    percepts = np.empty((x0.shape[0], steps, 2))
    states[:, 0] = x0
    perceive = perceive or system.ground_truth
    for t in range(steps):
        z = np.asarray(perceive(states[:, t]), dtype=float).reshape(-1, 2)
        z = np.where(np.isfinite(z), z, system.ground_truth(states[:, t]))  # failed: m*
        percepts[:, t] = z
        states[:, t + 1] = system.step(states[:, t], z)
    unsafe = system.is_unsafe(states.reshape(-1, 3)).reshape(states.shape[:2]).any(axis=1)
    return Trajectories(mode, states, unsafe, percepts=percepts)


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
    invariant = abstraction.invariant
    finite = [
        c.radius for c in abstraction.cells if c.radius is not None and math.isfinite(c.radius)
    ]
    cap = inf_radius if inf_radius is not None else (max(finite) if finite else 1.0)
    A = np.stack([c.A for c in abstraction.cells])
    b = np.stack([c.b for c in abstraction.cells])
    r = np.array([0.0 if c.radius is None else min(c.radius, cap) for c in abstraction.cells])
    u = unit_sphere(abstraction.order, directions)

    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = x0.shape[0]
    states = np.empty((n, steps + 1, 3))
    percepts = np.empty((n, steps, 2))
    outside = np.zeros((n, steps), dtype=bool)
    states[:, 0] = x0
    for t in range(steps):
        x = states[:, t]
        truth = system.ground_truth(x)
        where = abstraction.locate(x[:, 1], x[:, 2])
        inside = where >= 0
        z = truth.copy()
        if inside.any():
            k = where[inside]
            centre = np.einsum("nij,nj->ni", A[k], truth[inside]) + b[k]
            candidates = centre[:, None, :] + r[k][:, None, None] * u[None, :, :]
            xs = np.repeat(x[inside], directions, axis=0)
            margin = system.invariant_margin(invariant, xs, candidates.reshape(-1, 2))
            worst = np.argmin(margin.reshape(-1, directions), axis=1)
            z[inside] = candidates[np.arange(len(k)), worst]
        outside[:, t] = ~inside
        percepts[:, t] = z
        states[:, t + 1] = system.step(x, z)
    unsafe = system.is_unsafe(states.reshape(-1, 3)).reshape(states.shape[:2]).any(axis=1)
    note = "worst percept on each ball's boundary; perfect perception outside the partition"
    return Trajectories("worst_case", states, unsafe, outside=outside, note=note, percepts=percepts)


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
) -> dict[str, Trajectories]:
    """All requested kinds from the same initial states, batched into one step per period.

    One call of the system's step per control period for all kinds together (the
    expression evaluator's cost is mostly per call, not per row).
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = x0.shape[0]
    modes = tuple(m for m in modes if m != "cnn" or perceive is not None)
    if not modes:
        return {}
    m = len(modes)
    finite = [
        c.radius for c in abstraction.cells if c.radius is not None and math.isfinite(c.radius)
    ]
    cap = inf_radius if inf_radius is not None else (max(finite) if finite else 1.0)
    A = np.stack([c.A for c in abstraction.cells])
    b = np.stack([c.b for c in abstraction.cells])
    r = np.array([0.0 if c.radius is None else min(c.radius, cap) for c in abstraction.cells])
    u = unit_sphere(abstraction.order, directions)
    states = np.empty((m * n, steps + 1, 3))
    percepts = np.empty((m * n, steps, 2))
    outside = np.zeros((m * n, steps), dtype=bool)
    states[:, 0] = np.tile(x0, (m, 1))
    rows = {mode: slice(k * n, (k + 1) * n) for k, mode in enumerate(modes)}
    for t in range(steps):
        x = states[:, t]
        z = system.ground_truth(x)
        if "cnn" in rows:
            sl = rows["cnn"]
            seen = np.asarray(perceive(x[sl]), dtype=float).reshape(-1, 2)
            z[sl] = np.where(np.isfinite(seen), seen, z[sl])
        if "worst_case" in rows:
            sl = rows["worst_case"]
            xw, truth = x[sl], z[sl]
            where = abstraction.locate(xw[:, 1], xw[:, 2])
            inside = where >= 0
            outside[sl, t] = ~inside
            if inside.any():
                k = where[inside]
                centre = np.einsum("nij,nj->ni", A[k], truth[inside]) + b[k]
                candidates = centre[:, None, :] + r[k][:, None, None] * u[None, :, :]
                xs = np.repeat(xw[inside], directions, axis=0)
                margin = system.invariant_margin(
                    abstraction.invariant, xs, candidates.reshape(-1, 2)
                )
                worst = np.argmin(margin.reshape(-1, directions), axis=1)
                zw = truth.copy()
                zw[inside] = candidates[np.arange(len(k)), worst]
                z[sl] = zw
        percepts[:, t] = z
        states[:, t + 1] = system.step(x, z)
    unsafe = system.is_unsafe(states.reshape(-1, 3)).reshape(states.shape[:2]).any(axis=1)
    out = {}
    for mode, sl in rows.items():
        out[mode] = Trajectories(
            mode,
            states[sl],
            unsafe[sl],
            outside=outside[sl] if mode == "worst_case" else None,
            note=("worst percept on each ball's boundary; perfect perception outside the partition")
            if mode == "worst_case"
            else "",
            percepts=percepts[sl],
        )
    return out


def default_steps(system: System, seconds: float = 8.0) -> int:
    return max(1, round(seconds / system.constants["dT"]))
