"""The sublevel invariant form: Inv_c = {x in D : V(m*(x)) <= c}.

Certified radius against a dense-grid brute force, the form's bad input, the engine's
"outside the invariant" cells, precision and closed-loop rates. CBMC checks are in
test_sublevel_cbmc.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from explorer.abstraction import certify as C
from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.invariant_form import (
    DECREASE,
    check_domain_safe,
    form_from_json,
    make_form,
    max_level,
)
from explorer.abstraction.model import validation_errors
from explorer.abstraction.precision import cell_precision
from explorer.abstraction.problem import CellProblem
from explorer.abstraction.scan import brute_force_radius, ray_scan
from explorer.abstraction.synthetic import synthetic_samples
from explorer.errors import ExplorerError
from explorer.partition import uniform_grid
from explorer.report.precision_maps import write_heatmap
from explorer.systems import get_system

A_PERTURBED = np.array([[0.95, 0.03], [-0.02, 0.9]])
B_PERTURBED = np.array([0.01, -0.008])


def _problem(system_name, bounds, level="auto", A=A_PERTURBED, b=B_PERTURBED):
    system = get_system(system_name)
    form = make_form(system, "V1", "sublevel", level)
    return CellProblem(system, "V1", "l2", bounds, A, b, form=form)


# ------------------------------------------------------------------ radius vs brute force
CELLS = [
    # GEM at the y face of D: leaving D bounds the ball
    ("gem", {"y": (0.9, 1.2), "theta": (0.0, 0.05)}, "auto"),
    # AgBot near a corner of D, heading out of the row (theta face)
    ("agbot", {"y": (-0.1824, -0.1596), "theta": (-math.pi / 6, -0.4712)}, "auto"),
    # GEM cell cut by the level set V1 = 0.2: only part of the cell is in Inv_c
    ("gem", {"y": (0.0, 0.3), "theta": (0.15, 0.2)}, 0.2),
]


@pytest.mark.parametrize("system_name,bounds,level", CELLS)
def test_certified_sublevel_radius_within_5_percent_below_brute_force(system_name, bounds,
                                                                       level):
    problem = _problem(system_name, bounds, level)
    assert C.check_centre(problem) is None
    cap = problem.domain_cap()
    scan = ray_scan(problem, cap)
    cert = C.certify_cell(problem, scan.radius if math.isfinite(scan.radius) else None, None)
    brute, point = brute_force_radius(problem, cap, states=15, directions=120)
    assert math.isfinite(brute) and isinstance(cert.radius, float)
    # the brute-force point really is unsafe at a state of X_i ∩ Inv_c
    assert problem.margin(np.array([point["y"]]), np.array([point["theta"]]),
                          np.array([[point["d"], point["psi"]]]))[0] < 0
    assert cert.radius <= brute
    assert cert.radius >= 0.95 * brute


def test_partial_cell_asks_only_about_states_in_the_invariant_set():
    problem = _problem("gem", {"y": (0.0, 0.3), "theta": (0.15, 0.2)}, 0.2)
    assert 0 < problem.form_share() < 1
    ys, ts = problem.grid(21, 21)
    inside = problem.form.contains(problem.system, "V1", problem.states(ys, ts))
    far = np.full((ys.size, 2), 4.0)  # a percept far out of the ball: unsafe where asked
    margin = problem.margin(ys, ts, problem.centre(ys, ts) + far * 0.1)
    assert np.all(np.isinf(margin[~inside]))
    assert np.all(np.isfinite(margin[inside]))


def test_cell_outside_the_invariant_set_is_proven_empty():
    problem = _problem("gem", {"y": (0.9, 1.2), "theta": (0.2, math.pi / 12)}, 0.1)
    assert problem.outside_form()
    assert not _problem("gem", {"y": (0.0, 0.3), "theta": (0.15, 0.2)}, 0.2).outside_form()


def test_agbot_corner_cell_certified_by_the_paper_leaves_d_and_has_no_sublevel_ball():
    system = get_system("agbot")
    bounds = dict(uniform_grid(system.domain, "20x20").cells[-1].bounds)  # 19_19 corner
    paper = CellProblem(system, "V1", "l2", bounds, np.eye(2), np.zeros(2))
    r_paper = C.certify_cell(paper, None, None).radius
    assert isinstance(r_paper, float) and r_paper > 0.4
    # a state of the cell that leaves D (and the safe set) with a percept of that ball
    state = np.array([0.0, bounds["y"][1], bounds["theta"][1]])
    centre = system.ground_truth(state)
    assert not system.in_domain(system.step(state, centre))
    assert system.is_unsafe(system.step(state, centre))
    sub = CellProblem(system, "V1", "l2", bounds, np.eye(2), np.zeros(2),
                      form=make_form(system, "V1", "sublevel", "auto"))
    result = C.certify_cell(sub, None, None)
    assert result.radius is None and result.status == "centre_unsafe"


# ------------------------------------------------------------------ bad input
def test_bad_level_and_form_give_clear_errors():
    system = get_system("gem")
    top = max_level(system, "V1", system.domain)
    assert top == pytest.approx(math.pi / 12 + math.atan(0.45 * 1.2 / 2.8), rel=1e-12)
    with pytest.raises(ExplorerError, match="positive"):
        make_form(system, "V1", "sublevel", -0.1)
    with pytest.raises(ExplorerError, match="positive"):
        make_form(system, "V1", "sublevel", 0)
    with pytest.raises(ExplorerError, match="above the maximum of V1 over the domain"):
        make_form(system, "V1", "sublevel", top * 1.01)
    with pytest.raises(ExplorerError, match="a number or auto"):
        make_form(system, "V1", "sublevel", "high")
    with pytest.raises(ExplorerError, match="unknown invariant form 'ring'"):
        make_form(system, "V1", "ring")
    with pytest.raises(ExplorerError, match="--form sublevel only"):
        make_form(system, "V1", "decrease", 0.2)
    assert make_form(system, "V1", "sublevel", top).level == top


def test_domain_outside_the_safe_set_is_refused():
    system = get_system("agbot")
    with pytest.raises(ExplorerError, match="not inside the safe set"):
        make_form(system, "V1", "sublevel", "auto",
                  domain={"y": (-0.3, 0.3), "theta": (-0.5, 0.5)})
    with pytest.raises(ExplorerError, match="does not bound theta"):
        check_domain_safe(system, {"y": (-0.2, 0.2)})
    check_domain_safe(system, system.domain)


def test_cli_refuses_an_unknown_form(tmp_path, capsys):
    from explorer.cli import main

    samples = synthetic_samples("agbot", 400, seed=1)
    from explorer.samples import write_samples

    write_samples(tmp_path / "s", samples, {"system": "agbot"})
    code = main(["abstract", "--samples", str(tmp_path / "s"), "--form", "ring",
                 "--out", str(tmp_path / "a.json")])
    assert code != 0
    assert "unknown invariant form 'ring'" in capsys.readouterr().err
    assert not (tmp_path / "a.json").exists()


def test_auto_level_is_recorded_with_its_rule():
    system = get_system("agbot")
    form = make_form(system, "V1", "sublevel", "auto")
    assert 0 < form.level <= max_level(system, "V1", system.domain)
    assert form.rule.startswith("auto:")
    assert form_from_json({"invariant_form": form.to_json()}) == form
    assert form_from_json({}) is DECREASE


# ------------------------------------------------------------------ engine, precision, loop
@pytest.fixture(scope="module")
def sublevel_doc():
    """AgBot 5x5 at c = 0.2, certificate only (no Ipopt): outside, partial and inside cells."""
    system = get_system("agbot")
    train = synthetic_samples("agbot", 2500, A=A_PERTURBED, b=B_PERTURBED,
                              noise=(0.003, 0.003), seed=11)
    form = make_form(system, "V1", "sublevel", 0.2)
    part = uniform_grid(system.domain, "5x5")
    return compute_abstraction("agbot", part, train.ground_truth(), train.percepts(),
                               train.states(), jobs=1, use_ipopt=False, form=form)


def test_engine_marks_cells_outside_the_invariant_and_validates(sublevel_doc):
    assert validation_errors(sublevel_doc) == []
    assert sublevel_doc["invariant_form"]["form"] == "sublevel"
    assert sublevel_doc["invariant_form"]["level"] == 0.2
    statuses = {c["invariant_set"]["status"] for c in sublevel_doc["cells"]}
    assert statuses == {"outside", "partial", "inside"}
    for cell in sublevel_doc["cells"]:
        if cell["invariant_set"]["status"] == "outside":
            assert cell["radius"] is None
            assert cell["certificate"]["status"] == "outside_invariant"
            assert "outside the invariant" in cell["reason"]
    old = {k: v for k, v in sublevel_doc.items() if k != "invariant_form"}
    assert validation_errors(old) == []  # files from before the form stay valid
    assert form_from_json(old) is DECREASE


def test_precision_counts_only_pairs_in_the_invariant_set(sublevel_doc, tmp_path):
    test = synthetic_samples("agbot", 3000, A=A_PERTURBED, b=B_PERTURBED,
                             noise=(0.003, 0.003), seed=12, split="test")
    states = test.states()
    per_cell = cell_precision(sublevel_doc, states, test.ground_truth(), test.percepts())
    form = form_from_json(sublevel_doc)
    inside = form.contains(get_system("agbot"), "V1", states)
    assert sum(e["n"] for e in per_cell) == int(inside.sum())
    assert sum(e["outside_invariant"]["n"] for e in per_cell) == int((~inside).sum())
    for cell, entry in zip(sublevel_doc["cells"], per_cell):
        if cell["invariant_set"]["status"] == "outside":
            assert entry["n"] == 0 and entry["value"] is None
            assert entry["outside_invariant"]["share"] == 1.0
    doc = dict(sublevel_doc, cells=[dict(c, precision={"t": e})
                                    for c, e in zip(sublevel_doc["cells"], per_cell)])
    assert write_heatmap(doc, "t", tmp_path / "h.png").stat().st_size > 1000


def test_closed_loop_runs_covered_end_to_end_stay_in_the_invariant_set(sublevel_doc, tmp_path):
    from explorer.closedloop.abstract import abstract_loop
    from explorer.closedloop.balls import Balls
    from explorer.closedloop.invariant_set import invariant_set_rates, rates_against
    from explorer.closedloop.trajectories import write_trajectories

    system = get_system("agbot")
    balls = Balls.from_abstraction(sublevel_doc)
    rng = np.random.default_rng(3)
    x0 = np.stack([np.zeros(300), rng.uniform(-0.228, 0.228, 300),
                   rng.uniform(-0.5, 0.5, 300)], axis=-1)
    runs = abstract_loop(system, balls, x0, 40, "random", seed=4)
    rates = invariant_set_rates(runs, balls)
    form = form_from_json(sublevel_doc)
    assert rates["start_in_invariant"] == int(form.contains(system, "V1", x0).sum())
    assert rates["covered"]["k"] > 0
    assert rates["covered_stay_safe"]["rate"] == 1.0
    # a loop folder's runs judged again, from its trajectories.npz: the same rates; none for
    # a mode it did not run or for the paper's form, which has no invariant set
    write_trajectories(tmp_path / "trajectories.npz", [runs], system=system, invariant="V1",
                       envs=[], cell_keys=[])
    assert rates_against(tmp_path, sublevel_doc, "random") == {"runs": 300, **rates}
    assert rates_against(tmp_path, sublevel_doc) is None  # no real runs
    paper = {**sublevel_doc, "invariant_form": {"form": "decrease"}}
    assert rates_against(tmp_path, paper, "random") is None
