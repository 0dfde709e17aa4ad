"""explorer verify with CBMC: non-vacuity on small cells of both systems.

* a certified radius verifies (GEM: a sub-box of a cell; AgBot: a whole 10x10 cell);
* the same cells with the radius inflated 3x FAIL, and the counterexample replays as real;
* a harness with a planted bug in the controller's C (wrong saturation sign) FAILS;
* AgBot's corner cell FAILS on the unsafe-set assertion, replayed as real (the dynamics);
* the contract form of the abstraction (goto-instrument --replace-call-with-contract) verifies.

Radii are the abstraction engine's certificate for the box checked, times 0.7 (any radius
below a certified one is certified too), so CBMC decides each run in seconds.
"""

from __future__ import annotations

import json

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
GEM = ("gem", "8x10", (2, 2), (0.0, 0.25, 0.0, 0.5))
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


@pytest.mark.parametrize("case", [GEM, AGBOT], ids=["gem", "agbot"])
def test_certified_radius_verifies_and_inflated_fails_real(tmp_path, case):
    from explorer.cli import main

    system_name, spec, index, box = case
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
