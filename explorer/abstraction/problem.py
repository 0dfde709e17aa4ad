"""The per-cell safety question, stated once for the solver, the certificate and the tests.

For a cell X_i (a box over y, theta), an affine centre c(x) = A m*(x) + b and a tracking error
V, a percept z is *unsafe* at a state x when it breaks the one-step invariant:

    V(m*(f(x, g(z)))) > V(m*(x)).

Everything here works with the offset w = z - c(x) from the centre and with the smooth
squared form ``increase(x, w) = V(next)**2 - V(now)**2`` (V >= 0, so the two comparisons are
the same). The radius of a cell is the distance, in the chosen norm, from the centre to the
nearest unsafe percept over all states of the cell:

    r* = min { ||w|| : x in X_i, c(x) + w in Z, increase(x, w) > 0 }.

Percept domain Z: every claim is made for percepts in the bounded box
``PERCEPT_DOMAIN`` (|d| <= 5 m, |psi| <= pi/2 rad). A certified radius r is always such that
the ball of radius r around c(x) lies inside Z for every x in the cell, so the claim "every
percept within r of the centre keeps the invariant" needs no domain qualifier; the radius
"inf" means "every percept in Z keeps the invariant" (Z is written into abstraction.json).

Invariant forms (``invariant_form.py``): the above is the paper's form, ``decrease``. With
``form`` the sublevel form, a percept is unsafe at a state of X_i ∩ Inv_c iff the next state
leaves Inv_c; the question is the same minimum with the form's terms (a disjunction of
unsafe terms, and state terms that restrict x to Inv_c), and ``margin`` is the form's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from explorer.abstraction.invariant_form import DECREASE, InvariantForm
from explorer.errors import ExplorerError
from explorer.systems import System
from explorer.systems import expr as E
from explorer.systems import interval as I

NormName = Literal["l2", "l1", "linf"]
NORMS: tuple[NormName, ...] = ("l2", "l1", "linf")

PERCEPT_DOMAIN: dict[str, tuple[float, float]] = {
    "d": (-5.0, 5.0),
    "psi": (-math.pi / 2, math.pi / 2),
}
"""The bounded percept box Z over which radii (and "inf") are claimed (metres, radians)."""

STATE_VARS = ("y", "theta")
OFFSET_VARS = ("w_d", "w_psi")
BOX_VARS = STATE_VARS + OFFSET_VARS


def check_norm(norm: str) -> NormName:
    if norm not in NORMS:
        raise ExplorerError(f"unknown norm {norm!r}; choose one of {', '.join(NORMS)}")
    return norm  # type: ignore[return-value]


def norm_of(w: np.ndarray, norm: NormName) -> np.ndarray:
    """Norm of offsets ``w`` (..., 2)."""
    w = np.asarray(w, float)
    if norm == "l2":
        return np.hypot(w[..., 0], w[..., 1])
    if norm == "l1":
        return np.abs(w[..., 0]) + np.abs(w[..., 1])
    return np.maximum(np.abs(w[..., 0]), np.abs(w[..., 1]))


def box_norm_bounds(
    lo: np.ndarray, hi: np.ndarray, norm: NormName
) -> tuple[np.ndarray, np.ndarray]:
    """Exact min and max of the norm over boxes of offsets ``[lo, hi]`` (N, 2) each.

    The minimum is attained at the point of the box closest to 0 (coordinate-wise clip), the
    maximum at the corner farthest from 0; both are exact for l1, l2 and linf. The minimum is
    rounded down by a relative 1e-15 so that it never exceeds the real value.
    """
    nearest = np.clip(0.0, lo, hi)
    farthest = np.maximum(np.abs(lo), np.abs(hi))
    low = norm_of(nearest, norm) * (1.0 - 1e-15)
    return low, norm_of(farthest, norm)


def unit_directions(count: int, norm: NormName, phase: float = 0.0) -> np.ndarray:
    """``count`` directions of unit norm, spread over the unit sphere of ``norm`` (count, 2)."""
    angles = phase + 2.0 * np.pi * np.arange(count) / count
    u = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return u / norm_of(u, norm)[:, None]


@dataclass
class CellProblem:
    """The safety question of one cell; see the module docstring.

    Attributes:
        system: the case study.
        invariant: "V1", "V2" or "V3".
        norm: "l2", "l1" or "linf".
        bounds: {"y": (lo, hi), "theta": (lo, hi)}.
        A: (2, 2) matrix; b: (2,) vector; the centre is A m*(x) + b.
        form: the invariant form (default the paper's one-step non-increase).
    """

    system: System
    invariant: str
    norm: NormName
    bounds: dict[str, tuple[float, float]]
    A: np.ndarray
    b: np.ndarray
    percept_domain: dict[str, tuple[float, float]] = field(
        default_factory=lambda: dict(PERCEPT_DOMAIN)
    )
    form: InvariantForm = DECREASE

    def __post_init__(self) -> None:
        self.system.check_invariant(self.invariant)
        self.norm = check_norm(self.norm)
        self.A = np.asarray(self.A, float).reshape(2, 2)
        self.b = np.asarray(self.b, float).reshape(2)
        if not (np.all(np.isfinite(self.A)) and np.all(np.isfinite(self.b))):
            raise ExplorerError("the centre map A, b holds NaN or infinite values")
        for axis in STATE_VARS:
            lo, hi = self.bounds[axis]
            if not lo <= hi:
                raise ExplorerError(f"empty cell: {axis} bounds {lo} > {hi}")
        self._x_fixed = 0.0
        self._cache: dict[str, object] = {}

    # ---------------------------------------------------------------- expressions
    def increase_expressions(self) -> tuple[E.Expr, E.Expr]:
        """``(increase(x, z), increase(x, w))``: V(next)**2 - V(now)**2 in z and in w."""
        now, nxt = self.system.invariant_expressions(self.invariant)
        inc_z = E.squared(nxt) - E.squared(now)
        gt = self.system.ground_truth_exprs
        centre = self.centre_expressions(gt)
        inc_w = E.substitute(
            inc_z,
            {"d": centre[0] + E.Var("w_d"), "psi": centre[1] + E.Var("w_psi")},
        )
        return inc_z, inc_w

    def unsafe_expressions(self) -> list[tuple[str, E.Expr, E.Expr]]:
        """The form's unsafe terms as ``(kind, term in z, term in w)``; unsafe iff one is > 0.

        The first term (the tracking error's) is always kept; a face of D whose term is
        proven <= 0 over the cell x Z by interval arithmetic cannot be crossed by any
        percept of Z from this cell, and is left out (every ball lies in Z).
        """
        if "unsafe_expressions" in self._cache:
            return self._cache["unsafe_expressions"]
        centre = self.centre_expressions(self.system.ground_truth_exprs)
        offset = {"d": centre[0] + E.Var("w_d"), "psi": centre[1] + E.Var("w_psi")}
        terms = self.form.unsafe_terms(self.system, self.invariant)
        boxes = {"x": (np.array(self._x_fixed),) * 2,
                 **{k: (np.array(lo), np.array(hi)) for k, (lo, hi) in self.bounds.items()},
                 **{k: (np.array(lo), np.array(hi)) for k, (lo, hi) in self.percept_domain.items()}}
        out = []
        for k, (kind, term) in enumerate(terms):
            if k > 0 and float(np.max(I.enclose(term, boxes)[1])) <= 0:
                continue
            out.append((kind, term, E.substitute(term, offset)))
        self._cache["unsafe_expressions"] = out
        return out

    def state_expressions(self) -> list[E.Expr]:
        """The form's state terms (in y, theta): the state is asked about iff all are <= 0."""
        return self.form.state_terms(self.system, self.invariant)

    def outside_form(self) -> bool:
        """Whether the form asks about no state of the cell (proven: X_i ∩ Inv_c is empty)."""
        for term in self.state_expressions():
            boxes = {"x": (np.array(self._x_fixed),) * 2,
                     **{k: (np.array(lo), np.array(hi)) for k, (lo, hi) in self.bounds.items()}}
            lo, _ = I.enclose(term, boxes)
            if float(np.min(lo)) > 0:
                return True
        return False

    def form_share(self, grid: int = 41) -> float:
        """Share of a grid of the cell's states that the form asks about (1 for the paper's)."""
        ys, ts = self.grid(grid, grid)
        return float(np.mean(self.form.contains(self.system, self.invariant,
                                                self.states(ys, ts))))

    def centre_expressions(self, gt: dict[str, E.Expr]) -> tuple[E.Expr, E.Expr]:
        A, b = self.A, self.b
        return (
            A[0, 0] * gt["d"] + A[0, 1] * gt["psi"] + float(b[0]),
            A[1, 0] * gt["d"] + A[1, 1] * gt["psi"] + float(b[1]),
        )

    def fixed_variables(self) -> dict[str, float]:
        """Variables bound to a point: x (no V depends on it: the lane is straight in x)."""
        return {"x": self._x_fixed}

    # ---------------------------------------------------------------- numpy
    def states(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        y, theta = np.broadcast_arrays(np.asarray(y, float), np.asarray(theta, float))
        return np.stack([np.full(y.shape, self._x_fixed), y, theta], axis=-1)

    def centre(self, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """c(x) = A m*(x) + b, shape (..., 2)."""
        states = self.states(y, theta)
        flat = states.reshape(-1, 3)
        zstar = self.system.ground_truth(flat)
        return (zstar @ self.A.T + self.b).reshape(states.shape[:-1] + (2,))

    def margin(self, y: np.ndarray, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The form's margin at states (y, theta) and percepts z (>= 0: safe). Paper's form:
        V(now) - V(next); sublevel: see ``InvariantForm.margin`` (+inf outside Inv_c)."""
        states = self.states(y, theta)
        shape = states.shape[:-1]
        z = np.broadcast_to(np.asarray(z, float), shape + (2,))
        out = self.form.margin(self.system, self.invariant, states.reshape(-1, 3),
                               z.reshape(-1, 2))
        return np.asarray(out).reshape(shape)

    def margin_w(self, y: np.ndarray, theta: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``margin`` at offsets w from the centre."""
        y, theta = np.broadcast_arrays(np.asarray(y, float), np.asarray(theta, float))
        w = np.asarray(w, float)
        shape = np.broadcast_shapes(y.shape, w.shape[:-1])
        y, theta = np.broadcast_to(y, shape), np.broadcast_to(theta, shape)
        return self.margin(y, theta, self.centre(y, theta) + np.broadcast_to(w, shape + (2,)))

    def in_percept_domain(self, z: np.ndarray) -> np.ndarray:
        (dlo, dhi), (plo, phi) = self.percept_domain["d"], self.percept_domain["psi"]
        z = np.asarray(z, float)
        return (z[..., 0] >= dlo) & (z[..., 0] <= dhi) & (z[..., 1] >= plo) & (z[..., 1] <= phi)

    def domain_cap(self) -> float:
        """The largest radius whose ball around c(x) stays in Z for every x in the cell.

        c is affine in (y, theta) for the lane ground truth, so the slack to each face of Z is
        smallest at a corner of the cell; corners and a fine grid are both checked to be safe
        for a non-affine m*. The distance to a face is the same in l1, l2 and linf.
        """
        (ylo, yhi), (tlo, thi) = self.bounds["y"], self.bounds["theta"]
        ys, ts = np.meshgrid(np.linspace(ylo, yhi, 9), np.linspace(tlo, thi, 9))
        c = self.centre(ys.ravel(), ts.ravel())
        (dlo, dhi), (plo, phi) = self.percept_domain["d"], self.percept_domain["psi"]
        slack = np.minimum.reduce(
            [c[:, 0] - dlo, dhi - c[:, 0], c[:, 1] - plo, phi - c[:, 1]]
        )
        # Margin for rounding and for a slightly non-affine m* between grid points.
        return float(slack.min()) * (1.0 - 1e-9) - 1e-12

    def grid(self, ny: int, nt: int) -> tuple[np.ndarray, np.ndarray]:
        """A ny x nt grid of states over the cell (edges included), flattened."""
        (ylo, yhi), (tlo, thi) = self.bounds["y"], self.bounds["theta"]
        ys, ts = np.meshgrid(np.linspace(ylo, yhi, ny), np.linspace(tlo, thi, nt), indexing="ij")
        return ys.ravel(), ts.ravel()
