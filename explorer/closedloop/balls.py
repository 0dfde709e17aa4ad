"""The abstraction's safe balls per state, and the percepts the abstract loops choose in them.

For a state x in cell i the abstraction claims: every percept z in the ball
``{z : ||z - (A_i m*(x) + b_i)|| <= r_i}`` (intersected with the percept domain Z over which
radii are claimed) keeps the invariant for one step. Each step gets a status code:

* ``CERTIFIED``: the cell has a certified radius 0 < r < inf: percepts are chosen in the ball.
* ``EVERYWHERE``: radius ``inf``: every percept of Z is safe, so the "ball" is Z itself
  (or, with ``inf_radius``, a ball of that radius: the UI's choice, for readable pictures).
* ``NO_RADIUS``: the cell has no certified radius (null or 0). The abstraction promises
  nothing; the abstract loops use the ball's centre A m*(x) + b (the regression's estimate
  of the CNN, with no error allowed), or m*(x) where the cell has no regression (too few
  samples), and mark the step.
* ``OUTSIDE``: the state left the partition. The abstraction says nothing (no cell, no
  regression); the abstract loops use perfect perception m*(x) and mark the step.

Trajectories with a ``NO_RADIUS`` or ``OUTSIDE`` step are counted apart ("uncovered"), never
mixed silently with those the certificate speaks for.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction, NormName, in_balls, norm_of
from explorer.abstraction.problem import unit_directions
from explorer.errors import ExplorerError
from explorer.systems import System

CERTIFIED, EVERYWHERE, NO_RADIUS, OUTSIDE = 0, 1, 2, 3
STATUS_NAMES = ("certified", "everywhere", "no_radius", "outside")
STATUS_TEXT = {
    "certified": "in a cell with a certified radius: percept in the ball (clipped to Z)",
    "everywhere": "in a cell with radius inf: percept anywhere in the percept domain Z",
    "no_radius": "in a cell without a certified radius: percept = the ball's centre "
                 "A m*(x) + b, or m*(x) without a regression (the abstraction promises "
                 "nothing here)",
    "outside": "outside the partition: percept = m*(x) (the abstraction says nothing here)",
}
ABSTRACT_MODES = ("perfect", "random", "adversarial")


@dataclass(frozen=True)
class Balls:
    """Per-cell arrays of an abstraction (``Abstraction.arrays``): ``A`` (K, 2, 2), ``b``
    (K, 2), ``radius`` (K,) (NaN: no certified radius, inf: everywhere), the ``norm`` and the
    box Z (``z_lo``, ``z_hi``)."""

    abstraction: Abstraction
    A: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    norm: NormName
    z_lo: np.ndarray  # (2,) lower corner of Z
    z_hi: np.ndarray
    inf_radius: float | None = None

    @classmethod
    def from_abstraction(
        cls,
        source: Abstraction | Mapping[str, Any] | str | os.PathLike,
        *,
        inf_radius: float | None = None,
    ) -> Balls:
        """From an ``Abstraction``, a parsed document or a path.

        Args:
            inf_radius: radius used in cells whose radius is inf; None: the whole of Z.
        """
        abstraction = Abstraction.load(source)
        if inf_radius is not None and not (inf_radius > 0 and math.isfinite(inf_radius)):
            raise ExplorerError(f"inf_radius must be a positive number, not {inf_radius}")
        A, b, radius = abstraction.arrays()
        domain = abstraction.percept_domain
        return cls(
            abstraction, A, b, radius, abstraction.norm,
            np.array([domain["d"][0], domain["psi"][0]]),
            np.array([domain["d"][1], domain["psi"][1]]),
            inf_radius,
        )

    @property
    def fitted(self) -> np.ndarray:
        """(K,) whether the cell has a regression (A, b); cells with too few samples have
        none."""
        return np.isfinite(self.A).all(axis=(1, 2)) & np.isfinite(self.b).all(axis=1)

    # ------------------------------------------------------------------ lookups
    def locate(self, states: np.ndarray) -> np.ndarray:
        """Cell position of each state (N,); -1 outside the partition."""
        return self.abstraction.locate(states[:, 1], states[:, 2])

    def status(self, positions: np.ndarray) -> np.ndarray:
        """Status code (int8) of each cell position (see the module's docstring)."""
        out = np.full(positions.shape, OUTSIDE, dtype=np.int8)
        inside = positions >= 0
        r = self.radius[positions[inside]]
        out[inside] = np.where(np.isnan(r), NO_RADIUS, np.where(np.isinf(r), EVERYWHERE, CERTIFIED))
        return out

    def centres(self, truth: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """A_i m*(x) + b_i for each row (positions must be >= 0)."""
        return self.abstraction.centres(positions, truth)

    def clip(self, z: np.ndarray) -> np.ndarray:
        """Into Z, where radii are claimed. Clipping each coordinate towards a centre inside Z
        keeps a point inside the ball for the l1, l2 and linf norms."""
        return np.clip(z, self.z_lo, self.z_hi)

    def contains(self, system: System, states: np.ndarray, percepts: np.ndarray) -> np.ndarray:
        """Whether each percept lies in its state's safe ball (False without a ball): the
        abstraction's ball test (``Abstraction.contains``), with ``inf_radius`` for the
        cells whose radius is inf when it is set."""
        # the adversary's points lie on the boundary: allow its rounding
        rtol = 1e-9
        if self.inf_radius is None:
            return self.abstraction.contains(states, percepts, system=system, rtol=rtol)
        positions = self.locate(states)
        out = np.zeros(len(states), dtype=bool)
        rows = np.flatnonzero(positions >= 0)
        if rows.size:
            k = positions[rows]
            r = np.where(np.isinf(self.radius[k]), self.inf_radius, self.radius[k])
            centres = self.centres(system.ground_truth(states[rows]), k)
            out[rows] = in_balls(centres, percepts[rows], r, self.norm,
                                 self.abstraction.percept_domain, rtol=rtol)
        return out

    # ------------------------------------------------------------------ choices
    def choose(
        self,
        mode: str,
        system: System,
        invariant: str,
        states: np.ndarray,
        rng: np.random.Generator | None = None,
        *,
        directions: int = 64,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(percepts (N, 2), status (N,))`` of one step of an abstract loop.

        ``perfect``: m*(x). ``random``: uniform in the ball (needs ``rng``). ``adversarial``:
        of ``directions`` points on the ball's boundary, the one with the smallest invariant
        margin V(m*(x)) - V(m*(f(x, g(z)))) (the greedy one-step adversary; for a
        sublevel-form abstraction the form's margin: the percept nearest to leaving Inv_c).
        """
        truth = system.ground_truth(states)
        positions = self.locate(states)
        status = self.status(positions)
        if mode == "perfect":
            return truth, status
        if mode not in ABSTRACT_MODES:
            raise ExplorerError(f"unknown abstract mode {mode!r}; choose {', '.join(ABSTRACT_MODES)}")
        z = truth.copy()  # OUTSIDE, and cells without a regression: perfect perception
        none = status == NO_RADIUS
        none[none] = self.fitted[positions[none]]
        if none.any():
            z[none] = self.centres(truth[none], positions[none])
        ball = (status == CERTIFIED) | ((status == EVERYWHERE) & (self.inf_radius is not None))
        box = (status == EVERYWHERE) & (self.inf_radius is None)
        if mode == "random":
            if rng is None:
                raise ExplorerError("random percepts need a random generator (a seed)")
            # Both draws for every row, whatever its status: the stream never depends on
            # which cells the states happen to be in.
            unit = uniform_in_unit_ball(rng, len(states), self.norm)
            cube = rng.uniform(self.z_lo, self.z_hi, size=(len(states), 2))
            if ball.any():
                k = positions[ball]
                r = np.where(np.isinf(self.radius[k]), self.inf_radius or 0.0, self.radius[k])
                z[ball] = self.clip(self.centres(truth[ball], k) + r[:, None] * unit[ball])
            z[box] = cube[box]
            return z, status
        # adversarial
        rows = np.flatnonzero(ball | box)
        if rows.size:
            u = unit_directions(directions, self.norm)
            candidates = np.empty((rows.size, directions, 2))
            b_rows = ball[rows]
            if b_rows.any():
                k = positions[rows[b_rows]]
                r = np.where(np.isinf(self.radius[k]), self.inf_radius or 0.0, self.radius[k])
                centre = self.centres(truth[rows[b_rows]], k)
                candidates[b_rows] = self.clip(centre[:, None] + r[:, None, None] * u[None])
            if (~b_rows).any():  # the boundary of the box Z
                mid, half = 0.5 * (self.z_lo + self.z_hi), 0.5 * (self.z_hi - self.z_lo)
                square = unit_directions(directions, "linf")
                candidates[~b_rows] = (mid + half * square)[None]
            xs = np.repeat(states[rows], directions, axis=0)
            # The abstraction's own invariant form (sublevel: leaving Inv_c is what counts).
            form = form_from_json(self.abstraction.data)
            margin = form.margin(system, invariant, xs, candidates.reshape(-1, 2))
            worst = np.argmin(margin.reshape(rows.size, directions), axis=1)
            z[rows] = candidates[np.arange(rows.size), worst]
        return z, status


def uniform_in_unit_ball(rng: np.random.Generator, n: int, norm: NormName) -> np.ndarray:
    """``n`` points (n, 2) uniform in the unit ball of ``norm``."""
    if norm == "l2":
        angle = rng.uniform(0.0, 2.0 * np.pi, n)
        rho = np.sqrt(rng.uniform(0.0, 1.0, n))
        return rho[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    if norm == "linf":
        return rng.uniform(-1.0, 1.0, (n, 2))
    # Other norms: rejection from the square (acceptance >= 1/2 for p >= 1).
    out = np.empty((n, 2))
    missing = np.arange(n)
    while missing.size:
        draw = rng.uniform(-1.0, 1.0, (missing.size, 2))
        ok = norm_of(draw, norm) <= 1.0
        out[missing[ok]] = draw[ok]
        missing = missing[~ok]
    return out
