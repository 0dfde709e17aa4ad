"""The one model of abstraction.json (``explorer.abstraction.model``): file round trip, bad
files, radius values, the vectorised ball test against a brute-force loop, the partition,
and the same in-ball answer from precision, the closed loop and the UI panel."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from explorer.abstraction.model import (
    SCHEMA,
    Abstraction,
    parse_norm,
    parse_radius,
    radius_to_json,
    read_abstraction,
    validation_errors,
    write_abstraction,
)
from explorer.abstraction.precision import cell_precision
from explorer.closedloop.balls import Balls
from explorer.errors import ExplorerError
from explorer.partition import uniform_grid
from explorer.systems import get_system
from explorer.verify._synthetic import synthetic_abstraction


def document(norm: str = "l2", seed: int = 0) -> dict:
    """A valid agbot 3x3 abstraction with random centre maps and every kind of radius."""
    grid = uniform_grid(get_system("agbot").domain, "3x3")
    radii = {c.index: 0.05 + 0.02 * k for k, c in enumerate(grid.cells)}
    radii[(0, 0)], radii[(1, 1)], radii[(2, 1)] = "inf", None, 0.0
    doc = synthetic_abstraction("agbot", "3x3", norm=norm, radii=radii)
    rng = np.random.default_rng(seed)
    for cell in doc["cells"]:
        cell["A"] = (np.eye(2) + rng.normal(0, 0.1, (2, 2))).tolist()
        cell["b"] = rng.normal(0, 0.02, 2).tolist()
    doc["cells"][5].update(A=None, b=None, radius=None, reason="too few samples")
    return doc


def pairs(doc: dict, n: int = 600, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (some outside the partition), their ground truths and percepts near and far
    from the ball centres (some outside the percept domain Z)."""
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = doc["partition"]["domain"]["y"], doc["partition"]["domain"]["theta"]
    states = np.column_stack([np.zeros(n), rng.uniform(1.1 * ylo, 1.1 * yhi, n),
                              rng.uniform(tlo, thi, n)])
    truths = get_system("agbot").ground_truth(states)
    percepts = truths + rng.normal(0, 0.1, (n, 2))
    percepts[: n // 10, 0] = rng.choice([-6.0, 6.0], n // 10)  # outside Z
    return states, truths, percepts


def brute_force(doc: dict, states, truths, percepts) -> np.ndarray:
    """The ball test written out pair by pair from the document's definitions."""
    a = Abstraction.load(doc)
    (dlo, dhi), (plo, phi) = doc["percept_domain"]["d"], doc["percept_domain"]["psi"]
    out = []
    for x, zs, z in zip(states, truths, percepts):
        k = int(a.locate(np.array([x[1]]), np.array([x[2]]))[0])
        if k < 0:
            out.append(False)
            continue
        cell = doc["cells"][k]
        r = cell["radius"]
        if cell["A"] is None or r is None or r == 0 or not (dlo <= z[0] <= dhi and plo <= z[1] <= phi):
            out.append(False)
            continue
        if r == "inf":
            out.append(True)
            continue
        w = z - (np.array(cell["A"]) @ zs + np.array(cell["b"]))
        dist = {"l1": abs(w[0]) + abs(w[1]), "l2": math.hypot(w[0], w[1]),
                "linf": max(abs(w[0]), abs(w[1]))}[doc["norm"]]
        out.append(dist <= r)
    return np.array(out)


# ----------------------------------------------------------------------------- the file
def test_round_trip_keeps_the_document_and_unknown_keys(tmp_path):
    doc = document()
    doc["form"], doc["level"] = "sublevel", 0.3  # keys of a later schema pass through
    doc["cells"][0]["future_key"] = {"x": 1}
    assert validation_errors(doc) == []
    path = write_abstraction(tmp_path / "abstraction.json", doc)
    a = Abstraction.read(path)
    assert a.data == json.loads(json.dumps(doc)) and a.source == str(path)
    assert a.data["form"] == "sublevel" and a.cells[0].raw["future_key"] == {"x": 1}
    assert a.write(tmp_path / "again.json").read_bytes() == path.read_bytes()
    assert read_abstraction(path)["schema"] == SCHEMA


@pytest.mark.parametrize("text, message", [
    ("{not json", "is unreadable or corrupt"),
    ("[1, 2]", "does not hold a JSON object"),
    ('{"schema": "explorer.samples/1"}', "expected 'explorer.abstraction/1'"),
])
def test_bad_files_give_one_line_errors(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ExplorerError, match=message) as error:
        Abstraction.read(path)
    assert "\n" not in str(error.value)
    with pytest.raises(ExplorerError, match="no abstraction file"):
        Abstraction.read(tmp_path / "missing.json")


def test_a_samples_csv_given_as_abstraction_points_to_explorer_import(tmp_path):
    path = tmp_path / "samples.csv"
    path.write_text("split,x,y,theta,env,d_true,psi_true,d,psi\n")
    with pytest.raises(ExplorerError, match="explorer import FILE --system") as error:
        Abstraction.read(path)
    assert "\n" not in str(error.value)


def test_schema_violations_are_named_and_writes_refused(tmp_path):
    doc = document()
    doc["cells"][2]["radius"] = -1.0
    with pytest.raises(ExplorerError, match="cells/2/radius"):
        write_abstraction(tmp_path / "a.json", doc)
    assert not (tmp_path / "a.json").exists()
    (tmp_path / "a.json").write_text(json.dumps(doc))
    with pytest.raises(ExplorerError, match="does not match abstraction.schema.json"):
        Abstraction.read(tmp_path / "a.json")
    with pytest.raises(ExplorerError, match=r"bad radius -1.0 in cell \[0, 2\]"):
        Abstraction.read(tmp_path / "a.json", check=False)  # lenient, but not silent


@pytest.mark.parametrize("broken, message", [
    (lambda d: d.pop("cells"), "lacks cells"),
    (lambda d: d.update(cells=[]), "has no cells"),
    (lambda d: d["partition"].update(shape=[3]), "bad partition shape"),
    (lambda d: d["cells"][0].update(bounds={"y": [0, 1]}), "bounds lacks theta"),
    (lambda d: d["cells"][0].update(A=[1, 2, 3]), "bad cell .* A"),
    (lambda d: d.update(norm="l3"), "unknown norm 'l3'"),
    (lambda d: d.update(schema="other.thing/2"), "not an explorer abstraction"),
])
def test_lenient_loading_still_names_what_is_missing(broken, message):
    doc = document()
    broken(doc)
    with pytest.raises(ExplorerError, match=message):
        Abstraction.load(doc)


# ----------------------------------------------------------------------------- values
def test_radius_values():
    assert parse_radius(None) is None
    assert parse_radius("inf") == math.inf and parse_radius(" Infinity ") == math.inf
    assert parse_radius(0) == 0.0 and parse_radius(0.25) == 0.25
    for bad in (-0.1, float("nan"), "big", True, [1.0]):
        with pytest.raises(ExplorerError, match="bad radius"):
            parse_radius(bad)
    assert radius_to_json(math.inf) == "inf" and radius_to_json(math.nan) is None
    assert radius_to_json(0.5) == 0.5 and radius_to_json(None) is None
    with pytest.raises(ExplorerError):
        radius_to_json("huge")
    a = Abstraction.load(document())
    assert a.cell(0, 0).radius == math.inf and a.cell(1, 1).radius is None
    assert a.cell(2, 1).radius == 0.0 and not a.cell(2, 1).has_ball
    assert a.cell(1, 2).reason == "too few samples" and not a.cell(1, 2).fitted
    assert a.cell(1, 2).diagnostics()["reason"] == "too few samples"  # the panel's note
    assert a.radius_counts() == {"positive": 5, "zero": 1, "inf": 1, "null": 2}


def test_norm_names():
    assert parse_norm(None) == "l2" and parse_norm("L1") == "l1" and parse_norm(2) == "l2"
    assert parse_norm("inf") == "linf" and parse_norm(math.inf) == "linf"
    with pytest.raises(ExplorerError, match="unknown norm"):
        parse_norm("l7")


# ----------------------------------------------------------------------------- ball test
@pytest.mark.parametrize("norm", ["l1", "l2", "linf"])
def test_contains_matches_a_brute_force_loop(norm):
    doc = document(norm)
    states, truths, percepts = pairs(doc)
    a = Abstraction.load(doc)
    expected = brute_force(doc, states, truths, percepts)
    assert expected.any() and not expected.all()
    assert np.array_equal(a.contains(states, percepts), expected)
    assert np.array_equal(a.contains(states, percepts, truths=truths), expected)


def test_inf_radius_covers_the_percept_domain_only():
    doc = document()
    a = Abstraction.load(doc)
    (ylo, yhi), (tlo, thi) = a.cell(0, 0).bounds["y"], a.cell(0, 0).bounds["theta"]
    state = np.array([[0.0, 0.5 * (ylo + yhi), 0.5 * (tlo + thi)]] * 3)
    z = np.array([[4.9, 1.5], [5.1, 0.0], [np.nan, 0.0]])  # in Z, outside Z, no percept
    assert a.contains(state, z).tolist() == [True, False, False]


def test_partition_rebuilt_from_the_file():
    doc = document()
    a = Abstraction.load(doc)
    grid = uniform_grid(get_system("agbot").domain, "3x3")
    assert a.partition().cells == grid.cells and a.partition().shape == (3, 3)
    y = np.linspace(-0.3, 0.3, 41)
    t = np.linspace(-0.6, 0.6, 41)
    assert np.array_equal(a.locate(y, t), grid.locate(y, t))
    assert a.position((2, 1)) == 7 and a.cell(2, 1).key == "2_1"
    with pytest.raises(ExplorerError, match="no cell"):
        a.cell(5, 5)


# ----------------------------------------------------------------------------- every stage
@pytest.mark.parametrize("norm", ["l2", "linf"])
def test_precision_closed_loop_and_panel_agree(norm):
    from explorer.ui.panel import CellExplorer

    doc = document(norm)
    states, truths, percepts = pairs(doc, seed=4)
    expected = Abstraction.load(doc).contains(states, percepts)
    system = get_system("agbot")

    balls = Balls.from_abstraction(copy.deepcopy(doc))
    assert np.array_equal(balls.contains(system, states, percepts), expected)

    per_cell = cell_precision(doc, states, truths, percepts)
    where = Abstraction.load(doc).locate(states[:, 1], states[:, 2])
    assert [e["inside"] for e in per_cell] == [int(expected[where == k].sum())
                                               for k in range(len(doc["cells"]))]

    table = {"x": states[:, 0], "y": states[:, 1], "theta": states[:, 2],
             "d": percepts[:, 0], "psi": percepts[:, 1]}  # no d_true: m* from the system
    panel = CellExplorer(doc, {"t": table}, images=False, trajectory_mode="off")
    for k in range(len(doc["cells"])):
        samples = panel.cell_samples("t", k)
        assert np.array_equal(samples.inside, expected[samples.rows])
        assert np.allclose(samples.truth, truths[samples.rows])
