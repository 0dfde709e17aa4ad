"""Certified radius: a rigorous lower bound of the distance from the centre to the nearest
unsafe percept, by interval branch and bound.

Ipopt (``radius.py``) is a local solver: its r_hat may lie above the true minimum r*, and then
a ball of radius r_hat holds unsafe percepts. The certificate proves a radius instead.

Method (a global minimisation of ||w|| over the unsafe region, by branch and bound over boxes
in (y, theta, w_d, w_psi), vectorised over thousands of boxes per step):

* ``increase(x, w) = V(next)**2 - V(now)**2`` with the percept ``z = c(x) + w`` substituted
  symbolically (``problem.CellProblem.increase_expressions``) is enclosed over each box by the
  mean-value form met with the natural interval extension (``systems/derivative_backend.py``), with outward
  rounding throughout.
* A box whose enclosure is ``<= 0`` is *proven*: no percept in it is unsafe. It is dropped.
* ``U`` is the best upper bound on r* known: the norm of a percept evaluated unsafe (Ipopt's
  checked point, box midpoints and nearest corners, boxes whose whole enclosure is > 0), or
  the domain cap (the ball must stay inside the percept domain Z). Boxes whose smallest norm
  is ``>= U`` are dropped: nothing in them can be nearer.
* Remaining boxes are split in two along the axis with the largest gradient-times-width
  ("smear"), best (smallest norm bound) first.

At every moment ``L = min(U, smallest norm bound of an unresolved box)`` is a valid lower bound
on r*: an unsafe point lies in an unresolved box (norm >= its bound) or in a dropped box whose
bound was >= U. This holds even if the point behind U was misjudged by rounding, so U's
numerics never affect soundness. The certified radius is ``L (1 - 1e-9)``, so the *closed*
ball of that radius holds no unsafe percept.

Stops when ``L >= (1 - rtol) U`` or ``U - L <= atol`` ("proven": the bound is tight), or when the
box budget is spent ("budget": L still stands, perhaps loose). If a state of the cell is
unsafe with the centre percept itself (w = 0), the status is "centre_unsafe" and the radius
None. Boxes around states where the centre is only just safe (the origin, where V(now) = 0)
cannot be proven, so L stays near 0 there: radius about 0, status "budget" or "proven" (with
U <= atol).

Invariant forms (``invariant_form.py``): the sublevel form's unsafe set is a disjunction
(leave a face of D, or V(next) > c) over the states of X_i ∩ Inv_c. The same search runs
on the maximum of the disjuncts' enclosures (a box is proven when every disjunct is <= 0
over it), and a box whose states are all outside Inv_c (the state term's enclosure > 0) is
proven too; a box counts as wholly unsafe only if all its states are in Inv_c.

"inf": only when no unsafe percept is known, :func:`prove_everywhere_safe` runs the same
branch and bound over (cell) x (percept domain Z, absolute coordinates) and claims "inf" only
if every box is proven.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from explorer.abstraction.problem import (
    OFFSET_VARS,
    STATE_VARS,
    CellProblem,
    box_norm_bounds,
    norm_of,
)
from explorer.errors import ExplorerError
from explorer.systems import expr as E
from explorer.systems import interval as I
from explorer.systems import numpy_backend
from explorer.systems.derivative_backend import mean_value_enclosure, saturations_continuous

DEFAULT_RTOL = 0.02
"""Stop when the certified bound is within 2 % of the best known unsafe distance."""
DEFAULT_ATOL = 1e-4
"""... or within 1e-4 (percept units: metres / radians) of it."""
DEFAULT_MAX_BOXES = 400_000
"""Box budget per cell (boxes enclosed); when spent, the last proven bound stands."""
DEFAULT_BATCH = 4096
CENTRE_GRID = 17
"""States per axis of the grid on which the centre (w = 0) is checked before the search."""
SHRINK = 1e-9
"""The certified radius is L (1 - SHRINK), so the closed ball is covered."""


@dataclass
class CertificateResult:
    """Outcome of the certificate of one cell.

    Attributes:
        radius: certified radius (a float >= 0), ``"inf"``, or None (centre unsafe / no ball).
        status: "proven", "budget", "centre_unsafe", "inf", "outside_domain".
        lower_bound: the proven lower bound L on r* (before the final shrink).
        upper_bound: the best known upper bound U on r* (inf if no unsafe percept is known).
        counterexample: an unsafe (state, percept) at distance ``upper_bound`` (if found).
        boxes: boxes enclosed; seconds: wall time.
    """

    radius: float | str | None
    status: str
    lower_bound: float
    upper_bound: float
    counterexample: dict[str, Any] | None = None
    boxes: int = 0
    seconds: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "lower_bound": _finite_or_none(self.lower_bound),
            "upper_bound": _finite_or_none(self.upper_bound),
            "counterexample": self.counterexample,
            "boxes": int(self.boxes),
            "seconds": round(float(self.seconds), 6),
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


class _Evaluator:
    """Enclosures and point values of the form's unsafe terms for batches of boxes.

    The paper's form has one term, increase(x, w). A form with several unsafe terms (a
    disjunction) is enclosed by the maximum of their enclosures (unsafe iff the maximum is
    > 0); its state terms (the state must satisfy every one <= 0) make a box *infeasible*
    when one is proven > 0 over it, and such a box is treated as proven safe.
    """

    def __init__(self, problem: CellProblem, absolute: bool = False) -> None:
        self.names = STATE_VARS + (("d", "psi") if absolute else OFFSET_VARS)
        self.roots = [z if absolute else w for _, z, w in problem.unsafe_expressions()]
        self.state_roots = problem.state_expressions()
        for root in self.roots + self.state_roots:
            free = E.free_variables(root)
            if "x" in free:
                raise ExplorerError(
                    f"{problem.system.name}: the invariant depends on x; the certificate "
                    "supports systems whose V does not (straight lanes or rows)"
                )
            unknown = free - set(self.names)
            if unknown:
                raise ExplorerError(f"unexpected variables {sorted(unknown)} in the invariant")
        self.root = self.roots[0]
        self.fixed: dict[str, float] = {}
        self.use_mean_value = all(saturations_continuous(r) for r in self.roots)

    def _enclose_one(self, root: E.Expr, lo_map, hi_map, width: np.ndarray):
        if self.use_mean_value:
            (flo, fhi), grad = mean_value_enclosure(root, lo_map, hi_map, self.fixed)
            smear = np.zeros_like(width)
            for i, g in enumerate(grad):
                if g is not None:
                    mag = np.maximum(np.abs(g[0]), np.abs(g[1]))
                    smear[:, i] = np.broadcast_to(mag, width[:, i].shape) * width[:, i]
        else:
            flo, fhi = I.enclose(
                root, {**self.fixed, **{k: (lo_map[k], hi_map[k]) for k in self.names}}
            )
            smear = width.copy()
        n = width.shape[0]
        return np.broadcast_to(flo, (n,)), np.broadcast_to(fhi, (n,)), smear

    def enclose(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Enclosure (lo, hi) of the largest unsafe term over boxes (N, 4), and smear scores
        (N, 4); boxes without a state the form asks about get (-inf, -inf)."""
        lo_map = {k: lo[:, i] for i, k in enumerate(self.names)}
        hi_map = {k: hi[:, i] for i, k in enumerate(self.names)}
        width = hi - lo
        flo, fhi, smear = self._enclose_one(self.roots[0], lo_map, hi_map, width)
        if len(self.roots) == 1 and not self.state_roots:
            return flo, fhi, smear
        flo, fhi, smear = flo.copy(), fhi.copy(), smear.copy()
        for root in self.roots[1:]:
            tlo, thi, tsmear = self._enclose_one(root, lo_map, hi_map, width)
            # Split along the axis that matters for the term nearest to deciding the box.
            smear = np.where((thi > fhi)[:, None], tsmear, smear)
            flo, fhi = np.maximum(flo, tlo), np.maximum(fhi, thi)
        feasible_everywhere = np.ones(lo.shape[0], bool)
        for root in self.state_roots:
            slo, shi = I.enclose(
                root, {**self.fixed, **{k: (lo_map[k], hi_map[k]) for k in self.names}}
            )
            slo, shi = np.broadcast_to(slo, flo.shape), np.broadcast_to(shi, flo.shape)
            infeasible = slo > 0
            flo = np.where(infeasible, -np.inf, flo)
            fhi = np.where(infeasible, -np.inf, fhi)
            feasible_everywhere &= shi <= 0
        # "Surely unsafe" needs every state of the box in Inv_c: otherwise widen lo to -inf.
        flo = np.where(feasible_everywhere, flo, -np.inf)
        return flo, fhi, smear

    def value(self, points: np.ndarray) -> np.ndarray:
        """Float value of the largest unsafe term at points (N, 4), -inf at states the form
        does not ask about (not rigorous; used to find unsafe points)."""
        env = {**self.fixed, **{k: points[:, i] for i, k in enumerate(self.names)}}
        n = points.shape[0]
        with np.errstate(all="ignore"):
            out = np.broadcast_to(numpy_backend.evaluate(self.roots[0], env), (n,))
            for root in self.roots[1:]:
                out = np.maximum(out, np.broadcast_to(numpy_backend.evaluate(root, env), (n,)))
            for root in self.state_roots:
                s = np.broadcast_to(numpy_backend.evaluate(root, env), (n,))
                out = np.where(s > 0, -np.inf, out)
        return out


def check_centre(problem: CellProblem, grid: int = CENTRE_GRID) -> dict[str, float] | None:
    """A state of the cell where the centre percept itself breaks the invariant, or None."""
    ys, ts = problem.grid(grid, grid)
    rng = np.random.default_rng(12345)
    (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
    ys = np.concatenate([ys, rng.uniform(ylo, yhi, 256)])
    ts = np.concatenate([ts, rng.uniform(tlo, thi, 256)])
    margin = problem.margin_w(ys, ts, np.zeros(2))
    bad = np.flatnonzero(margin < 0)
    if bad.size == 0:
        return None
    k = bad[np.argmin(margin[bad])]
    c = problem.centre(ys[k], ts[k])
    return {"y": float(ys[k]), "theta": float(ts[k]), "d": float(c[0]), "psi": float(c[1]),
            "margin": float(margin[k])}


def certify_cell(
    problem: CellProblem,
    incumbent: float | None = None,
    incumbent_point: dict[str, float] | None = None,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_boxes: int = DEFAULT_MAX_BOXES,
    batch: int = DEFAULT_BATCH,
    try_inf: bool = True,
) -> CertificateResult:
    """Certified radius of a cell (see the module docstring).

    Args:
        problem: the cell's question.
        incumbent: a known upper bound on r* (e.g. Ipopt's checked r_hat), or None. Only
            speeds the search; soundness does not depend on it.
        incumbent_point: the unsafe point behind ``incumbent`` (reported as counterexample).
        rtol, atol: stop when L >= (1 - rtol) U or U - L <= atol.
        max_boxes: box budget. batch: boxes per vectorised step.
        try_inf: when no unsafe percept is known, try to prove "inf" first.
    """
    start = time.perf_counter()
    centre_bad = check_centre(problem)
    if centre_bad is not None:
        return CertificateResult(
            None, "centre_unsafe", 0.0, 0.0, centre_bad, 0, time.perf_counter() - start
        )
    cap = problem.domain_cap()
    if cap <= 0:
        return CertificateResult(
            None, "outside_domain", 0.0, 0.0, None, 0, time.perf_counter() - start,
            {"cap": cap},
        )
    boxes_used = 0
    if (incumbent is None or not np.isfinite(incumbent)) and try_inf:
        inf_result = prove_everywhere_safe(problem, max_boxes=max_boxes // 2, batch=batch)
        boxes_used += inf_result.boxes
        if inf_result.status == "inf":
            inf_result.seconds = time.perf_counter() - start
            return inf_result
        if inf_result.counterexample is not None:
            cx = inf_result.counterexample
            w = np.array([cx["d"], cx["psi"]]) - problem.centre(cx["y"], cx["theta"])
            dist = float(norm_of(w, problem.norm))
            if incumbent is None or dist < incumbent:
                incumbent, incumbent_point = dist, cx
    result = _branch_and_bound(
        problem, cap, incumbent, incumbent_point, rtol=rtol, atol=atol,
        max_boxes=max(max_boxes - boxes_used, 1000), batch=batch,
    )
    result.boxes += boxes_used
    result.seconds = time.perf_counter() - start
    return result


def _initial_boxes(
    lo: np.ndarray, hi: np.ndarray, splits: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Split the box [lo, hi] (4,) uniformly ``splits[k]`` times along axis k."""
    edges = [np.linspace(lo[k], hi[k], splits[k] + 1) for k in range(len(splits))]
    grids_lo = np.meshgrid(*[e[:-1] for e in edges], indexing="ij")
    grids_hi = np.meshgrid(*[e[1:] for e in edges], indexing="ij")
    blo = np.stack([g.ravel() for g in grids_lo], axis=-1)
    bhi = np.stack([g.ravel() for g in grids_hi], axis=-1)
    # linspace returns the end points exactly, so the outer faces are the requested ones.
    return blo, bhi


def _branch_and_bound(
    problem: CellProblem,
    cap: float,
    incumbent: float | None,
    incumbent_point: dict[str, float] | None,
    *,
    rtol: float,
    atol: float,
    max_boxes: int,
    batch: int,
) -> CertificateResult:
    ev = _Evaluator(problem)
    norm = problem.norm
    upper = cap
    counterexample: dict[str, Any] | None = None
    if incumbent is not None and np.isfinite(incumbent) and incumbent < upper:
        upper = float(incumbent)
        counterexample = dict(incumbent_point) if incumbent_point else None
    (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
    root_lo = np.array([ylo, tlo, -upper, -upper])
    root_hi = np.array([yhi, thi, upper, upper])
    lo, hi = _initial_boxes(root_lo, root_hi, (2, 2, 4, 4))
    lb, _ = box_norm_bounds(lo[:, 2:], hi[:, 2:], norm)
    keep = lb < upper
    lo, hi, lb = lo[keep], hi[keep], lb[keep]
    boxes = 0
    status = "budget"

    def record_unsafe(points: np.ndarray, values: np.ndarray) -> None:
        nonlocal upper, counterexample
        unsafe = values > 0
        if not np.any(unsafe):
            return
        dist = norm_of(points[unsafe, 2:], norm)
        k = int(np.argmin(dist))
        if dist[k] < upper:
            upper = float(dist[k])
            p = points[unsafe][k]
            c = problem.centre(p[0], p[1])
            counterexample = {
                "y": float(p[0]), "theta": float(p[1]),
                "d": float(c[0] + p[2]), "psi": float(c[1] + p[3]),
            }

    while True:
        if lb.size == 0:
            status = "proven"
            break
        lowest = float(lb.min())
        if lowest >= (1.0 - rtol) * upper or upper - lowest <= atol:
            status = "proven"
            break
        if boxes >= max_boxes:
            break
        take = min(batch, lb.size)
        if take < lb.size:
            pick = np.argpartition(lb, take - 1)[:take]
            mask = np.zeros(lb.size, bool)
            mask[pick] = True
            blo, bhi = lo[mask], hi[mask]
            lo, hi, lb = lo[~mask], hi[~mask], lb[~mask]
        else:
            blo, bhi = lo, hi
            lo, hi, lb = lo[:0], hi[:0], lb[:0]
        boxes += blo.shape[0]
        flo, fhi, smear = ev.enclose(blo, bhi)
        open_ = ~(fhi <= 0)
        # Whole box unsafe: its nearest point is unsafe.
        surely = flo > 0
        if np.any(surely):
            nearest = np.concatenate(
                [0.5 * (blo[surely, :2] + bhi[surely, :2]),
                 np.clip(0.0, blo[surely, 2:], bhi[surely, 2:])], axis=1
            )
            record_unsafe(nearest, np.ones(nearest.shape[0]))
        blo, bhi, smear = blo[open_], bhi[open_], smear[open_]
        if blo.shape[0] == 0:
            continue
        mid = 0.5 * (blo + bhi)
        near = mid.copy()
        near[:, 2:] = np.clip(0.0, blo[:, 2:], bhi[:, 2:])
        points = np.concatenate([mid, near])
        values = ev.value(points)
        # The centre itself (w = 0) unsafe at some state: no ball at all.
        at_centre = np.all(near[:, 2:] == 0.0, axis=1) & (values[mid.shape[0]:] > 0)
        if np.any(at_centre):
            k = int(np.flatnonzero(at_centre)[0])
            c = problem.centre(near[k, 0], near[k, 1])
            return CertificateResult(
                None, "centre_unsafe", 0.0, 0.0,
                {"y": float(near[k, 0]), "theta": float(near[k, 1]),
                 "d": float(c[0]), "psi": float(c[1])},
                boxes,
            )
        record_unsafe(points, values)
        # Split along the axis of largest smear (fall back to relative width).
        bad = ~np.all(np.isfinite(smear), axis=1)
        if np.any(bad):
            smear[bad] = (bhi[bad] - blo[bad]) / (root_hi - root_lo + 1e-300)
        axis = np.argmax(smear, axis=1)
        rows = np.arange(blo.shape[0])
        split = 0.5 * (blo[rows, axis] + bhi[rows, axis])
        left_hi = bhi.copy()
        left_hi[rows, axis] = split
        right_lo = blo.copy()
        right_lo[rows, axis] = split
        clo = np.concatenate([blo, right_lo])
        chi = np.concatenate([left_hi, bhi])
        clb, _ = box_norm_bounds(clo[:, 2:], chi[:, 2:], norm)
        keep = clb < upper
        lo = np.concatenate([lo, clo[keep]])
        hi = np.concatenate([hi, chi[keep]])
        lb = np.concatenate([lb, clb[keep]])

    lower = min(upper, float(lb.min()) if lb.size else np.inf)
    lower = max(lower, 0.0)
    radius = lower * (1.0 - SHRINK)
    return CertificateResult(
        radius, status, lower, upper if counterexample is not None else np.inf,
        counterexample, boxes, details={"cap": cap, "mean_value": ev.use_mean_value},
    )


def prove_everywhere_safe(
    problem: CellProblem, *, max_boxes: int = DEFAULT_MAX_BOXES // 2, batch: int = DEFAULT_BATCH
) -> CertificateResult:
    """Try to prove that no percept of the domain Z is unsafe at any state of the cell.

    Branch and bound over (y, theta, d, psi) in cell x Z on increase(x, z). Returns status
    "inf" (proven), or "unsafe_found" with a counterexample, or "budget".
    """
    ev = _Evaluator(problem, absolute=True)
    (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
    (dlo, dhi), (plo, phi) = problem.percept_domain["d"], problem.percept_domain["psi"]
    lo, hi = _initial_boxes(np.array([ylo, tlo, dlo, plo]), np.array([yhi, thi, dhi, phi]),
                            (2, 2, 8, 8))
    boxes = 0
    while lo.shape[0]:
        if boxes >= max_boxes:
            return CertificateResult(None, "budget", 0.0, np.inf, None, boxes)
        blo, bhi = lo[:batch], hi[:batch]
        lo, hi = lo[batch:], hi[batch:]
        boxes += blo.shape[0]
        _flo, fhi, smear = ev.enclose(blo, bhi)
        open_ = ~(fhi <= 0)
        blo, bhi, smear = blo[open_], bhi[open_], smear[open_]
        if blo.shape[0] == 0:
            continue
        mid = 0.5 * (blo + bhi)
        values = ev.value(mid)
        if np.any(values > 0):
            k = int(np.argmax(values))
            p = mid[k]
            return CertificateResult(
                None, "unsafe_found", 0.0, np.inf,
                {"y": float(p[0]), "theta": float(p[1]), "d": float(p[2]), "psi": float(p[3])},
                boxes,
            )
        bad = ~np.all(np.isfinite(smear), axis=1)
        if np.any(bad):
            smear[bad] = bhi[bad] - blo[bad]
        axis = np.argmax(smear, axis=1)
        rows = np.arange(blo.shape[0])
        split = 0.5 * (blo[rows, axis] + bhi[rows, axis])
        left_hi = bhi.copy()
        left_hi[rows, axis] = split
        right_lo = blo.copy()
        right_lo[rows, axis] = split
        lo = np.concatenate([lo, blo, right_lo])
        hi = np.concatenate([hi, left_hi, bhi])
    return CertificateResult("inf", "inf", np.inf, np.inf, None, boxes)
