"""explorer verify with CBMC: non-vacuity on small cells of both systems.

* a certified radius verifies through ``explorer verify`` (an AgBot 10x10 cell), and the
  same cell with the radius inflated 3x FAILS, the counterexample replayed as real; GEM's
  cells are decided by the engine-output tests below (VERIFIED at exactly the certified
  radius, FAILED just above it), which prove more of GEM than a 0.7x / 3x pair would;
* a harness with a planted bug in the controller's C (wrong saturation sign) FAILS;
* AgBot's corner cell FAILS on the unsafe-set assertion, replayed as real (the dynamics);
* the contract form of the abstraction (goto-instrument --replace-call-with-contract) verifies.

Radii are the abstraction engine's certificate for the box checked, times 0.7 (any radius
below a certified one is certified too), so CBMC decides each run in seconds.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from explorer.abstraction.model import validation_errors
from explorer.errors import MissingToolError

pytestmark = pytest.mark.cbmc


def _require_cbmc():
    from explorer.verify import _cbmc

    try:
        _cbmc.cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))


@pytest.fixture(scope="module", autouse=True)
def cbmc_installed():
    _require_cbmc()


# (system, partition, cell, sub-box of the cell as fractions (y0, y1, t0, t1))
AGBOT = ("agbot", "10x10", (2, 2), (0.0, 1.0, 0.0, 1.0))


def _document(system_name, spec, index, box, scale):
    from explorer.partition import uniform_grid
    from explorer.systems import get_system
    from explorer.verify._synthetic import certified_radius, synthetic_abstraction

    system = get_system(system_name)
    cell = uniform_grid(system.domain, spec).cell(index)
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    y0, y1, t0, t1 = box
    bounds = {"y": [ylo + (yhi - ylo) * y0, ylo + (yhi - ylo) * y1],
              "theta": [tlo + (thi - tlo) * t0, tlo + (thi - tlo) * t1]}
    radius = certified_radius(system_name, "V1", "l2", bounds)
    assert isinstance(radius, float) and radius > 0.01
    doc = synthetic_abstraction(system_name, spec, cells=[index],
                                radii={index: 0.7 * radius * scale})
    doc["cells"][0]["bounds"] = bounds
    return doc


def _write(tmp_path, doc):
    path = tmp_path / f"{doc['system']}.json"
    path.write_text(json.dumps(doc))
    return path


def test_certified_radius_verifies_and_inflated_fails_real(tmp_path):
    from explorer.cli import main

    system_name, spec, index, box = AGBOT
    cell_arg = ",".join(map(str, index))
    (tmp_path / "safe").mkdir()
    safe = _write(tmp_path / "safe", _document(system_name, spec, index, box, 1.0))
    assert main(["verify", str(safe), "--cells", cell_arg, "--timeout", "240"]) == 0
    record = json.loads(safe.read_text())["cells"][0]["cbmc"]
    assert record["result"] == "VERIFIED", record
    assert (safe.parent / record["harness"]).is_file()
    assert record["encoding"]["functions"]["atan"]["error"] > 0

    (tmp_path / "big").mkdir()
    big = _write(tmp_path / "big", _document(system_name, spec, index, box, 3.0))
    assert main(["verify", str(big), "--timeout", "240"]) == 1
    record = json.loads(big.read_text())["cells"][0]["cbmc"]
    assert record["result"] == "FAILED", record
    cex = record["counterexample"]
    assert cex["replay"] == "real", cex
    assert record["property"] == cex["property"] == "invariant", record
    assert cex["properties"]["invariant"]["exact"] is False
    assert cex["distance"] <= json.loads(big.read_text())["cells"][0]["radius"] * (1 + 1e-6)
    for path in (safe, big):  # what explorer verify wrote fits the schema
        assert validation_errors(json.loads(path.read_text())) == []


def test_edge_cell_fails_on_the_unsafe_set_for_real(tmp_path):
    """AgBot's corner cell (y at the row edge, heading outward): the radius is right for the
    invariant, but the next state leaves the safe set whatever the percept."""
    from explorer.cli import main

    doc = _document("agbot", "10x10", (0, 0), (0.0, 0.25, 0.0, 0.25), 1.0)
    path = _write(tmp_path, doc)
    assert main(["verify", str(path), "--timeout", "240"]) == 1
    doc = json.loads(path.read_text())
    record = doc["cells"][0]["cbmc"]
    assert record["result"] == "FAILED", record
    assert record["property"] == "unsafe", record
    cex = record["counterexample"]
    assert (cex["replay"], cex["cause"]) == ("real", "dynamics"), cex
    assert cex["properties"]["unsafe"]["exact"] is False
    assert doc["cbmc"]["failed_property"] == {"unsafe": 1}
    assert validation_errors(doc) == []


def test_planted_controller_bug_fails(tmp_path):
    """AgBot's controller with the upper saturation's sign flipped (+omega_max -> -omega_max)."""
    from explorer.systems import get_system
    from explorer.verify import _cbmc
    from explorer.verify._harness import build_harness

    system_name, spec, index, box = AGBOT
    doc = _document(system_name, spec, index, box, 1.0)
    cell = doc["cells"][0]
    harness = build_harness(get_system("agbot"), invariant="V1", norm="l2",
                            bounds=cell["bounds"], A=cell["A"], b=cell["b"],
                            radius=cell["radius"])
    correct = "t3 = ((explorer_real)0.5);"
    assert harness.source.count(correct) == 1
    path = tmp_path / "planted.c"
    path.write_text(harness.source.replace(correct, "t3 = -((explorer_real)0.5);"))
    outcome = _cbmc.run(path, timeout=240)
    assert outcome.result == "FAILED", outcome
    assert outcome.failed_description.startswith("invariant")


def test_contract_mode_verifies(tmp_path):
    from explorer.verify._harness import HarnessOptions
    from explorer.verify._verify import verify_abstraction

    path = _write(tmp_path, _document(*AGBOT, 1.0))
    summary = verify_abstraction(path, timeout=240, options=HarnessOptions(mode="contract"))
    assert summary["counts"] == {"VERIFIED": 1}, summary
    record = json.loads(path.read_text())["cells"][0]["cbmc"]
    assert record["encoding"]["mode"] == "contract"


def test_cells_run_on_a_dask_cluster(tmp_path):
    """--scheduler: the CBMC runs go to Dask workers (one local worker process here)."""
    distributed = pytest.importorskip("distributed")
    from explorer.cli import main

    path = _write(tmp_path, _document(*AGBOT, 1.0))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        assert main(["verify", str(path), "--scheduler", cluster.scheduler_address]) == 0
    doc = json.loads(path.read_text())
    assert doc["cells"][0]["cbmc"]["result"] == "VERIFIED"
    assert doc["cbmc"]["jobs"] == 1
    assert (path.parent / doc["cells"][0]["cbmc"]["log"]).is_file()


# ------------------------------------------------- engine output: non-identity A, non-zero b
# compute_abstraction on synthetic samples z = A_TRUE m*(x) + B_TRUE + noise over one cell (a
# 1 x 1 partition of it), so the centre map the harness gets is a fitted, non-trivial one.
A_TRUE = ((0.9, 0.1), (-0.05, 1.1))
B_TRUE = (0.02, -0.01)
ENGINE_CELLS = {"agbot": ("10x10", (7, 3), (0.0, 1.0, 0.0, 1.0)),
                "gem": ("8x10", (5, 7), (0.0, 0.125, 0.0, 0.25))}
"""A box of each system (cell, and sub-box of it as fractions y0, y1, t0, t1: GEM's whole
cell takes CBMC minutes) away from the equilibrium and from the unsafe set, so every failure
at a too-large radius is the invariant's."""
ENGINE_TIMEOUT = 600


@functools.cache
def _engine_json(system_name: str, invariant: str, norm: str) -> str:
    from explorer.abstraction.engine import compute_abstraction
    from explorer.abstraction.synthetic import synthetic_samples
    from explorer.partition import uniform_grid
    from explorer.systems import get_system

    spec, index, (y0, y1, t0, t1) = ENGINE_CELLS[system_name]
    system = get_system(system_name)
    cell = uniform_grid(system.domain, spec).cell(index)
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    box = {"y": (ylo + (yhi - ylo) * y0, ylo + (yhi - ylo) * y1),
           "theta": (tlo + (thi - tlo) * t0, tlo + (thi - tlo) * t1)}
    single = uniform_grid(box, "1x1")
    samples = synthetic_samples(system_name, 100_000, A=A_TRUE, b=B_TRUE, noise=(0.003, 0.003),
                                seed=7)
    states, zstar, z = samples.states(), samples.ground_truth(), samples.percepts()
    inside = single.locate(states[:, 1], states[:, 2]) == 0
    doc = compute_abstraction(system_name, single, zstar[inside], z[inside], states[inside],
                              invariant=invariant, norm=norm, use_ipopt=False)
    return json.dumps(doc)


def _engine_document(system_name, invariant, norm):
    """The engine's one-cell abstraction (a fresh copy) and that cell."""
    doc = json.loads(_engine_json(system_name, invariant, norm))
    (cell,) = doc["cells"]
    A, b = np.asarray(cell["A"]), np.asarray(cell["b"])
    assert np.abs(A - np.eye(2)).max() > 0.04 and np.abs(b).max() > 0.005, (A, b)
    return doc, cell


def _reference(system_name, invariant, norm, cell):
    from reference_radius import reference_radius

    return reference_radius(system_name, invariant, norm, cell["bounds"], cell["A"], cell["b"])


def _verify(tmp_path, doc, mode="assume"):
    from explorer.verify._harness import HarnessOptions
    from explorer.verify._verify import verify_abstraction

    path = _write(tmp_path, doc)
    verify_abstraction(path, timeout=ENGINE_TIMEOUT, jobs=1, split=0,
                       options=HarnessOptions(mode=mode))
    written = json.loads(path.read_text())
    assert validation_errors(written) == []
    return written["cells"][0]["cbmc"]


SLOW = pytest.mark.slow  # 15-60 CPU s of CBMC each (the others: under 10 s)
VERIFY_CASES = [
    *[("agbot", v, n, "assume") for v in ("V1", "V2") for n in ("l2", "linf")],
    pytest.param("agbot", "V3", "l2", "assume", marks=SLOW),
    pytest.param("agbot", "V3", "linf", "assume", marks=SLOW),
    ("agbot", "V1", "l1", "assume"),
    ("agbot", "V1", "l2", "contract"),
    pytest.param("gem", "V1", "l2", "assume", marks=SLOW),
    pytest.param("gem", "V2", "l2", "assume", marks=SLOW),
]
"""Verifying at exactly the certified radius is the costly proof. What depends on the system
(its dynamics, controller and tracking errors in C) is proven on each system; what does not
(the norms' balls, the contract form) is proven once, on AgBot, whose cells CBMC decides in
seconds: every invariant and norm and the contract form on AgBot, V1 and V2 in the l2 ball on
GEM (the FAILED tests below cover GEM's V3). GEM's V3 is left out: CBMC takes 186 CPU s to
prove it (VERIFIED)."""
FINITE = [(s, v) for s in ENGINE_CELLS for v in ("V1", "V2", "V3") if (s, v) != ("agbot", "V2")]
"""AgBot's V2 (|d| = |y|) does not depend on the percept: its radius is inf or none."""
FAILED_CASES = [*[(s, v, n) for s, v in FINITE if s == "agbot" for n in ("l2", "linf")],
                *[pytest.param(s, v, "l2", marks=SLOW) for s, v in FINITE if s == "gem"]]
"""Each finite invariant of each system just above its reference radius, in the l2 ball; the
linf ball on AgBot (the ball's encoding is the same for every system)."""


@pytest.mark.parametrize("system_name,invariant,norm,mode", VERIFY_CASES)
def test_engine_radius_verifies_at_exactly_the_certified_radius(
        tmp_path, system_name, invariant, norm, mode):
    doc, cell = _engine_document(system_name, invariant, norm)
    radius = cell["radius"]
    if (system_name, invariant) == ("agbot", "V2"):
        assert radius == "inf", cell
    else:
        assert isinstance(radius, float) and radius > 0.02, cell
        reference = _reference(system_name, invariant, norm, cell)
        assert 0.9 * reference <= radius <= reference, (radius, reference)
    record = _verify(tmp_path, doc, mode)
    assert record["result"] == "VERIFIED", record


@pytest.mark.parametrize("system_name,invariant,norm", FAILED_CASES)
def test_engine_cell_fails_for_real_just_above_the_reference_radius(
        tmp_path, system_name, invariant, norm):
    doc, cell = _engine_document(system_name, invariant, norm)
    reference = _reference(system_name, invariant, norm, cell)
    cell["radius"] = 1.1 * reference
    record = _verify(tmp_path, doc)
    assert record["result"] == "FAILED", record
    assert record["property"] == "invariant", record
    cex = record["counterexample"]
    assert cex["replay"] == "real", cex
    assert cex["properties"]["invariant"]["exact"] is False
    assert cex["distance"] <= 1.1 * reference * (1 + 1e-6)


@pytest.mark.parametrize("system_name,invariant", [c for c in FINITE if c[0] == "agbot"])
def test_engine_contract_mode_fails_at_three_times_the_radius(tmp_path, system_name, invariant):
    """The contract form (goto-instrument replaces the perception call by its contract) is
    the same for every system: on AgBot, V1 and V3."""
    doc, cell = _engine_document(system_name, invariant, "l2")
    cell["radius"] = 3.0 * cell["radius"]
    record = _verify(tmp_path, doc, "contract")
    assert record["result"] == "FAILED", record
    assert record["encoding"]["mode"] == "contract"
    assert record["counterexample"]["replay"] == "real", record["counterexample"]


def test_fixed_point_sqrt_is_the_root_rounded_down(tmp_path):
    """explorer_sqrt of the fixed-point harness: exact on a square, the root rounded down to
    the grid elsewhere, never above the root's bound. (The double sqrt cast back to fixed
    point, which CBMC leaves free, failed all three.)"""
    from explorer.verify import _cbmc, _encoding
    from explorer.verify._harness import fixed_sqrt_c

    bits = _encoding.FIXED_FRACTION
    root2 = float(_encoding.grid(math.sqrt(2.0), bits, "down"))
    source = (
        f"#define EXPLORER_FIXED_WIDTH 32\n#define EXPLORER_FIXED_FRACTION {bits}\n"
        '#include "explorer_cbmc.h"\n' + fixed_sqrt_c(bits) +
        "int main(void) {\n"
        "    explorer_real quarter = explorer_between((explorer_real)0.25, (explorer_real)0.25);\n"
        '    __CPROVER_assert(explorer_sqrt(quarter) == (explorer_real)0.5, "exact square");\n'
        "    explorer_real two = explorer_between((explorer_real)2.0, (explorer_real)2.0);\n"
        f'    __CPROVER_assert(explorer_sqrt(two) == ((explorer_real){root2.hex()}), "sqrt(2)");\n'
        "    explorer_real v = explorer_between((explorer_real)0.0, (explorer_real)4.0);\n"
        '    __CPROVER_assert(explorer_sqrt(v) <= (explorer_real)2.0, "bounded");\n'
        "    return 0;\n}\n"
    )
    path = tmp_path / "sqrt.c"
    path.write_text(source)
    outcome = _cbmc.run(path, timeout=240)
    assert outcome.result == "VERIFIED", outcome
