"""The checker: prove by interval branch and bound that Inv = {x in D : V(x) <= c} is
inductive under perfect perception with a margin, or return states where it is not.

For V = max_k V_k, the claim is: for every state x of D with V(x) <= c, the next state
x' = f(x, g(m*(x))) lies in D and V_k(x') <= (1 - margin) c for every k. (D lies inside the
safe set, which is checked first, so Inv is then a safe invariant set; the margin, relative
to c, is what lets perception errors be added later.)

Boxes cover D; over each box, with the outward-rounded interval arithmetic of
``explorer.systems.interval`` and the mean-value form of ``derivative_backend``:

* a box on which some V_k is > c holds no state of Inv: proven;
* otherwise, each k is proven when V_k(x') <= (1 - margin) c over the box, or when
  V_k(x') - (1 - margin) V_k(x) <= 0 over it (on Inv, V_k(x) <= c, so that implies the
  first: this is what closes boxes that straddle the level set, where the first test
  cannot), and each axis of D when x' stays within its bounds;
* a box proven on every count is dropped, the others are split in two along their widest
  side (relative to D).

Box midpoints and corners are evaluated with numpy: a point of Inv that breaks the claim is
a concrete counterexample (status "refuted"). The search stops when every box is proven
("proven"), when enough counterexamples are found, or when the box budget is spent or boxes
become too small to split ("budget", with the boxes left open).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import check_domain_safe
from explorer.abstraction.synthesis.templates import Candidate
from explorer.errors import ExplorerError
from explorer.systems import STATE_NAMES, System, numpy_backend
from explorer.systems import expr as E
from explorer.systems import interval as I
from explorer.systems.derivative_backend import mean_value_enclosure, saturations_continuous

DEFAULT_MARGIN = 0.001
"""V(x') <= (1 - margin) c: a margin of 0.1 % of c (the AgBot's lateral error shrinks only
about 0.5 % per step near the row's centre line, so a margin of that order cannot be met)."""
DEFAULT_MAX_BOXES = 2_000_000
DEFAULT_BATCH = 8192
INITIAL_SPLITS = 16
MIN_RELATIVE_WIDTH = 1e-10
"""Boxes narrower than this share of D on every side are left open, not split."""


@dataclass
class CheckResult:
    """The checker's verdict on one (V, c).

    Attributes:
        status: "proven", "refuted" (counterexamples found) or "budget" (neither).
        counterexamples: states of Inv that break the claim, each with V, V(x'), x' and why.
        open_boxes: boxes neither proven nor refuted when the search stopped (up to 20).
        boxes: boxes enclosed; seconds: wall time.
    """

    status: str
    boxes: int
    seconds: float
    counterexamples: list[dict[str, Any]] = field(default_factory=list)
    open_boxes: list[dict[str, list[float]]] = field(default_factory=list)

    @property
    def proven(self) -> bool:
        return self.status == "proven"


def closed_loop(system: System) -> dict[str, E.Expr]:
    """x' = f(x, g(m*(x))) per state name, as expressions in the state."""
    nxt = system.next_state_expressions()
    return {s: E.substitute(nxt[s], system.ground_truth_exprs) for s in STATE_NAMES}


class _Problem:
    """The expressions of the claim over the domain's axes, checked once."""

    def __init__(self, system: System, candidate: Candidate, level: float, margin: float,
                 domain: dict[str, tuple[float, float]]) -> None:
        if not (np.isfinite(level) and level > 0):
            raise ExplorerError(f"the level c must be a positive number, got {level!r}")
        if not 0 <= margin < 1:
            raise ExplorerError(f"the margin must be in [0, 1), got {margin!r}")
        check_domain_safe(system, domain)
        self.axes = tuple(domain)
        self.lo = np.array([domain[a][0] for a in self.axes], float)
        self.hi = np.array([domain[a][1] for a in self.axes], float)
        step = closed_loop(system)
        self.next_axes = [step[a] for a in self.axes]
        for root in [*candidate.terms, *self.next_axes]:
            extra = E.free_variables(root) - set(self.axes)
            if extra:
                raise ExplorerError(
                    f"{system.name}: the certificate's claim depends on {sorted(extra)}, "
                    f"outside the domain's axes {list(self.axes)}")
        self.now = list(candidate.terms)
        self.next = [E.substitute(t, {a: step[a] for a in self.axes}) for t in self.now]
        self.level = float(level)
        self.bound = (1.0 - margin) * self.level
        self.decrease = [n - (1.0 - margin) * v for n, v in zip(self.next, self.now)]
        self.mean_value = all(saturations_continuous(r) for r in self.next + self.next_axes)

    def boxes_of(self, lo: np.ndarray, hi: np.ndarray) -> tuple[dict, dict]:
        return ({a: lo[:, i] for i, a in enumerate(self.axes)},
                {a: hi[:, i] for i, a in enumerate(self.axes)})

    def enclose(self, root: E.Expr, lo_map: dict, hi_map: dict, n: int):
        if self.mean_value:
            (flo, fhi), _ = mean_value_enclosure(root, lo_map, hi_map)
        else:
            flo, fhi = I.enclose(root, {a: (lo_map[a], hi_map[a]) for a in self.axes})
        return np.broadcast_to(flo, (n,)), np.broadcast_to(fhi, (n,))

    def proven(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Which boxes are proven (see the module docstring)."""
        n = lo.shape[0]
        lo_map, hi_map = self.boxes_of(lo, hi)
        boxes = {a: (lo_map[a], hi_map[a]) for a in self.axes}
        outside = np.zeros(n, bool)
        for root in self.now:
            vlo, _ = I.enclose(root, boxes)
            outside |= np.broadcast_to(vlo, (n,)) > self.level
        ok = outside.copy()
        rest = np.flatnonzero(~outside)
        if rest.size:
            ok[rest] = self._claim_holds(lo[rest], hi[rest])
        return ok

    def _claim_holds(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Whether x' stays in D and every V_k(x') <= (1 - margin) c over each box."""
        n = lo.shape[0]
        lo_map, hi_map = self.boxes_of(lo, hi)
        ok = np.ones(n, bool)
        for i, root in enumerate(self.next_axes):
            alo, ahi = self.enclose(root, lo_map, hi_map, n)
            ok &= (alo >= self.lo[i]) & (ahi <= self.hi[i])
        for root, drop in zip(self.next, self.decrease):
            _, nhi = self.enclose(root, lo_map, hi_map, n)
            good = nhi <= self.bound
            unsure = np.flatnonzero(ok & ~good)
            if unsure.size:
                _, dhi = self.enclose(drop, {a: v[unsure] for a, v in lo_map.items()},
                                      {a: v[unsure] for a, v in hi_map.items()}, unsure.size)
                good[unsure] = dhi <= 0
            ok &= good
        return ok

    def violations(self, points: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Which points (N, axes) are states of Inv that break the claim, and their values."""
        env = {a: points[:, i] for i, a in enumerate(self.axes)}
        n = points.shape[0]
        with np.errstate(all="ignore"):
            v_now = np.max([np.broadcast_to(numpy_backend.evaluate(t, env), (n,))
                            for t in self.now], axis=0)
            v_next = np.max([np.broadcast_to(numpy_backend.evaluate(t, env), (n,))
                             for t in self.next], axis=0)
            nxt = np.stack([np.broadcast_to(numpy_backend.evaluate(r, env), (n,))
                            for r in self.next_axes], axis=-1)
        in_inv = (v_now <= self.level) & np.all((points >= self.lo) & (points <= self.hi), 1)
        leaves_d = ~np.all((nxt >= self.lo) & (nxt <= self.hi), axis=1)
        bad = in_inv & (leaves_d | ~(v_next <= self.bound))
        return bad, {"V": v_now, "V_next": v_next, "next": nxt, "leaves_D": leaves_d}


def check_certificate(
    system: System,
    candidate: Candidate,
    level: float,
    margin: float = DEFAULT_MARGIN,
    *,
    domain: dict[str, tuple[float, float]] | None = None,
    max_boxes: int = DEFAULT_MAX_BOXES,
    batch: int = DEFAULT_BATCH,
    max_counterexamples: int = 16,
) -> CheckResult:
    """Prove (V, c) or refute it (see the module docstring).

    Args:
        candidate: V; level: c; margin: relative to c.
        domain: D (default: the system's partition domain); must lie inside the safe set.
        max_boxes: box budget; max_counterexamples: stop after this many.
    """
    start = time.perf_counter()
    dom = {k: (float(v[0]), float(v[1])) for k, v in (domain or system.domain).items()}
    problem = _Problem(system, candidate, level, margin, dom)
    edges = [np.linspace(problem.lo[i], problem.hi[i], INITIAL_SPLITS + 1)
             for i in range(len(problem.axes))]
    grid_lo = np.meshgrid(*[e[:-1] for e in edges], indexing="ij")
    grid_hi = np.meshgrid(*[e[1:] for e in edges], indexing="ij")
    lo = np.stack([g.ravel() for g in grid_lo], axis=-1)
    hi = np.stack([g.ravel() for g in grid_hi], axis=-1)
    span = problem.hi - problem.lo
    boxes = 0
    found: list[dict[str, Any]] = []
    seen: set[tuple[float, ...]] = set()
    open_lo: list[np.ndarray] = []
    open_hi: list[np.ndarray] = []
    while lo.shape[0] and boxes < max_boxes and len(found) < max_counterexamples:
        blo, bhi = lo[-batch:], hi[-batch:]  # depth first: finer boxes sooner
        lo, hi = lo[:-batch], hi[:-batch]
        boxes += blo.shape[0]
        keep = ~problem.proven(blo, bhi)
        blo, bhi = blo[keep], bhi[keep]
        if blo.shape[0] == 0:
            continue
        points = np.concatenate([0.5 * (blo + bhi), blo, bhi,
                                 np.stack([blo[:, 0], bhi[:, 1]], 1),
                                 np.stack([bhi[:, 0], blo[:, 1]], 1)]) \
            if blo.shape[1] == 2 else np.concatenate([0.5 * (blo + bhi), blo, bhi])
        bad, values = problem.violations(points)
        for k in np.flatnonzero(bad):
            key = tuple(points[k])
            if key in seen or len(found) >= max_counterexamples:
                continue
            seen.add(key)
            found.append(_counterexample(problem, points[k], values, k))
        width = (bhi - blo) / span
        tiny = np.all(width <= MIN_RELATIVE_WIDTH, axis=1)
        open_lo.append(blo[tiny])
        open_hi.append(bhi[tiny])
        blo, bhi, width = blo[~tiny], bhi[~tiny], width[~tiny]
        rows = np.arange(blo.shape[0])
        axis = np.argmax(width, axis=1)
        split = 0.5 * (blo[rows, axis] + bhi[rows, axis])
        left_hi, right_lo = bhi.copy(), blo.copy()
        left_hi[rows, axis] = split
        right_lo[rows, axis] = split
        lo = np.concatenate([lo, blo, right_lo])
        hi = np.concatenate([hi, left_hi, bhi])
    if found:
        status = "refuted"
    elif lo.shape[0] or any(o.shape[0] for o in open_lo):
        status = "budget"
    else:
        status = "proven"
    left_lo = np.concatenate([*open_lo, lo]) if open_lo else lo
    left_hi = np.concatenate([*open_hi, hi]) if open_hi else hi
    open_boxes = [{a: [float(left_lo[j, i]), float(left_hi[j, i])]
                   for i, a in enumerate(problem.axes)} for j in range(min(20, left_lo.shape[0]))]
    return CheckResult(status, boxes, time.perf_counter() - start, found,
                       open_boxes if status != "proven" else [])


def _counterexample(problem: _Problem, point: np.ndarray, values: dict, k: int) -> dict[str, Any]:
    nxt = values["next"][k]
    if values["leaves_D"][k]:
        reason = "x' leaves D"
    elif values["V_next"][k] > problem.level:
        reason = "x' leaves Inv"
    else:
        reason = "V(x') above (1 - margin) c"
    return {
        "state": {a: float(point[i]) for i, a in enumerate(problem.axes)},
        "next": {a: float(nxt[i]) for i, a in enumerate(problem.axes)},
        "V": float(values["V"][k]), "V_next": float(values["V_next"][k]), "reason": reason,
    }
