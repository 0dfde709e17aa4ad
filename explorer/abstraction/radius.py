"""Algorithm 2 (MinDist) with Pyomo + Ipopt: the estimated radius r_hat of a cell.

For every controller branch, Ipopt minimises the distance from the centre to a percept that
breaks the invariant:

    min   ||z - (A m*(x) + b)||
    s.t.  x in the cell (bounds on y, theta),  z in the percept domain Z (bounds on d, psi),
          the branch's guard constraints (the closed region where that branch is taken),
          V(next)**2 - V(now)**2 >= MARGIN.

``MARGIN`` (1e-7, on squared tracking errors) turns the strict "V(next) > V(now)" into the
closed constraint a solver needs, with room for Ipopt's constraint tolerance, so that a point
it returns is unsafe when the margin is evaluated again in numpy. Norms: l2 minimises the
squared distance (reported as its square root); l1 and linf use auxiliary variables
(t >= +-e) so every problem stays smooth.

Multi-start: the model of a (cell, branch) is built once (a ``PyomoNLP`` over the Pyomo model,
handed to Ipopt through Pyomo's cyipopt interface) and solved from ``starts`` initial points:
the nearest unsafe percepts of a numpy ray scan that lie in the branch (``scan.py``), then
points spread over the cell with percepts on rings around the centre. Ipopt is local and
proves nothing: a returned point counts only if numpy confirms it lies in the cell and breaks
the invariant; then its distance is an upper bound on r*. A branch Ipopt calls infeasible is
just that (no point found), not a proof that the branch is safe. ``r_hat`` is the smallest
confirmed distance over branches (inf if none); for the sublevel form, every branch is solved
once per disjunct of the unsafe set (leave each face of D, V(next) > c) with the state held
in Inv_c (V(now)**2 <= c**2), each from the same starts. The certificate (``certify.py``)
turns this estimate into a proven radius.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from explorer.abstraction.problem import CellProblem, norm_of, unit_directions
from explorer.abstraction.scan import ScanResult
from explorer.errors import SETUP_COMMAND, MissingToolError

INFEASIBLE_STOP = 2
"""A branch stops after this many starts if Ipopt called every one of them infeasible."""

MARGIN = 1e-7
"""Ipopt's constraint is V(next)**2 - V(now)**2 >= MARGIN."""

IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-9,
    "acceptable_tol": 1e-7,
    "constr_viol_tol": 1e-10,
    "max_iter": 200,
    "honor_original_bounds": "yes",
    "mu_strategy": "monotone",
}
"""Ipopt's options are type-strict: floats stay floats (``0.0``, not ``0``)."""

_STATUS = {
    0: "optimal",
    1: "acceptable",
    2: "infeasible",
    3: "search_direction_too_small",
    4: "diverging",
    5: "user_stop",
    6: "feasible_point_found",
    -1: "max_iterations",
    -2: "restoration_failed",
    -3: "error_in_step",
    -4: "max_cpu_time",
    -10: "not_enough_degrees_of_freedom",
    -11: "invalid_problem",
    -12: "invalid_option",
    -13: "invalid_number",
    -100: "unrecoverable_exception",
    -101: "non_ipopt_exception",
    -102: "insufficient_memory",
    -199: "internal_error",
}


@dataclass
class BranchResult:
    """What Ipopt found on one controller branch.

    Attributes:
        status: "found" (a confirmed unsafe percept), "infeasible" (Ipopt called every start
            infeasible: no proof of safety), "no_confirmed_point" (solutions did not pass
            the numpy check), or "failed".
        radius: smallest confirmed distance on this branch (inf if none).
        point: the confirmed unsafe (y, theta, d, psi) at that distance.
        starts: starts tried; seconds: wall time; ipopt: count of Ipopt statuses.
    """

    status: str
    radius: float
    point: dict[str, float] | None
    starts: int
    seconds: float
    ipopt: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "radius": float(self.radius) if math.isfinite(self.radius) else None,
            "point": self.point,
            "starts": self.starts,
            "seconds": round(self.seconds, 6),
            "ipopt": dict(self.ipopt),
        }


@dataclass
class RadiusResult:
    """r_hat over all branches and the per-branch results."""

    radius: float
    point: dict[str, float] | None
    branches: dict[str, BranchResult]
    seconds: float


_IPOPT_OK = False


def require_ipopt() -> None:
    """Raise MissingToolError unless Ipopt runs through Pyomo's cyipopt interface."""
    global _IPOPT_OK
    if _IPOPT_OK:
        return
    import pyomo.environ  # noqa: F401  (registers the solver plugins)

    from explorer.tools import configure_environment, ipopt_available

    configure_environment()
    ok, detail = ipopt_available()
    if not ok:
        raise MissingToolError("Ipopt (through Pyomo)", fix=SETUP_COMMAND, detail=detail)
    _IPOPT_OK = True


class _BranchModel:
    """The Pyomo model of one (cell, branch), compiled once, re-solved from many starts."""

    def __init__(self, problem: CellProblem, branch: str, term: int | None = None) -> None:
        import pyomo.environ as pyo
        from pyomo.contrib.pynumero.interfaces.cyipopt_interface import CyIpoptNLP
        from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

        from explorer.systems import pyomo_backend

        self.problem = problem
        system = problem.system
        (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
        (dlo, dhi), (plo, phi) = problem.percept_domain["d"], problem.percept_domain["psi"]
        m = pyo.ConcreteModel()
        m.y = pyo.Var(bounds=(ylo, yhi), initialize=0.5 * (ylo + yhi))
        m.theta = pyo.Var(bounds=(tlo, thi), initialize=0.5 * (tlo + thi))
        m.d = pyo.Var(bounds=(dlo, dhi), initialize=0.0)
        m.psi = pyo.Var(bounds=(plo, phi), initialize=0.0)
        env = {"x": 0.0, "y": m.y, "theta": m.theta, "d": m.d, "psi": m.psi}
        gt = system.ground_truth_exprs
        c_d_expr, c_psi_expr = problem.centre_expressions(gt)
        c_d, _ = pyomo_backend.to_pyomo(c_d_expr, env)
        c_psi, _ = pyomo_backend.to_pyomo(c_psi_expr, env)
        e_d, e_psi = m.d - c_d, m.psi - c_psi
        norm = problem.norm
        if norm == "l2":
            m.obj = pyo.Objective(expr=e_d * e_d + e_psi * e_psi)
        elif norm == "l1":
            m.t_d = pyo.Var(bounds=(0.0, None), initialize=0.0)
            m.t_psi = pyo.Var(bounds=(0.0, None), initialize=0.0)
            m.abs = pyo.ConstraintList()
            for t, e in ((m.t_d, e_d), (m.t_psi, e_psi)):
                m.abs.add(t - e >= 0.0)
                m.abs.add(t + e >= 0.0)
            m.obj = pyo.Objective(expr=m.t_d + m.t_psi)
        else:
            m.t = pyo.Var(bounds=(0.0, None), initialize=0.0)
            m.abs = pyo.ConstraintList()
            for e in (e_d, e_psi):
                m.abs.add(m.t - e >= 0.0)
                m.abs.add(m.t + e >= 0.0)
            m.obj = pyo.Objective(expr=m.t)
        if term is None:  # the paper's form, exactly as it always was built
            s_now, s_next, guards = system.pyomo_invariant(problem.invariant, env, branch)
            m.unsafe = pyo.Constraint(expr=s_next - s_now >= MARGIN)
        else:  # one disjunct of the form's unsafe set, at states the form asks about
            _, expression, _ = problem.unsafe_expressions()[term]
            unsafe, guards = pyomo_backend.to_pyomo(expression, env, branch)
            m.unsafe = pyo.Constraint(expr=unsafe >= MARGIN)
            m.states = pyo.ConstraintList()
            for state_term in problem.state_expressions():
                value, more = pyomo_backend.to_pyomo(state_term, env, branch)
                guards = guards + more
                m.states.add(value <= 0.0)
        m.guards = pyo.ConstraintList()
        for guard in guards:
            if guard.lower is not None:
                m.guards.add(guard.expression >= float(guard.lower))
            if guard.upper is not None:
                m.guards.add(guard.expression <= float(guard.upper))
        self.model = m
        self.nlp = PyomoNLP(m)
        self.variables = self.nlp.get_pyomo_variables()
        self.names = [v.local_name for v in self.variables]
        self.solver = CyIpoptNLP(self.nlp)
        for key, value in IPOPT_OPTIONS.items():
            self.solver.add_option(key, value)

    def solve(self, y: float, theta: float, d: float, psi: float) -> tuple[np.ndarray, int]:
        """Solve from a start; returns (y, theta, d, psi) of Ipopt's answer and its status."""
        c = self.problem.centre(y, theta)
        values = {"y": y, "theta": theta, "d": d, "psi": psi}
        e = np.abs(np.array([d, psi]) - c)
        values.update({"t_d": e[0], "t_psi": e[1], "t": float(e.max())})
        x0 = np.array([values[name] for name in self.names], dtype=float)
        lb, ub = self.nlp.primals_lb(), self.nlp.primals_ub()
        x0 = np.clip(x0, lb, ub)
        x, info = self.solver.solve(x0)
        out = np.array([x[self.names.index(k)] for k in ("y", "theta", "d", "psi")])
        return out, int(info["status"])


def start_points(
    problem: CellProblem,
    branch: str,
    count: int,
    scan: ScanResult | None,
    seed: int,
    r_guess: float,
) -> list[tuple[float, float, float, float]]:
    """Initial (y, theta, d, psi) for one branch: scan hits in the branch, then spread points.

    Spread points: states from a seeded Latin hypercube over the cell; percepts on rings of
    radius r_guess * (0.5, 1, 2) around the centre in evenly turning directions.
    """
    system = problem.system
    starts: list[tuple[float, float, float, float]] = []
    if scan is not None and scan.distance.size:
        branch_of = system.branch_of(scan.percepts)
        chosen = np.flatnonzero(branch_of == branch)
        # The best hits first, but from different states where possible.
        seen: set[tuple[float, float]] = set()
        for k in chosen:
            key = (round(float(scan.y[k]), 12), round(float(scan.theta[k]), 12))
            if key in seen and len(chosen) > count:
                continue
            seen.add(key)
            starts.append((float(scan.y[k]), float(scan.theta[k]),
                           float(scan.percepts[k, 0]), float(scan.percepts[k, 1])))
            if len(starts) >= max(1, count // 2):
                break
    rng = np.random.default_rng(seed)
    rest = count - len(starts)
    if rest > 0:
        (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
        uy = (rng.permutation(rest) + rng.uniform(size=rest)) / rest
        ut = (rng.permutation(rest) + rng.uniform(size=rest)) / rest
        ys, ts = ylo + uy * (yhi - ylo), tlo + ut * (thi - tlo)
        dirs = unit_directions(max(rest, 1), problem.norm, phase=rng.uniform(0, 2 * np.pi))
        rings = r_guess * np.array([1.0, 0.5, 2.0])
        c = problem.centre(ys, ts)
        for k in range(rest):
            z = c[k] + dirs[k] * rings[k % rings.size]
            starts.append((float(ys[k]), float(ts[k]), float(z[0]), float(z[1])))
    return starts[:count]


def estimate_radius(
    problem: CellProblem,
    *,
    starts: int = 4,
    scan: ScanResult | None = None,
    seed: int = 0,
    branches: tuple[str, ...] | None = None,
) -> RadiusResult:
    """r_hat of a cell: Ipopt multi-start on every controller branch (see module docstring).

    Raises:
        MissingToolError: Ipopt is not available through Pyomo.
    """
    require_ipopt()
    begin = time.perf_counter()
    system = problem.system
    results: dict[str, BranchResult] = {}
    best, best_point = math.inf, None
    r_guess = scan.radius if scan is not None and math.isfinite(scan.radius) else 0.1
    r_guess = max(r_guess, 1e-3)
    # The paper's form is one problem per branch; a form with a disjunction of unsafe terms
    # is one problem per (branch, term), each from its own starts, merged per branch.
    terms: list[int | None] = (
        [None] if problem.form.name == "decrease" else list(range(len(problem.unsafe_expressions())))
    )
    for b_index, branch in enumerate(branches or system.branches):
        t0 = time.perf_counter()
        counts: dict[str, int] = {}
        radius, point = math.inf, None
        tried = 0
        points = start_points(problem, branch, starts, scan, seed * 7919 + b_index, r_guess)
        for term in terms:
            try:
                model = _BranchModel(problem, branch, term)
            except Exception as error:  # noqa: BLE001 - a model Pyomo cannot compile: recorded, not fatal
                counts[type(error).__name__] = counts.get(type(error).__name__, 0) + 1
                continue
            tried_term, infeasible_before = 0, counts.get("infeasible", 0)
            for y0, t0_, d0, p0 in points:
                infeasible = counts.get("infeasible", 0) - infeasible_before
                if (not math.isfinite(radius) and infeasible >= INFEASIBLE_STOP
                        and infeasible == tried_term):
                    break  # every start so far was called infeasible: stop this problem early
                tried += 1
                tried_term += 1
                try:
                    sol, status = model.solve(y0, t0_, d0, p0)
                except Exception as error:  # noqa: BLE001 - Ipopt evaluation errors and the like
                    name = type(error).__name__
                    counts[name] = counts.get(name, 0) + 1
                    continue
                name = _STATUS.get(status, f"status_{status}")
                counts[name] = counts.get(name, 0) + 1
                dist = confirm(problem, sol)
                if dist is not None and dist < radius:
                    radius = dist
                    point = {"y": float(sol[0]), "theta": float(sol[1]),
                             "d": float(sol[2]), "psi": float(sol[3])}
        if tried == 0 and counts and "infeasible" not in counts:
            results[branch] = BranchResult("failed", math.inf, None, 0,
                                           time.perf_counter() - t0, counts)
            continue
        if math.isfinite(radius):
            status = "found"
        elif counts and set(counts) <= {"infeasible"}:
            status = "infeasible"
        elif counts:
            status = "no_confirmed_point"
        else:
            status = "failed"
        results[branch] = BranchResult(status, radius, point, tried,
                                       time.perf_counter() - t0, counts)
        if radius < best:
            best, best_point = radius, point
    return RadiusResult(best, best_point, results, time.perf_counter() - begin)


def confirm(problem: CellProblem, solution: np.ndarray) -> float | None:
    """Distance of Ipopt's answer if numpy confirms it: in the cell, in Z, and unsafe."""
    y, theta, d, psi = (float(v) for v in solution)
    if not all(math.isfinite(v) for v in (y, theta, d, psi)):
        return None
    (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
    if not (ylo <= y <= yhi and tlo <= theta <= thi):
        return None
    z = np.array([d, psi])
    if not problem.in_percept_domain(z):
        return None
    if not float(problem.margin(np.array([y]), np.array([theta]), z[None, :])[0]) < 0:
        return None
    return float(norm_of(z - problem.centre(y, theta), problem.norm))
