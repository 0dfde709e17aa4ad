"""Regression, the whole-partition engine, abstraction.json and adaptive refinement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_radius import domain_cap, reference_radius

from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.model import (
    CellRecord,
    parse_radius,
    read_abstraction,
    validation_errors,
    write_abstraction,
)
from explorer.abstraction.problem import CellProblem
from explorer.abstraction.refine import refine
from explorer.abstraction.regression import MIN_SAMPLES, fit_affine
from explorer.abstraction.synthetic import synthetic_samples
from explorer.errors import ExplorerError
from explorer.partition import uniform_grid
from explorer.systems import get_system

A_TRUE = np.array([[0.93, 0.04], [-0.03, 0.88]])
B_TRUE = np.array([0.012, -0.006])


@pytest.fixture(scope="module")
def ipopt():
    """Skip when Ipopt is genuinely unavailable (CI has it via scripts/setup.sh)."""
    from explorer.abstraction.radius import require_ipopt
    from explorer.errors import MissingToolError

    try:
        require_ipopt()
    except MissingToolError as error:
        pytest.skip(str(error))


@pytest.fixture(scope="module")
def agbot_train():
    return synthetic_samples("agbot", 2500, A=A_TRUE, b=B_TRUE, noise=(0.003, 0.003), seed=11)


@pytest.fixture(scope="module")
def agbot_doc(agbot_train, ipopt):
    """A real abstraction: agbot 5x5, V1, l2, Ipopt + certificate, serial."""
    part = uniform_grid(get_system("agbot").domain, "5x5")
    return compute_abstraction("agbot", part, agbot_train.ground_truth(),
                               agbot_train.percepts(), agbot_train.states(), starts=2, jobs=1)


# --------------------------------------------------------------------------- regression
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_regression_recovers_known_affine_map(seed):
    rng = np.random.default_rng(seed)
    A = np.eye(2) + 0.2 * rng.standard_normal((2, 2))
    b = 0.05 * rng.standard_normal(2)
    zstar = rng.uniform(-1, 1, (4000, 2))
    z = zstar @ A.T + b + 0.01 * rng.standard_normal((4000, 2))
    fit = fit_affine(zstar, z)
    assert fit.ok and fit.n == 4000
    np.testing.assert_allclose(fit.A, A, atol=3e-3)
    np.testing.assert_allclose(fit.b, b, atol=2e-3)
    assert all(r2 > 0.99 for r2 in fit.r2)
    np.testing.assert_allclose(fit.residual_std, [0.01, 0.01], rtol=0.1)


def test_regression_without_noise_is_exact():
    rng = np.random.default_rng(5)
    zstar = rng.uniform(-1, 1, (50, 2))
    fit = fit_affine(zstar, zstar @ A_TRUE.T + B_TRUE)
    np.testing.assert_allclose(fit.A, A_TRUE, atol=1e-12)
    np.testing.assert_allclose(fit.b, B_TRUE, atol=1e-12)
    assert fit.residual_std[0] < 1e-12


def test_regression_is_least_squares_and_the_same_bits_in_any_memory_layout():
    """A small cell's fit equals LAPACK's lstsq to rounding, and does not change by a bit when
    the same numbers sit elsewhere in memory (other alignment, other order of the rows)."""
    rng = np.random.default_rng(3)
    # a narrow GEM-like cell: d* over 0.3 m, psi* over 1.5 degrees, far from 0
    zstar = np.column_stack([rng.uniform(0.6, 0.9, 37), rng.uniform(0.20, 0.226, 37)])
    z = zstar @ A_TRUE.T + B_TRUE + 0.02 * rng.standard_normal((37, 2))
    fit = fit_affine(zstar, z)
    coef, *_ = np.linalg.lstsq(np.column_stack([zstar, np.ones(37)]), z, rcond=None)
    np.testing.assert_allclose(fit.A, coef[:2].T, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(fit.b, coef[2], rtol=1e-9, atol=1e-11)
    for offset in (1, 3):  # the same values at another 8-byte offset of a buffer
        buffer = np.empty(2 * 37 * 2 + offset)
        zs = buffer[offset:offset + 74].reshape(37, 2)
        zz = buffer[offset + 74:offset + 148].reshape(37, 2)
        zs[:], zz[:] = zstar, z
        again = fit_affine(zs, zz)
        assert again.A.tobytes() == fit.A.tobytes() and again.b.tobytes() == fit.b.tobytes()
    order = rng.permutation(37)
    shuffled = fit_affine(zstar[order], z[order])
    assert shuffled.A.tobytes() == fit.A.tobytes() and shuffled.r2 == fit.r2


def test_regression_refuses_too_few_or_degenerate_samples():
    rng = np.random.default_rng(0)
    few = fit_affine(rng.uniform(size=(MIN_SAMPLES - 1, 2)), rng.uniform(size=(MIN_SAMPLES - 1, 2)))
    assert not few.ok and "too few samples" in few.reason and few.A is None
    line = np.column_stack([np.linspace(0, 1, 40), 2 * np.linspace(0, 1, 40)])
    flat = fit_affine(line, line)
    assert not flat.ok and "span" in flat.reason
    zstar = rng.uniform(size=(30, 2))
    z = zstar.copy()
    z[:25] = np.nan
    nan_rows = fit_affine(zstar, z)
    assert nan_rows.n == 5 and not nan_rows.ok


# --------------------------------------------------------------------------- engine
def test_abstraction_document_is_valid_and_sound(agbot_doc, tmp_path):
    assert validation_errors(agbot_doc) == []
    path = write_abstraction(tmp_path / "abstraction.json", agbot_doc)
    again = read_abstraction(path)
    assert again["schema"] == "explorer.abstraction/1"
    assert again["system"] == "agbot" and again["invariant"] == "V1" and again["norm"] == "l2"
    assert len(again["cells"]) == 25
    for cell in again["cells"]:
        assert set(cell["bounds"]) == {"y", "theta"}
        np.testing.assert_allclose(cell["A"], A_TRUE, atol=0.05)
        np.testing.assert_allclose(cell["b"], B_TRUE, atol=0.01)
        r, est = parse_radius(cell["radius"]), parse_radius(cell["radius_estimate"])
        assert set(cell["branches"]) == set(get_system("agbot").branches)
        if r is None:
            assert cell["reason"]
            continue
        assert est is not None
        # certified <= r* <= the independent reference (hand-written equations, dense grid)
        reference = reference_radius("agbot", again["invariant"], again["norm"], cell["bounds"],
                                     cell["A"], cell["b"], states=9, directions=48, steps=40)
        if math.isinf(r):
            assert reference >= domain_cap(cell["bounds"], cell["A"], cell["b"]) * (1 - 1e-9)
        else:
            assert r <= reference * (1 + 1e-6) + 1e-9, (cell["key"], r, reference)
    certified = [c for c in again["cells"] if isinstance(c["radius"], float) and c["radius"] > 0]
    assert len(certified) >= 15
    assert any(c["radius"] is None for c in again["cells"])  # the white band at theta = 0


def _random_search(doc, seed: int) -> int:
    """Random states of each cell x random percepts in (and on the sphere of) its certified
    ball; asserts the invariant holds at every one; returns how many were checked."""
    from explorer.abstraction.problem import norm_of

    system = get_system(doc["system"])
    rng = np.random.default_rng(seed)
    checked = 0
    for cell in doc["cells"]:
        r = parse_radius(cell["radius"])
        if r is None or r <= 0 or math.isinf(r):
            continue
        problem = CellProblem(system, doc["invariant"], doc["norm"], cell["bounds"],
                              cell["A"], cell["b"])
        n = 20000
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        y, t = rng.uniform(ylo, yhi, n), rng.uniform(tlo, thi, n)
        y[:4], t[:4] = [ylo, ylo, yhi, yhi], [tlo, thi, tlo, thi]
        angle = rng.uniform(0, 2 * np.pi, n)
        u = np.column_stack([np.cos(angle), np.sin(angle)])
        u /= norm_of(u, doc["norm"])[:, None]
        rho = r * np.sqrt(rng.uniform(0, 1, n))
        rho[: n // 4] = r  # a quarter on the sphere itself, where violations would start
        margin = problem.margin_w(y, t, u * rho[:, None])
        assert margin.min() >= -1e-12, (cell["index"], margin.min())
        checked += n
    return checked


def test_dense_random_search_inside_certified_balls_finds_no_violation(agbot_doc):
    assert _random_search(agbot_doc, 2024) > 0


@pytest.mark.parametrize("invariant,norm", [("V1", "linf"), ("V2", "l1"), ("V3", "l2")])
def test_random_search_gem_every_invariant(invariant, norm):
    samples = synthetic_samples("gem", 1500, A=A_TRUE, b=B_TRUE, noise=(0.01, 0.01), seed=4)
    part = uniform_grid(get_system("gem").domain, "4x5")
    doc = compute_abstraction("gem", part, samples.ground_truth(), samples.percepts(),
                              samples.states(), invariant=invariant, norm=norm,
                              use_ipopt=False)
    assert validation_errors(doc) == []
    assert _random_search(doc, 7) > 0


def test_engine_without_ipopt_and_empty_cells():
    """Samples only in part of the domain: the empty cells say why they have no abstraction."""
    system = get_system("gem")
    part = uniform_grid(system.domain, "4x2")
    samples = synthetic_samples("gem", 600, A=A_TRUE, b=B_TRUE, seed=3)
    keep = samples.y < 0  # the cells with y > 0 get no samples
    doc = compute_abstraction("gem", part, samples.ground_truth()[keep],
                              samples.percepts()[keep], samples.states()[keep],
                              invariant="V3", norm="linf", use_ipopt=False)
    assert validation_errors(doc) == []
    for cell in doc["cells"]:
        if cell["bounds"]["y"][0] >= 0:
            assert cell["n_train"] == 0 and cell["A"] is None and cell["radius"] is None
            assert "too few samples" in cell["reason"]
        else:
            assert cell["A"] is not None
            # no Ipopt: no estimate, except 0 where the centre itself is unsafe
            assert cell["radius_estimate"] is None or cell["radius"] is None
    assert doc["norm"] == "linf" and doc["invariant"] == "V3"


@pytest.mark.parametrize("bad", [{"invariant": "V9"}, {"norm": "l3"}, {"starts": 0}])
def test_bad_settings_are_user_errors(bad, agbot_train):
    part = uniform_grid(get_system("agbot").domain, "2x2")
    with pytest.raises(ExplorerError):
        compute_abstraction("agbot", part, agbot_train.ground_truth(), agbot_train.percepts(),
                            agbot_train.states(), use_ipopt=False, **bad)


@pytest.mark.parametrize("spec", ["8", "8x", "x10", "0x5", "8x10x2", "a by b", ""])
def test_malformed_partition_is_a_user_error(spec):
    with pytest.raises(ExplorerError):
        uniform_grid(get_system("gem").domain, spec)


def test_schema_rejects_broken_documents(agbot_doc):
    broken = {**agbot_doc, "norm": "l7"}
    assert validation_errors(broken)
    cell = dict(agbot_doc["cells"][0])
    cell["radius"] = -1.0
    assert validation_errors({**agbot_doc, "cells": [cell]})
    cell = dict(agbot_doc["cells"][0])
    cell.pop("reason", None)
    cell["radius"] = None
    assert validation_errors({**agbot_doc, "cells": [cell]})  # null radius needs a reason
    with pytest.raises(ExplorerError):
        write_abstraction("/nonexistent/never.json", broken)


def test_adaptive_refinement_keeps_a_partition(agbot_train, ipopt):
    system = get_system("agbot")
    part = uniform_grid(system.domain, "3x3")
    args = (agbot_train.ground_truth(), agbot_train.percepts(), agbot_train.states())
    settings = {"starts": 1, "jobs": 1, "min_samples": 10}
    doc = compute_abstraction("agbot", part, *args, **settings)
    refined, new_part = refine(doc, part, *args, rounds=2, fraction=0.2, **settings)
    assert validation_errors(refined) == []
    history = refined["partition"]["refinements"]
    assert 1 <= len(history) <= 2
    assert len(refined["cells"]) == 9 + 3 * sum(len(r) for r in history)
    # cells tile the domain: areas add up and every point lies in exactly one closed cell
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    area = sum((c["bounds"]["y"][1] - c["bounds"]["y"][0])
               * (c["bounds"]["theta"][1] - c["bounds"]["theta"][0]) for c in refined["cells"])
    assert area == pytest.approx((yhi - ylo) * (thi - tlo), rel=1e-12)
    rng = np.random.default_rng(0)
    y, t = rng.uniform(ylo, yhi, 5000), rng.uniform(tlo, thi, 5000)
    assert np.all(new_part.locate(y, t) >= 0)
    inside = sum(((y >= c["bounds"]["y"][0]) & (y < c["bounds"]["y"][1])
                  & (t >= c["bounds"]["theta"][0]) & (t < c["bounds"]["theta"][1])).astype(int)
                 for c in refined["cells"])
    assert np.all(inside == 1)
    # unchanged cells were reused, not re-solved
    kept = {c["key"] for c in doc["cells"]} & {c["key"] for c in refined["cells"]}
    before = {c["key"]: c for c in doc["cells"]}
    for c in refined["cells"]:
        if c["key"] in kept:
            assert c["radius"] == before[c["key"]]["radius"]


def test_inside_ball_conventions():
    cell = {"A": [[1, 0], [0, 1]], "b": [0, 0], "radius": 0.1}
    bounds = {"y": [0.0, 0.1], "theta": [0.0, 0.1]}
    zstar = np.zeros((3, 2))
    z = np.array([[0.05, 0.0], [0.1, 0.0], [0.2, 0.0]])

    def inside_ball(entry, norm, zstar, z):
        return CellRecord.from_json({"index": [0, 0], "bounds": bounds, **entry}).contains(
            zstar, z, norm)

    assert inside_ball(cell, "l2", zstar, z).tolist() == [True, True, False]
    assert not inside_ball({**cell, "radius": None}, "l2", zstar, z).any()
    assert inside_ball({**cell, "radius": "inf"}, "l2", zstar, z).all()
    far = np.array([[9.0, 0.0]])  # outside the percept domain: "inf" does not cover it
    assert not inside_ball({**cell, "radius": "inf"}, "l2", zstar[:1], far).any()


def test_abstract_summary_counts_a_zero_radius_as_no_ball(capsys, tmp_path):
    """A radius of 0 is certified but leaves no percept error: the command's summary counts
    it among the cells without a ball (it was counted nowhere)."""
    from explorer.cli.abstract import _summary

    cells = [{"radius": r} for r in (0.1, "inf", None, 0.0)]
    document = {"system": "gem", "partition": {"name": "2x2"}, "invariant": "V1",
                "norm": "l2", "cells": cells, "timing": {"wall_seconds": 1.0}}
    _summary(document, tmp_path / "a.json")
    out = capsys.readouterr().out
    assert "1 cells with a certified ball, 1 inf, 2 without one" in out, out
