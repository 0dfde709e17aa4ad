"""CBMC on the sublevel form: a certified cell VERIFIES (state in X_i ∩ Inv_c,
percept in the ball, next state in D, V(next) <= c, not unsafe); the same cell at 3x its
radius FAILS with a counterexample that replays real; the AgBot corner cell that the paper's
form certifies but that leaves D has no ball, so there is nothing to fail. With a synthesized
certificate's V (the AgBot's quartic) a finite-radius cell VERIFIES at its certified radius and
FAILS, replayed real, at 1.2x; its own claim, Inv inductive under perfect perception, VERIFIES on
a box of D inside Inv."""

from __future__ import annotations

import json

import numpy as np
import pytest

from explorer.abstraction.invariant_form import make_form
from explorer.abstraction.model import validation_errors
from explorer.errors import MissingToolError
from explorer.systems import get_system

pytestmark = pytest.mark.cbmc

CELL = (2, 0)  # AgBot 20x20, next to the row edge and heading out at -30 deg: a finite ball
CORNER = (19, 19)  # at the row edge heading into the plants: the paper's form certifies it


@pytest.fixture(scope="module", autouse=True)
def cbmc_installed():
    from explorer.verify import _cbmc

    try:
        _cbmc.cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))


def _verify(tmp_path, scale):
    from explorer.verify import verify_abstraction
    from explorer.verify._synthetic import synthetic_abstraction

    form = make_form(get_system("agbot"), "V1", "sublevel", "auto")
    doc = synthetic_abstraction("agbot", "20x20", cells=[CELL, CORNER], scale=scale, form=form)
    assert validation_errors(doc) == []
    path = tmp_path / f"abstraction_{scale}.json"
    path.write_text(json.dumps(doc))
    verify_abstraction(path, jobs=1, timeout=300, split=0)
    out = json.loads(path.read_text())
    assert validation_errors(out) == []
    return {tuple(c["index"]): c for c in out["cells"]}


def test_certified_sublevel_cell_verifies_and_corner_has_no_ball(tmp_path):
    cells = _verify(tmp_path, 1.0)
    cell = cells[CELL]
    assert isinstance(cell["radius"], float) and cell["radius"] > 0.1
    assert cell["cbmc"]["result"] == "VERIFIED"
    assert "V(m*(now)) <= c" in cell["cbmc"]["encoding"]["claim"]
    corner = cells[CORNER]
    assert corner["radius"] is None
    assert corner["cbmc"]["result"] == "SKIPPED"


def test_three_times_the_radius_fails_and_replays_real(tmp_path):
    cell = _verify(tmp_path, 3.0)[CELL]
    assert cell["cbmc"]["result"] == "FAILED"
    assert cell["cbmc"]["property"] in ("invariant", "domain", "unsafe")
    cex = cell["cbmc"]["counterexample"]
    assert cex["replay"] == "real"
    assert cex["properties"]["in_invariant_set"]["exact"]


# The AgBot's quartic certificate (``explorer certificate agbot``, poly4, seed 0): the
# coefficients of u^2, u t, t^2, u^4, u^3 t, u^2 t^2, u t^3, t^4 (u = y / 0.228,
# t = theta / 0.5236; the odd monomials' coefficients are 0), proven at this level.
POLY4 = {"p2": 0.9077776029827014, "p3": 0.24096860793769928, "p4": 0.4261860443903768,
         "p9": 0.09465397481200674, "p10": 0.22804206490653456, "p11": 1.2372433597322012,
         "p12": 2.2978003645568443, "p13": 1.1133448453701549}
POLY4_LEVEL = 1.0023422532825914
EDGE = (0, 10)  # 20x20: y at the row's edge, theta in [0, 3 deg]; V(next) <= c binds


def _certificate_form():
    """The sublevel form of the quartic, through its cert.json entry (as `explorer abstract
    --certificate` reads it)."""
    from explorer.abstraction.invariant_form import certificate_form
    from explorer.abstraction.synthesis import Synthesis, check_certificate
    from explorer.abstraction.synthesis.record import certificate_document, certificate_entry
    from explorer.abstraction.synthesis.templates import builtin_template

    agbot = get_system("agbot")
    template = builtin_template("poly4", agbot)
    quartic = template.instantiate([POLY4.get(p, 0.0) for p in template.parameters])
    proof = check_certificate(agbot, quartic, POLY4_LEVEL)
    assert proof.proven
    found = Synthesis(quartic, POLY4_LEVEL, 0.001, 0.773, proof, proof.seconds)
    document = json.loads(json.dumps(certificate_document(agbot, found, 0)))
    return certificate_form(agbot, certificate_entry(document, agbot, "cert.json"))


@pytest.mark.slow  # about 30 CPU s of CBMC
def test_certificate_cell_verifies_at_its_radius_and_fails_real_at_1_2x(tmp_path):
    from explorer.verify import verify_abstraction
    from explorer.verify._synthetic import synthetic_abstraction

    form = _certificate_form()
    doc = synthetic_abstraction("agbot", "20x20", cells=[EDGE], form=form)
    (certified,) = doc["cells"]
    radius = certified["radius"]
    assert isinstance(radius, float) and 0 < radius < 0.1
    verdicts = {}
    for scale in (1.0, 1.2):
        certified["radius"] = scale * radius
        path = tmp_path / f"abstraction_{scale}.json"
        path.write_text(json.dumps(doc))
        verify_abstraction(path, jobs=1, timeout=300, split=0)
        out = json.loads(path.read_text())
        assert validation_errors(out) == []
        verdicts[scale] = out["cells"][0]["cbmc"]
    assert verdicts[1.0]["result"] == "VERIFIED", verdicts[1.0]
    assert "for the certificate's V" in verdicts[1.0]["encoding"]["claim"]
    failed = verdicts[1.2]
    assert failed["result"] == "FAILED" and failed["property"] == "invariant", failed
    cex = failed["counterexample"]
    assert cex["replay"] == "real" and cex["properties"]["in_invariant_set"]["exact"]
    state = np.array(cex["state"])  # its percept, within 1.2x of the centre, leaves Inv
    agbot = get_system("agbot")
    after = agbot.step(state, np.array(cex["percept"]))
    assert cex["distance"] <= 1.2 * radius * (1 + 1e-6)
    assert not form.contains(agbot, "V1", after[None, :])[0]


def test_inductiveness_harness_verifies_the_quartic_on_a_box_of_inv():
    from explorer.verify._inductive import verify_invariant_set

    # 1/400 of D at the row's centre heading straight on: inside Inv, about 6 CPU s of CBMC
    # (the refutation of V1's Inv_c = D is tests/test_certificate.py's)
    out = verify_invariant_set(get_system("agbot"), _certificate_form(), timeout=300,
                               region={"y": (0.0, 0.0228), "theta": (0.0, 0.05236)})
    assert out["result"] == "VERIFIED", out
    assert "the certificate's V" in out["claim"]
    assert "the percept m*(x) the program computes" in out["claim"]
