"""CBMC on the sublevel form: a certified cell VERIFIES (state in X_i ∩ Inv_c,
percept in the ball, next state in D, V(next) <= c, not unsafe); the same cell at 3x its
radius FAILS with a counterexample that replays real; the AgBot corner cell that the paper's
form certifies but that leaves D has no ball, so there is nothing to fail."""

from __future__ import annotations

import json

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
