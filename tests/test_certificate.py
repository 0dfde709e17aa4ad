"""Invariant certificates found by search (explorer.abstraction.synthesis, explorer certificate).

Known answer: x' = rho R(phi) x on D = [-1, 1]^2. The circles |x|**2 <= c are inductive
(V(x') = rho**2 V(x)); a circle's clipped sublevel set keeps x' in D exactly while
rho sqrt(c) <= 1, so the largest inductive one is c = 1 / rho**2, and the margin is chosen
just below 1 - rho**2 so that no ellipse but a near-circle can be inductive with it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from explorer.abstraction.certify import certify_cell
from explorer.abstraction.invariant_form import certificate_form, make_form, max_level
from explorer.abstraction.problem import CellProblem
from explorer.abstraction.synthesis import (
    OBJECTIVES,
    Synthesis,
    Template,
    builtin_template,
    check_certificate,
    choose_certificate,
    read_certificate,
    synthesize,
    write_certificate,
)
from explorer.abstraction.synthesis.record import certificate_document, certificate_entry
from explorer.abstraction.synthesis.templates import Candidate
from explorer.abstraction.synthetic import synthetic_samples
from explorer.errors import ExplorerError
from explorer.systems import (
    STATE_NAMES,
    System,
    TrackingError,
    UnsafeBound,
    definition_hash,
    get_system,
    numpy_backend,
)
from explorer.systems import expr as E
from explorer.systems.python_backend import evaluate_text

RHO, PHI = 0.99, 0.5
MARGIN = 0.015  # 1 - (1 - MARGIN) / rho**2 = 0.5 % slack for the circle
AGBOT_REACH = (1.1782611202618247, 0.07474240984511726, 0.04033445923644652)


def rotation_system(rho: float = RHO, phi: float = PHI) -> System:
    """x' = rho R(phi) x over (y, theta); the controller is the identity inside D."""
    x, y, theta = E.Var("x"), E.Var("y"), E.Var("theta")
    a, b = rho * math.cos(phi), rho * math.sin(phi)
    control = E.saturate(E.Var("psi"), 100.0, inside=lambda raw: raw, above=100.0,
                         below=-100.0)
    return System(
        name="rotation", title="linear rotation-contraction", constants={"rho": rho},
        control_name="u", control=control,
        dynamics={"x": x + 0.1, "y": a * y - b * theta, "theta": b * y - a * E.Var("u")},
        ground_truth_exprs={"d": -y, "psi": -theta},
        tracking_errors={"V1": TrackingError("V1", "|d|", E.fabs(E.Var("d")))},
        unsafe=(UnsafeBound("y", 2.0), UnsafeBound("theta", 2.0)),
        domain={"y": (-1.0, 1.0), "theta": (-1.0, 1.0)}, x_range=(0.0, 1.0),
        initial_set={"x": (0.0, 0.0), "y": (-1.0, 1.0), "theta": (-1.0, 1.0)},
        partitions=("2x2",))


def _leaves_inv(system: System, candidate: Candidate, level: float, state: dict) -> bool:
    """Simulate one step with numpy: does the state's successor leave Inv?"""
    x = np.array([[0.0, state["y"], state["theta"]]])
    nxt = system.step(x, system.ground_truth(x))
    env = {s: nxt[:, i] for i, s in enumerate(STATE_NAMES)}
    return bool(~system.in_domain(nxt)[0] or candidate.values(env)[0] > level)


@pytest.fixture(scope="module")
def rotation_found():
    system = rotation_system()
    return system, synthesize(system, ["quadratic"], margin=MARGIN, rounds=1, generations=25,
                              sample_grid=31)


def test_linear_system_matches_the_largest_inductive_circle(rotation_found):
    _, found = rotation_found
    p = found.candidate.parameter_dict()
    shape = np.array([[1.0, p["p0"]], [p["p0"], p["p1"]]]) / found.level
    known = np.eye(2) * RHO**2  # V = |x|**2 <= 1 / rho**2
    assert found.check.proven
    assert np.linalg.norm(shape - known) / np.linalg.norm(known) < 0.02


def test_v1_whole_domain_is_refuted_by_a_state_that_leaves(tmp_path):
    agbot = get_system("agbot")
    now, _ = agbot.invariant_expressions("V1")
    v1 = Candidate("V1", (), (now,))
    top = max_level(agbot, "V1", agbot.domain)
    result = check_certificate(agbot, v1, top, margin=0.0, max_counterexamples=4)
    assert result.status == "refuted" and result.counterexamples
    for cx in result.counterexamples:
        assert _leaves_inv(agbot, v1, top, cx["state"])


def test_a_proven_certificate_leaks_when_its_level_is_raised():
    agbot = get_system("agbot")
    reach = builtin_template("reach", agbot).instantiate(AGBOT_REACH)
    proven = check_certificate(agbot, reach, 0.999)
    assert proven.proven and proven.boxes > 0
    # soundness on a dense grid: every state of Inv steps into Inv with the margin
    ys, ts = np.meshgrid(np.linspace(-0.228, 0.228, 241), np.linspace(-math.pi / 6,
                                                                       math.pi / 6, 241))
    states = np.stack([np.zeros(ys.size), ys.ravel(), ts.ravel()], axis=-1)
    env = {"y": states[:, 1], "theta": states[:, 2]}
    inside = reach.values(env) <= 0.999
    # the one expression the back ends without a max get (max written with |.|)
    assert np.allclose(numpy_backend.evaluate(reach.expression(), env), reach.values(env),
                       rtol=1e-12, atol=1e-12)
    nxt = agbot.step(states[inside], agbot.ground_truth(states[inside]))
    assert agbot.in_domain(nxt).all()
    assert (reach.values({"y": nxt[:, 1], "theta": nxt[:, 2]}) <= 0.999 * (1 - 0.001)).all()
    raised = check_certificate(agbot, reach, 1.03, margin=0.0)
    assert raised.status == "refuted"
    assert all(_leaves_inv(agbot, reach, 1.03, cx["state"]) for cx in raised.counterexamples)


def test_a_too_small_turning_radius_leaks_inside_the_domain():
    agbot = get_system("agbot")
    short = builtin_template("reach", agbot).instantiate((1.0, AGBOT_REACH[1], AGBOT_REACH[2]))
    result = check_certificate(agbot, short, 0.5, margin=0.0)
    assert result.status == "refuted"
    for cx in result.counterexamples:
        assert cx["reason"] == "x' leaves Inv"  # V grows; D is not what fails here
        assert _leaves_inv(agbot, short, 0.5, cx["state"])


def test_agbot_synthesis_coarse_budget_proves_most_of_the_domain():
    agbot = get_system("agbot")
    found = synthesize(agbot, ["reach"], rounds=1, generations=12, sample_grid=25)
    assert found.check.proven
    assert found.share > 0.7


def test_certificate_file_round_trip_and_hash(tmp_path, rotation_found):
    system, found = rotation_found
    path = write_certificate(tmp_path / "cert.json", certificate_document(system, found, 0))
    document = json.loads(path.read_text())
    entry = document["certificate"]
    mesh = dict(zip(("y", "theta"), np.meshgrid(np.linspace(-1, 1, 7), np.linspace(-1, 1, 7))))
    assert np.allclose(evaluate_text(entry["expression"], mesh), found.candidate.values(mesh))
    read = read_certificate(path, system)
    assert read.level == found.level and read.margin == MARGIN
    assert check_certificate(system, read.candidate, read.level, read.margin).proven
    for other in (rotation_system(0.98), get_system("agbot")):
        with pytest.raises(ExplorerError, match=entry["system_hash"][:16]) as error:
            read_certificate(path, other)
        assert "\n" not in str(error.value)


def test_bad_input_is_a_one_line_error():
    agbot = get_system("agbot")
    with pytest.raises(ExplorerError, match="no free parameters"):
        Template("fixed", (), (), (E.fabs(E.Var("y")),))
    reach = builtin_template("reach", agbot).instantiate(AGBOT_REACH)
    with pytest.raises(ExplorerError, match="not inside the safe set"):
        check_certificate(agbot, reach, 0.9, domain={"y": (-0.3, 0.3),
                                                     "theta": (-0.5, 0.5)})
    with pytest.raises(ExplorerError, match="unknown template"):
        synthesize(agbot, ["cubic"])
    with pytest.raises(ExplorerError, match="margin must be in"):
        synthesize(agbot, ["reach"], margin=1.5)


def test_synthesis_is_deterministic(tmp_path, rotation_found):
    system, found = rotation_found
    again = synthesize(system, ["quadratic"], margin=MARGIN, rounds=1, generations=25,
                       sample_grid=31)
    texts = []
    for name, result in (("a.json", found), ("b.json", again)):
        result.check.seconds = result.seconds = 0.0  # the only fields that may differ
        texts.append(write_certificate(tmp_path / name,
                                       certificate_document(system, result, 0)).read_bytes())
    assert texts[0] == texts[1]


def test_cli_writes_a_certificate_and_rejects_a_bad_template(tmp_path, capsys):
    from explorer.cli import main

    spec = f"{Path(__file__).resolve()}:rotation_system"
    command = ["certificate", spec, "--out", str(tmp_path / "cert.json"), "--rounds", "1",
               "--generations", "25", "--margin", "0.01"]
    assert main([*command, "--template", "quadratic"]) == 0, capsys.readouterr().err
    document = json.loads((tmp_path / "cert.json").read_text())
    entry = document["certificate"]
    assert entry["system_hash"] == document["system_record"]["hash"]
    assert entry["proof"]["status"] == "proven" and entry["template"] == "quadratic"
    out = capsys.readouterr().out
    assert "proven with" in out
    # the formula for people: the quadratic's leading u^2, the scaled states named once
    assert "explorer certificate: V = u^2 " in out and "where u = y / " in out
    assert main([*command, "--template", "cubic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "unknown template 'cubic'" in err[-1] and err[-1].startswith("explorer certificate:")


@pytest.mark.cbmc
def test_cli_records_the_cbmc_verdict_on_inductiveness(tmp_path, capsys):
    from explorer.cli import main
    from explorer.errors import MissingToolError
    from explorer.verify import cbmc_version

    try:
        cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))
    spec = f"{Path(__file__).resolve()}:rotation_system"
    # one box of D, a time limit too short for CBMC to decide it (it takes about a minute)
    assert main(["certificate", spec, "--out", str(tmp_path / "cert.json"), "--rounds", "1",
                 "--generations", "25", "--margin", "0.01", "--template", "quadratic",
                 "--cbmc-boxes", "1", "--cbmc-timeout", "1"]) == 0, capsys.readouterr().err
    cbmc = json.loads((tmp_path / "cert.json").read_text())["cbmc"]
    assert cbmc["result"] == "TIMEOUT" and len(cbmc["boxes"]) == 1
    assert "the certificate's V" in cbmc["claim"] and "the percept m*(x)" in cbmc["claim"]
    assert "Inv inductive under perfect perception: TIMEOUT" in capsys.readouterr().out


def test_failed_synthesis_names_its_best_candidate_and_counterexample():
    # a margin above 1 - rho**2: V shrinks by at most rho**2 per step, so nothing qualifies
    with pytest.raises(ExplorerError, match=r"quadratic\(p0=.*fails at state \{'y'") as error:
        synthesize(rotation_system(), ["quadratic"], margin=0.03, rounds=1, generations=10,
                   sample_grid=21)
    assert "\n" not in str(error.value)


# ------------------------------------------------------------------ the abstraction takes it
@pytest.fixture(scope="module")
def agbot_cert(tmp_path_factory):
    """cert.json of the AgBot's reach certificate at c = 0.999, and its checked entry."""
    agbot = get_system("agbot")
    reach = builtin_template("reach", agbot).instantiate(AGBOT_REACH)
    proof = check_certificate(agbot, reach, 0.999)
    found = Synthesis(reach, 0.999, 0.001, 0.77, proof, proof.seconds)
    path = write_certificate(tmp_path_factory.mktemp("cert") / "cert.json",
                             certificate_document(agbot, found, 0))
    return path, certificate_entry(json.loads(path.read_text()), agbot, "cert.json")


def test_certified_radius_inside_the_certificate_holds_on_a_dense_grid(agbot_cert):
    agbot = get_system("agbot")
    form = certificate_form(agbot, agbot_cert[1])
    a, b = np.array([[0.95, 0.03], [-0.02, 0.9]]), np.array([0.01, -0.008])
    bounds = {"y": (0.1824, 0.228), "theta": (-math.pi / 30, 0.0)}  # at the row's edge
    problem = CellProblem(agbot, "V1", "l2", bounds, a, b, form=form)
    result = certify_cell(problem, max_boxes=50_000)
    assert result.status == "proven" and 0 < result.radius < result.upper_bound
    ys, ts = np.meshgrid(np.linspace(*bounds["y"], 31), np.linspace(*bounds["theta"], 31))
    states = np.stack([np.zeros(ys.size), ys.ravel(), ts.ravel()], axis=-1)
    states = states[form.contains(agbot, "V1", states)]
    angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    for scale in (1.0, 0.5):
        w = scale * result.radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        pairs = np.repeat(states, w.shape[0], axis=0)
        percepts = problem.centre(pairs[:, 1], pairs[:, 2]) + np.tile(w, (states.shape[0], 1))
        nxt = agbot.step(pairs, percepts)
        assert form.contains(agbot, "V1", nxt).all()
    cx = result.counterexample  # at the upper bound: a percept that does leave Inv
    state = np.array([0.0, cx["y"], cx["theta"]])
    nxt = agbot.step(state, np.array([cx["d"], cx["psi"]]))
    assert not form.contains(agbot, "V1", nxt[None, :])[0]


def test_abstract_refuses_a_certificate_of_another_system(agbot_cert, tmp_path, capsys):
    from explorer.cli import main
    from explorer.samples import write_samples

    write_samples(tmp_path / "s", synthetic_samples("gem", 200, seed=1), {"system": "gem"})
    code = main(["abstract", "--samples", str(tmp_path / "s"), "--certificate",
                 str(agbot_cert[0]), "--out", str(tmp_path / "a.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and not (tmp_path / "a.json").exists()
    assert "hash" in err[-1] and agbot_cert[1]["system_hash"][:16] in err[-1]
    assert definition_hash(get_system("gem"))[:16] in err[-1]


# ------------------------------------------------------------------ CBMC
def test_certificate_c_shares_its_subexpressions_and_keeps_their_values(agbot_cert):
    from explorer.verify._harness import share_nodes

    form = certificate_form(get_system("agbot"), agbot_cert[1])
    shared = share_nodes(form.terms)
    sines = {id(n) for t in shared for n in E.walk(t) if isinstance(n, E.Sin)}
    assert len(sines) == 3  # sin(theta / 2), sin(-theta / 2), sin(theta): once each
    ys, ts = np.meshgrid(np.linspace(-0.228, 0.228, 9), np.linspace(-0.5, 0.5, 9))
    env = {"y": ys, "theta": ts}
    for before, after in zip(form.terms, shared):
        assert np.array_equal(numpy_backend.evaluate(before, env),
                              numpy_backend.evaluate(after, env))


def test_certificate_harness_states_inv_and_refuses_big_literals(agbot_cert):
    from explorer.verify._harness import inductive_harness

    agbot = get_system("agbot")
    form = certificate_form(agbot, agbot_cert[1])
    harness = inductive_harness(agbot, form)
    assert "agbot_certificate(state) <= " in harness.source
    assert set(harness.properties.values()) == {"invariant", "domain", "unsafe"}
    assert "the certificate's V" in harness.encoding_summary()["claim"]
    big = certificate_form(agbot, {**agbot_cert[1], "expression": "200.0 * abs(y)"})
    with pytest.raises(ExplorerError, match="literal 200.0"):
        inductive_harness(agbot, big)


@pytest.mark.cbmc
def test_cbmc_refutes_v1_whole_domain_at_the_row_edge_with_a_real_counterexample():
    from explorer.errors import MissingToolError
    from explorer.verify._inductive import verify_invariant_set

    agbot = get_system("agbot")
    form = make_form(agbot, "V1", "sublevel", max_level(agbot, "V1", agbot.domain))
    try:
        # at the row's edge heading out: every state there leaves D, by far more than
        # the fixed-point program's rounding (at theta = 0 an edge state stays on the edge)
        out = verify_invariant_set(agbot, form, timeout=120,
                                   region={"y": (-0.228, -0.2), "theta": (-0.5, -0.25)})
    except MissingToolError as error:
        pytest.skip(str(error))
    assert out["result"] == "FAILED"
    (record,) = out["boxes"]
    assert record["property"] == "domain"
    cx = record["counterexample"]
    assert cx["replay"] == "real" and cx["properties"]["in_invariant_set"]["exact"]
    state = np.array(cx["state"])  # with its exact percept m*(x), the state leaves D
    assert not agbot.in_domain(agbot.step(state, agbot.ground_truth(state))[None, :])[0]


# ------------------------------------------------------------------ explorer run --certificate
def test_run_certificate_file_and_auto_reach_the_abstract_steps(agbot_cert, tmp_path,
                                                                monkeypatch):
    from explorer.pipeline import run
    from explorer.pipeline.run import CachedSteps
    from explorer.pipeline.scales import get_scale

    tiny = get_scale("agbot", "tiny")
    given = CachedSteps("agbot", tiny, tmp_path / "steps", certificate=agbot_cert[0])
    settings = given.abstract_settings("5x5", "V1")
    assert json.loads(settings.cache_config()["certificate"]) == json.loads(
        agbot_cert[0].read_text())
    paper = CachedSteps("agbot", tiny, tmp_path / "steps").abstract_settings("5x5", "V1")
    assert "certificate" not in paper.cache_config()
    for kwargs, message in (({"certificate": agbot_cert[0], "form": "sublevel"}, "own form"),
                            ({"certificate": agbot_cert[0], "system": "gem"}, "hash")):
        with pytest.raises(ExplorerError, match=message):
            CachedSteps(kwargs.pop("system", "agbot"), tiny, tmp_path / "steps", **kwargs)

    # auto: a cached certificate step keyed by the definition hash and the options
    monkeypatch.setattr(run, "CERTIFICATE_SYNTHESIS", {
        "templates": ["quadratic"], "margin": MARGIN, "seed": 0, "rounds": 1,
        "generations": 25})
    spec = f"{Path(__file__).resolve()}:rotation_system"
    auto = CachedSteps(spec, tiny, tmp_path / "steps", certificate="auto")
    assert auto.log.steps == []  # nothing synthesized before an abstraction asks for it
    text = auto.abstract_settings("2x2", "V1").certificate
    assert auto.abstract_settings("2x2", "V1").certificate == text  # synthesized once
    assert [s["cached"] for s in auto.log.steps] == [False]
    entry = json.loads(text)["certificate"]
    assert entry["system_hash"] == definition_hash(rotation_system())
    assert entry["proof"]["status"] == "proven" and entry["template"] == "quadratic"
    again = CachedSteps(spec, tiny, tmp_path / "steps", certificate="auto")
    assert again.abstract_settings("2x2", "V1").certificate == text
    assert [s["cached"] for s in again.log.steps] == [True]
    config = again.certificate_config()
    assert config["definition"] == entry["system_hash"] and config["generations"] == 25
    # the notebooks' Study hands both to the same steps as explorer run
    from explorer.ui.study import Study

    study = Study("agbot", "tiny", root=tmp_path, certificate=agbot_cert[0], progress=False)
    assert study.steps.abstract_settings("5x5", "V1") == settings
    assert study.certificate_document() == json.loads(agbot_cert[0].read_text())
    assert "certificate" in study.describe()
    auto_study = Study(spec, "tiny", root=tmp_path, certificate="auto", progress=False)
    assert auto_study.steps.certificate_config() == config
    assert "certificate synthesized from quadratic" in auto_study.describe()
    with pytest.raises(ExplorerError, match="no certificate"):
        Study("agbot", "tiny", root=tmp_path, progress=False).certificate_document()
    monkeypatch.setattr(run, "CERTIFICATE_SYNTHESIS", {**run.CERTIFICATE_SYNTHESIS,
                                                       "margin": 0.01})
    assert CachedSteps(spec, tiny, tmp_path / "steps",
                       certificate="auto").certificate_config() != config


# ------------------------------------------------------------------ more templates
def _circle_share(level: float) -> float:
    """Share of a 201 x 201 grid of D = [-1, 1]^2 with y**2 + theta**2 <= level."""
    ys, ts = np.meshgrid(np.linspace(-1, 1, 201), np.linspace(-1, 1, 201))
    return float(np.mean(ys**2 + ts**2 <= level))


def test_polynomial_learned_by_the_linear_program_matches_the_largest_circle():
    system = rotation_system()
    found = synthesize(system, ["poly2"], margin=MARGIN, rounds=1, sample_grid=31)
    assert found.check.proven and found.candidate.template == "poly2"
    assert len(found.candidate.parameters) == 5  # y, theta, y**2, y theta, theta**2
    assert abs(found.share - _circle_share(1 / RHO**2)) < 0.02
    # a proven level raised past the circle that leaves D leaks, with a real counterexample
    raised = check_certificate(system, found.candidate, found.level * 1.2, margin=0.0)
    assert raised.status == "refuted"
    assert all(_leaves_inv(system, found.candidate, found.level * 1.2, cx["state"])
               for cx in raised.counterexamples)


def test_poly4_on_the_agbot_coarse_budget():
    agbot = get_system("agbot")
    found = synthesize(agbot, ["poly4"], rounds=1, sample_grid=31)
    assert found.check.proven and found.share > 0.7
    mesh = {"y": np.linspace(-0.228, 0.228, 5), "theta": np.linspace(-0.5, 0.5, 5)}
    assert np.allclose(evaluate_text(found.candidate.text(), mesh),
                       found.candidate.values(mesh), rtol=1e-12, atol=1e-12)


def test_a_zero_coefficient_leaves_its_monomial_out_of_v():
    agbot = get_system("agbot")
    template = builtin_template("poly4", agbot)
    values = [0.0] * len(template.parameters)
    values[2], values[13] = 0.9, -0.0  # u**2 kept; t**4 and the rest have coefficient 0
    candidate = template.instantiate(values)
    consts = [n.value for n in E.walk(candidate.terms[0]) if isinstance(n, E.Const)]
    assert 0.0 not in consts and candidate.text().count("**") == 1
    mesh = {"y": np.linspace(-0.228, 0.228, 7), "theta": np.linspace(-0.5, 0.5, 7)}
    assert np.allclose(candidate.values(mesh), 0.9 * (mesh["y"] / 0.228) ** 2, rtol=1e-12)


def test_linear_templates_are_told_apart_from_the_others():
    from explorer.abstraction.synthesis.lp_learner import features

    agbot = get_system("agbot")
    states = np.array([[0.1, 0.2], [-0.05, 0.3], [0.2, -0.4]])
    poly = features(builtin_template("poly3", agbot), states, ("y", "theta"))
    assert poly is not None and poly.shape == (1, 3, 9)
    assert np.allclose(poly[0, :, 0], states[:, 0] / 0.228)  # the first monomial is u
    for name in ("reach", "quadratic"):  # a fixed part, or parameters times parameters
        assert features(builtin_template(name, agbot), states, ("y", "theta")) is None


def test_polytope_is_a_max_of_linear_pieces_and_is_proven_on_a_contraction():
    system = rotation_system(0.9, 0.0)  # x' = 0.9 x: every polytope about 0 is inductive
    template = builtin_template("polytope", system, pieces=4)
    assert len(template.terms) == 4 and len(template.parameters) == 8
    found = synthesize(system, [template], margin=0.005, rounds=1, generations=10,
                       sample_grid=21)
    assert found.check.proven and found.share > 0.5
    text = found.candidate.text()
    assert text.startswith("max(") and "sin" not in text and "**" not in text
    for pieces in (1, 13):
        with pytest.raises(ExplorerError, match="--pieces must be in"):
            builtin_template("polytope", system, pieces=pieces)


def test_expression_template_is_read_safely():
    from explorer.abstraction.synthesis.expression_template import expression_template

    agbot = get_system("agbot")
    assert len(expression_template("max(y + p0, theta, -y)", agbot).terms) == 3  # pieces
    template = expression_template("max(y + p1 * tan(theta), -y - p1 * tan(theta)) + "
                                   "p0 * theta ** 4", agbot)
    assert template.parameters == ("p0", "p1") and len(template.terms) == 1
    candidate = template.instantiate((2.0, 0.5))
    mesh = {"y": np.linspace(-0.2, 0.2, 7), "theta": np.linspace(-0.5, 0.5, 7)}
    want = np.abs(mesh["y"] + 0.5 * np.tan(mesh["theta"])) + 2.0 * mesh["theta"] ** 4
    assert np.allclose(candidate.values(mesh), want, rtol=1e-12, atol=1e-12)
    for text, message in (("y**2 + theta**2", "no free parameters"),
                          ("p0 * z", "unknown name 'z'"),
                          ("p0 * foo(y)", "unknown function 'foo'"),
                          ("p0 * exp(y)", "exp has no interval enclosure"),
                          ("p0 * y ** p1", "integer exponent"),
                          ("p0 * y.real", "Attribute is not allowed"),
                          ("__import__('os') + p0", "unknown function '__import__'"),
                          ("p0 * (y", "not a formula")):
        with pytest.raises(ExplorerError, match=message) as error:
            expression_template(text, agbot)
        assert "\n" not in str(error.value)


def test_cli_synthesizes_a_formula_template_of_the_users_own(tmp_path, capsys):
    from explorer.cli import main

    spec = f"{Path(__file__).resolve()}:rotation_system"
    text = "y**2 + p0*y*theta + p1*theta**2"
    assert main(["certificate", spec, "--out", str(tmp_path / "cert.json"), "--rounds", "1",
                 "--generations", "15", "--margin", "0.01", "--template", text,
                 "--parameter-bounds=-1,5"]) == 0, capsys.readouterr().err
    entry = json.loads((tmp_path / "cert.json").read_text())["certificate"]
    assert entry["template"] == text and set(entry["parameters"]) == {"p0", "p1"}
    assert entry["proof"]["status"] == "proven"
    p = entry["parameters"]
    mesh = {"y": np.linspace(-1, 1, 5), "theta": np.linspace(-1, 1, 5)}
    assert np.allclose(evaluate_text(entry["expression"], mesh),
                       mesh["y"]**2 + p["p0"] * mesh["y"] * mesh["theta"]
                       + p["p1"] * mesh["theta"]**2)
    assert main(["certificate", spec, "--out", str(tmp_path / "c.json"), "--template",
                 "y + theta"]) == 2
    assert "no free parameters" in capsys.readouterr().err.strip().splitlines()[-1]


# ------------------------------------------------------------------ objectives
def fast_rotation_system() -> System:
    """The rotation with rho = 0.8: wide certified balls, so its abstractions take a second."""
    return rotation_system(0.8)


@pytest.fixture(scope="module")
def fast_rotation(tmp_path_factory):
    """The system (loaded from this file, so the engine's workers find it too), a folder of
    its synthetic training samples, and the unit circle's V."""
    from explorer.samples import write_samples
    from explorer.systems import system_record

    system = get_system(f"{Path(__file__).resolve()}:fast_rotation_system")
    folder = tmp_path_factory.mktemp("samples") / "train"
    write_samples(folder, synthetic_samples(system, 400, noise=(0.05, 0.05), seed=0),
                  {"system_record": system_record(system)})
    return system, folder, builtin_template("quadratic", system).instantiate([0.0, 1.0])


def _proven(system: System, candidate: Candidate, level: float) -> Synthesis:
    from explorer.abstraction.synthesis.learner import share_of_domain

    check = check_certificate(system, candidate, level, MARGIN)
    assert check.proven
    return Synthesis(candidate, level, MARGIN, share_of_domain(system, candidate, level),
                     check, 0.0)


def test_radii_objective_chooses_the_certificate_of_wider_balls(fast_rotation, tmp_path):
    from dataclasses import replace

    from explorer.abstraction.engine import compute_abstraction
    from explorer.abstraction.synthesis.objective import read_training_set
    from explorer.partition import uniform_grid

    system, folder, circle = fast_rotation
    # the largest circle: x' = 0.8 R x of its level set touches D's edge, so its balls
    # are thin; a smaller circle keeps a margin to D everywhere
    largest, inner = _proven(system, circle, 1 / 0.8**2 - 1e-4), _proven(system, circle, 0.8)
    found = replace(largest, proven=[largest, inner])
    by_share = choose_certificate(system, found)
    assert by_share.level == largest.level > inner.level and largest.share > inner.share
    assert by_share.objective == {"name": "share", "value": largest.share}
    by_radii = choose_certificate(system, found, "radii", samples=folder, partition="2x2")
    values = [c["value"] for c in by_radii.objective["candidates"]]
    assert by_radii.level == inner.level and values[1] > values[0] > 0
    assert by_radii.objective["value"] == values[1]
    # the value is the sum of the engine's certified radii, with the certificate's form
    path = write_certificate(tmp_path / "cert.json", certificate_document(system, by_radii, 0))
    entry = read_certificate(path, system).entry
    assert entry["objective"]["name"] == "radii" and entry["objective"]["partition"] == "2x2"
    pairs = read_training_set(system, folder)
    document = compute_abstraction(system, uniform_grid(system.domain, "2x2"), pairs.zstar,
                                   pairs.z, pairs.states, form=certificate_form(system, entry),
                                   use_ipopt=False)
    radii = [c["radius"] for c in document["cells"]]
    assert all(isinstance(r, float) for r in radii)
    assert math.isclose(sum(radii), entry["objective"]["value"], rel_tol=1e-12)
    synthesis = json.loads(path.read_text())["synthesis"]
    assert [c["level"] for c in synthesis["candidates"]] == [largest.level, inner.level]
    assert synthesis["candidates"][1]["cells_with_ball"] == 4
    schema = json.loads((Path(__file__).parents[1] / "explorer" / "schemas" /
                         "abstraction.schema.json").read_text())
    recorded = schema["properties"]["invariant_form"]["properties"]["certificate"]
    assert recorded["properties"]["objective"]["properties"]["name"]["enum"] == list(OBJECTIVES)


def test_precision_objective_with_lower_levels_of_one_certificate(fast_rotation):


    system, folder, circle = fast_rotation
    largest = _proven(system, circle, 1 / 0.8**2 - 1e-4)
    chosen = choose_certificate(system, largest, "precision", samples=folder,
                                partition="2x2", levels=2)
    candidates = chosen.objective["candidates"]
    assert [c["level"] for c in candidates] == [largest.level, largest.level / 2]
    assert chosen.level == largest.level / 2  # more training pairs inside the wider balls
    assert 0 < candidates[0]["value"] < candidates[1]["value"] <= 1


def test_cli_objective_radii_and_its_bad_input(fast_rotation, tmp_path, capsys):
    from explorer.cli import main
    from explorer.samples import write_samples

    _, folder, _ = fast_rotation
    spec = f"{Path(__file__).resolve()}:fast_rotation_system"
    out = tmp_path / "cert.json"
    command = ["certificate", spec, "--out", str(out), "--template", "quadratic",
               "--rounds", "1", "--generations", "15", "--margin", str(MARGIN)]
    assert main([*command, "--objective", "radii", "--samples", str(folder),
                 "--partition", "2x2", "--jobs", "1"]) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "objective radii (total certified radius, 2x2 cells, candidates proven: 1)" in text
    assert "it is also the one of the largest share of D" in text
    objective = json.loads(out.read_text())["certificate"]["objective"]
    assert objective["name"] == "radii" and objective["value"] > 0
    out.unlink()
    write_samples(tmp_path / "gem", synthetic_samples("gem", 50, seed=1), {"system": "gem"})
    other = tmp_path / "other"  # the same name, another definition (rho = 0.99)
    write_samples(other, synthetic_samples(rotation_system(), 50, seed=1),
                  {"system_record": {"name": "rotation", "source": spec,
                                     "hash": definition_hash(rotation_system())}})
    for extra, message in ((["--objective", "radii"], "--objective radii needs --samples"),
                           (["--objective", "coverage"], "unknown objective 'coverage'"),
                           (["--samples", str(folder)], "apply to --objective radii or"),
                           (["--objective", "radii", "--samples", str(tmp_path / "gem")],
                            "not 'gem', the system of the samples"),
                           (["--objective", "radii", "--samples", str(other)], "changed"),
                           (["--objective", "precision", "--samples", str(folder),
                             "--levels", "0"], "--levels must be at least 1")):
        assert main([*command, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert message in err[-1] and err[-1].startswith("explorer certificate:"), err
        assert not out.exists()
