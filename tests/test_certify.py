"""The certified radius against a brute-force minimum, and the interval enclosures it uses.

Brute force (``explorer.abstraction.scan.brute_force_radius``): a dense grid of states of the
cell times a dense fan of rays, the first unsafe radius on each ray bisected, then finer grids
around the best rays. Every value it returns is the distance of a percept evaluated unsafe,
so it is an upper bound on the true minimum r* (a grid can miss the minimiser, never undercut
it); the refinement brings it to within a fraction of a percent of r* here. Hence:

* certified <= r* <= brute force: the certificate may never exceed the brute force (a small
  tolerance covers floating-point evaluation of the margin at the brute-force point);
* certified >= 0.9 * brute force where that is positive (the certificate stops within
  ``rtol`` = 2 % of the best unsafe distance it knows, and brute force sits within a fraction
  of a percent of r*).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_radius import margin as reference_margin
from reference_radius import reference_radius

from explorer.abstraction.certify import certify_cell, check_centre, prove_everywhere_safe
from explorer.abstraction.problem import NORMS, CellProblem, box_norm_bounds, norm_of
from explorer.abstraction.scan import brute_force_radius, ray_scan
from explorer.partition import uniform_grid
from explorer.systems import expr as E
from explorer.systems import get_system
from explorer.systems.derivative_backend import mean_value_enclosure, saturations_continuous


@pytest.fixture(scope="module")
def ipopt():
    """Skip when Ipopt is genuinely unavailable (CI has it via scripts/setup.sh)."""
    from explorer.abstraction.radius import require_ipopt
    from explorer.errors import MissingToolError

    try:
        require_ipopt()
    except MissingToolError as error:
        pytest.skip(str(error))


def _reference(problem: CellProblem, **grid) -> float:
    """The independent dense-grid radius (tests/reference_radius.py) of the problem."""
    return reference_radius(problem.system.name, problem.invariant, problem.norm,
                            problem.bounds, problem.A, problem.b, **grid)


def reference_margin_at(problem: CellProblem, point: dict) -> float:
    """V(now) - V(next) at a (y, theta, d, psi) point, by the hand-written equations."""
    return float(reference_margin(problem.system.name, problem.invariant, point["y"],
                                  point["theta"], point["d"], point["psi"]))


COMBOS = [(s, v, n) for s in ("agbot", "gem") for v in ("V1", "V2", "V3") for n in NORMS]
A_PERTURBED = np.array([[0.97, 0.03], [-0.02, 0.94]])
B_PERTURBED = np.array([0.004, -0.003])


def _small_cell_problem(system_name: str, invariant: str, norm: str) -> CellProblem | None:
    """The first cell of a fine grid (split once more: a 'small' cell) with a safe centre
    and a positive scanned radius, walking the cells in a fixed order."""
    system = get_system(system_name)
    grid = uniform_grid(system.domain, "8x20" if system_name == "gem" else "20x20")
    order = np.random.default_rng(7).permutation(len(grid.cells))
    for k in order:
        cell = grid.cells[k].split()[0]
        problem = CellProblem(system, invariant, norm, cell.bounds, A_PERTURBED, B_PERTURBED)
        if check_centre(problem) is not None:
            continue
        scan = ray_scan(problem, problem.domain_cap())
        if 1e-3 < scan.radius < math.inf:
            return problem
    return None


@pytest.mark.parametrize("system_name,invariant,norm", COMBOS)
def test_certified_radius_below_brute_force_and_close_to_it(system_name, invariant, norm):
    problem = _small_cell_problem(system_name, invariant, norm)
    if problem is None:
        # agbot V2: the percept cannot change y' at all, so radii are 0, null or inf.
        assert (system_name, invariant) == ("agbot", "V2")
        return
    brute, point = brute_force_radius(problem, problem.domain_cap(), states=9, directions=72)
    assert point is not None and brute > 0
    # The brute-force point really is unsafe.
    assert problem.margin(np.array([point["y"]]), np.array([point["theta"]]),
                          np.array([[point["d"], point["psi"]]]))[0] < 0
    result = certify_cell(problem)
    assert isinstance(result.radius, float)
    assert result.radius <= brute * (1 + 1e-9) + 1e-12, (result.radius, brute)
    assert result.radius >= 0.9 * brute, (result.radius, brute, result.status)
    assert result.status == "proven"
    # The bounds against the independent reference: the lower bound is no more than the
    # hand-written equations' least unsafe distance, and the search's own unsafe point at
    # its upper bound really breaks the invariant by those equations.
    reference = _reference(problem)
    assert result.lower_bound <= reference * (1 + 1e-6) + 1e-9, (result.lower_bound, reference)
    cx = result.counterexample
    assert cx is not None and reference_margin_at(problem, cx) < 0, cx


@pytest.mark.ipopt
@pytest.mark.parametrize("system_name,invariant,norm",
                         [c for c in COMBOS if c[1] != "V2" or c[0] != "agbot"][::2])
def test_ipopt_estimate_not_above_brute_force(system_name, invariant, norm, ipopt):
    from explorer.abstraction.radius import estimate_radius

    problem = _small_cell_problem(system_name, invariant, norm)
    assert problem is not None
    cap = problem.domain_cap()
    brute, _ = brute_force_radius(problem, cap, states=9, directions=72)
    estimate = estimate_radius(problem, starts=3, scan=ray_scan(problem, cap), seed=1)
    # Ipopt's confirmed points are unsafe: r* <= r_hat; multi-start from the scan's rays
    # should find the global minimum, i.e. not stay above the brute-force value.
    assert estimate.radius <= brute * (1 + 1e-3) + 1e-9, (estimate.radius, brute)
    certified = certify_cell(problem, estimate.radius, estimate.point)
    reference = _reference(problem)
    assert 0.9 * reference <= certified.radius <= reference * (1 + 1e-6) + 1e-9, \
        (certified.radius, reference)
    assert set(estimate.branches) == set(problem.system.branches)
    for branch in estimate.branches.values():
        assert branch.status in {"found", "infeasible", "no_confirmed_point", "failed"}


@pytest.mark.ipopt
def test_infeasible_branch_is_recorded_and_proves_nothing(ipopt):
    """agbot, large positive heading: saturated_high is infeasible for Ipopt (far from the
    centre's branch); the radius still comes from the other branches and the certificate."""
    from explorer.abstraction.radius import estimate_radius

    system = get_system("agbot")
    cell = uniform_grid(system.domain, "10x10").cells[0]  # y, theta both at their minimum
    problem = CellProblem(system, "V1", "l2", cell.bounds, np.eye(2), np.zeros(2))
    estimate = estimate_radius(problem, starts=2, scan=ray_scan(problem, problem.domain_cap()))
    statuses = {b: r.status for b, r in estimate.branches.items()}
    assert statuses["saturated_high"] == "infeasible"
    assert math.isinf(estimate.branches["saturated_high"].radius)
    assert math.isfinite(estimate.radius)
    certified = certify_cell(problem, estimate.radius, estimate.point)
    reference = _reference(problem)
    assert 0.9 * reference <= certified.radius <= reference * (1 + 1e-6) + 1e-9, \
        (certified.radius, reference)


def test_centre_unsafe_cell_gets_no_radius():
    """V1 on agbot around y = theta = 0 (the paper's white band): with a biased centre the
    centre check finds a state where the centre percept breaks the invariant; with perfect
    perception the unsafe states form a thin sliver the branch and bound finds instead."""
    system = get_system("agbot")
    cell = uniform_grid(system.domain, "5x5").cells[2 * 5 + 2]
    biased = CellProblem(system, "V1", "l2", cell.bounds, np.eye(2), np.array([0.0, 0.02]))
    bad = check_centre(biased)
    assert bad is not None and bad["margin"] < 0
    result = certify_cell(biased)
    assert result.radius is None and result.status == "centre_unsafe"
    perfect = CellProblem(system, "V1", "l2", cell.bounds, np.eye(2), np.zeros(2))
    result = certify_cell(perfect)
    assert result.radius is None and result.status == "centre_unsafe"
    cx = result.counterexample
    margin = perfect.margin(np.array([cx["y"]]), np.array([cx["theta"]]),
                            np.array([[cx["d"], cx["psi"]]]))
    assert margin[0] < 0


def test_inf_radius_is_proven_over_the_percept_domain():
    """agbot V2: y' = y + v sin(theta) dT does not depend on the percept, so cells with y and
    theta of opposite signs keep |y| non-increasing for every percept."""
    system = get_system("agbot")
    cell = uniform_grid(system.domain, "5x5").cells[0 * 5 + 4]  # y < 0, theta > 0
    problem = CellProblem(system, "V2", "l2", cell.bounds, np.eye(2), np.zeros(2))
    result = certify_cell(problem)
    assert result.radius == "inf" and result.status == "inf"
    # and the claim holds on samples of the whole percept domain
    rng = np.random.default_rng(0)
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    y, t = rng.uniform(ylo, yhi, 5000), rng.uniform(tlo, thi, 5000)
    z = np.column_stack([rng.uniform(-5, 5, 5000), rng.uniform(-np.pi / 2, np.pi / 2, 5000)])
    assert np.all(problem.margin(y, t, z) >= 0)


def test_inf_is_not_claimed_when_a_percept_is_unsafe():
    system = get_system("gem")
    cell = uniform_grid(system.domain, "8x10").cells[0]
    problem = CellProblem(system, "V1", "l2", cell.bounds, np.eye(2), np.zeros(2))
    result = prove_everywhere_safe(problem, max_boxes=20000)
    assert result.status in ("unsafe_found", "budget")
    assert result.radius != "inf"


def test_budget_exhausted_keeps_a_valid_bound():
    system = get_system("gem")
    cell = uniform_grid(system.domain, "8x10").cells[3]
    problem = CellProblem(system, "V3", "l2", cell.bounds, A_PERTURBED, B_PERTURBED)
    tight = certify_cell(problem)
    starved = certify_cell(problem, max_boxes=1000, batch=256, rtol=1e-6, atol=0.0)
    assert starved.status == "budget"
    assert 0 <= starved.radius <= tight.upper_bound


@pytest.mark.parametrize("norm", NORMS)
def test_box_norm_bounds_are_exact_extremes(norm):
    rng = np.random.default_rng(3)
    lo = rng.uniform(-1, 1, (200, 2))
    hi = lo + rng.uniform(0, 1, (200, 2))
    low, high = box_norm_bounds(lo, hi, norm)
    samples = lo[:, None, :] + (hi - lo)[:, None, :] * rng.uniform(0, 1, (200, 500, 2))
    values = norm_of(samples, norm)
    assert np.all(values.min(axis=1) >= low)
    assert np.all(values.max(axis=1) <= high * (1 + 1e-12))


@settings(max_examples=40, deadline=None, database=None)
@given(
    system_name=st.sampled_from(["gem", "agbot"]),
    invariant=st.sampled_from(["V1", "V2", "V3"]),
    centre=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-0.8, 0.8),
                     st.floats(-0.8, 0.8)),
    half=st.tuples(st.floats(1e-4, 0.2), st.floats(1e-4, 0.2), st.floats(1e-4, 0.5),
                   st.floats(1e-4, 0.5)),
    seed=st.integers(0, 2**16),
)
def test_mean_value_enclosure_contains_sampled_values(system_name, invariant, centre, half,
                                                      seed):
    """Soundness of the enclosure the certificate uses, by sampling (Pyomo's FBBT tests do the
    same for their interval kernels)."""
    system = get_system(system_name)
    now, nxt = system.invariant_expressions(invariant)
    root = E.squared(nxt) - E.squared(now)
    assert saturations_continuous(root)
    names = ("y", "theta", "d", "psi")
    lo = {k: np.array([c - h]) for k, c, h in zip(names, centre, half)}
    hi = {k: np.array([c + h]) for k, c, h in zip(names, centre, half)}
    (flo, fhi), _ = mean_value_enclosure(root, lo, hi, {"x": 0.0})
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 1, (2000, 4))
    u[:16] = np.array(np.meshgrid(*[[0, 1]] * 4)).reshape(4, -1).T  # the corners
    pts = {k: lo[k] + (hi[k] - lo[k]) * u[:, i] for i, k in enumerate(names)}
    from explorer.systems import numpy_backend

    values = numpy_backend.evaluate(root, {"x": 0.0, **pts})
    assert np.all(values >= flo[0] - 1e-12) and np.all(values <= fhi[0] + 1e-12)


# ------------------------------------------------------------ against the independent reference
@settings(max_examples=12, deadline=None, database=None, derandomize=True)
@given(
    system_name=st.sampled_from(["gem", "agbot"]),
    invariant=st.sampled_from(["V1", "V2", "V3"]),
    norm=st.sampled_from(list(NORMS)),
    corner=st.tuples(st.floats(0.0, 0.85), st.floats(0.0, 0.85)),
    size=st.tuples(st.floats(0.04, 0.15), st.floats(0.04, 0.15)),
    a=st.tuples(*[st.floats(-0.12, 0.12)] * 4),
    b=st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02)),
)
def test_certified_radius_against_the_reference_over_cells_and_centre_maps(
        system_name, invariant, norm, corner, size, a, b):
    """Random cells, A = I + perturbation and b: the certified radius is never above the
    hand-written equations' dense-grid minimum, and within 20 % below it; no radius comes
    with a real unsafe centre point; "inf" only where the grid finds no unsafe percept."""
    system = get_system(system_name)
    bounds = {}
    for axis, c, w in zip(("y", "theta"), corner, size):
        lo, hi = system.domain[axis]
        bounds[axis] = (lo + c * (hi - lo), lo + min(c + w, 1.0) * (hi - lo))
    A = np.eye(2) + np.reshape(a, (2, 2))
    problem = CellProblem(system, invariant, norm, bounds, A, np.asarray(b))
    result = certify_cell(problem)
    reference = _reference(problem, states=13, directions=72, steps=48)
    if result.radius is None:  # the certificate's reason must be real by the reference too
        if result.status == "centre_unsafe":
            assert reference_margin_at(problem, result.counterexample) < 0
        else:
            assert result.status == "outside_domain"
        return
    if result.radius == "inf":
        assert reference >= problem.domain_cap() * (1 - 1e-9), reference
        return
    assert result.radius <= reference * (1 + 1e-6) + 1e-9, (result.radius, reference)
    assert result.radius >= 0.8 * reference - 1e-4, (result.radius, reference, result.status)
