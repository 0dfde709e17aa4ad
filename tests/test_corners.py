"""The corner-case search: CMA-ES finds a percept outside its ball sooner than uniform draws
where the error grows in a known corner, finds none where perception is good, gives the
same bytes for the same seed, refuses bad input, and writes witnesses that re-render."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_envelope import abstraction_document

from explorer.abstraction.model import write_abstraction
from explorer.cli import main as cli_main
from explorer.envelope.corners import CornersConfig, choose_pairs, run_corners
from explorer.systems import get_system

BOX = {"y": [-0.05, 0.05], "theta": [-0.05, 0.05]}
SYSTEM = get_system("agbot")


class CornerPerception:
    """Percepts without rendering: the ground truth, d off by ``scale`` (a b)^4 where a, b
    in [0, 1] are the state's place along y and theta in BOX. Radius 0.1: with scale 0.3
    the percept leaves the ball where a b > 0.76, about 3 % of the cell, at its
    (y, theta) = (0.05, 0.05) corner."""

    has_jitter = True  # the search moves the jitter too, though the percept ignores it

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.record = {"kind": "synthetic", "scale": scale}

    def sense(self, states, env, seeds, jitter):
        z = SYSTEM.ground_truth(states).copy()
        a, b = (states[:, 1] + 0.05) / 0.1, (states[:, 2] + 0.05) / 0.1
        z[:, 0] += self.scale * (a * b) ** 4
        return z, np.zeros(len(states), np.int32), None


@pytest.fixture(scope="module")
def one_cell(tmp_path_factory):
    """A 1x1 AgBot abstraction of a cell at the row centre, identity centre, radius 0.1."""
    folder = tmp_path_factory.mktemp("corners")
    document = abstraction_document()
    document["partition"].update(shape=[1, 1], name="1x1", domain=BOX)
    document["cells"] = [dict(document["cells"][0], index=[0, 0], bounds=BOX)]
    write_abstraction(folder / "abstraction.json", document)
    return folder / "abstraction.json"


def search(abstraction, out, scale, seed, budget=80):
    document = run_corners(abstraction, out, CornersConfig(budget=budget, seed=seed),
                           envs=["field=baby"], sensor=CornerPerception(scale))
    (row,) = document["pairs"]
    return row


def test_cma_es_finds_the_corner_sooner_than_uniform_draws(one_cell, tmp_path):
    searched, uniform = [], []
    for seed in range(6):
        row = search(one_cell, tmp_path / str(seed), 0.3, seed)
        assert row["search"]["first_failure"] is not None, row
        assert row["search"]["worst"] > max(1.0, row["uniform"]["worst"])
        witness = row["search"]["witness"]
        assert witness["outside"] and witness["objective"] == row["search"]["worst"]
        assert witness["y"] > 0.03 and witness["theta"] > 0.03  # in the corner
        searched.append(row["search"]["first_failure"])
        uniform.append(row["uniform"]["first_failure"] or 81)  # none in 80: count 81
    assert np.mean(searched) < 0.5 * np.mean(uniform), (searched, uniform)


def test_a_cell_inside_everywhere_yields_no_failure(one_cell, tmp_path):
    row = search(one_cell, tmp_path, 0.0, seed=0, budget=30)
    for method in ("search", "uniform"):
        assert row[method]["renders"] == 30 and row[method]["failures"] == 0
        assert row[method]["first_failure"] is None and row[method]["worst"] == 0.0
        assert row[method]["witness"]["outside"] is False


def test_a_failed_perception_counts_as_outside(one_cell, tmp_path):
    class Blind(CornerPerception):
        def sense(self, states, env, seeds, jitter):
            return np.full((len(states), 2), np.nan), np.ones(len(states), np.int32), None

    document = run_corners(one_cell, tmp_path, CornersConfig(budget=6), envs=["field=baby"],
                           sensor=Blind(0.0))
    search = document["pairs"][0]["search"]
    assert (search["failures"], search["first_failure"], search["worst"]) == (6, 1, None)
    assert search["witness"]["flag"] == 1 and search["witness"]["objective"] is None


def test_a_sublevel_form_searches_and_draws_in_inv_only(one_cell, tmp_path):
    """V1's sublevel form at a level that leaves the cell's anti-diagonal band in Inv_c and
    its (0.05, 0.05) corner, where the percept leaves the ball, outside: both methods sense
    states of Inv_c only, all of the budget, and find no failure (the ball holds in Inv_c
    only, so the corner is no counterexample)."""
    from explorer.abstraction.invariant_form import make_form

    form = make_form(SYSTEM, "V1", "sublevel", 0.0255)
    document = json.loads(one_cell.read_text())
    document["invariant_form"] = form.to_json()
    write_abstraction(tmp_path / "abstraction.json", document)

    class Recording(CornerPerception):
        def __init__(self, scale: float) -> None:
            super().__init__(scale)
            self.sensed: list[np.ndarray] = []

        def sense(self, states, env, seeds, jitter):
            self.sensed.append(states)
            return super().sense(states, env, seeds, jitter)

    sensor = Recording(0.3)
    (row,) = run_corners(tmp_path / "abstraction.json", tmp_path / "out",
                         CornersConfig(budget=40, seed=0), envs=["field=baby"],
                         sensor=sensor)["pairs"]
    sensed = np.concatenate(sensor.sensed)
    assert len(sensed) == 80 and form.contains(SYSTEM, "V1", sensed).all()
    for method in ("search", "uniform"):
        assert row[method]["renders"] == 40 and row[method]["failures"] == 0, row[method]
    # the decrease form's search of the same cell does find the corner (the test above)
    assert search(one_cell, tmp_path / "decrease", 0.3, 0, budget=40)["search"]["failures"] > 0


def test_the_same_seed_gives_the_same_bytes(one_cell, tmp_path):
    for name in ("a", "b"):
        search(one_cell, tmp_path / name, 0.3, seed=3, budget=20)
    text = (tmp_path / "a" / "corners.json").read_bytes()
    assert text == (tmp_path / "b" / "corners.json").read_bytes()
    search(one_cell, tmp_path / "c", 0.3, seed=4, budget=20)
    assert (tmp_path / "c" / "corners.json").read_bytes() != text
    document = json.loads(text)
    assert "not uniform samples" in document["not_uniform"]
    assert document["search_space"] == ["y", "theta", "x", "jitter_diffuse", "jitter_ambient",
                                        "jitter_azimuth"]


def test_pairs_are_chosen_by_measured_precision_never_without_a_ball():
    from explorer.abstraction.model import Abstraction

    document = abstraction_document()
    for cell, value in zip(document["cells"], [1.0, 0.6, 0.0, 0.97, 0.9, 0.75]):
        cell["precision"] = {"all": {"value": value, "n": 10}, "late": {"value": 0.5, "n": 10}}
    document["precision"] = {"all": {"env": None}, "late": {"env": "field=late"}}
    document["cells"][1]["precision"]["late"]["value"] = 0.2
    chosen = choose_pairs(Abstraction.load(document), ["field=baby", "field=late"], None, 4)
    # field=late has a test set of its own (0.5, cell (0, 1): 0.2); field=baby takes the
    # one of every environment; cell (0, 2) has precision 0 and no ball: never chosen
    assert [(c.index, env, p) for c, env, p in chosen] == [
        ((0, 1), "field=late", 0.2), ((0, 0), "field=late", 0.5),
        ((1, 0), "field=late", 0.5), ((1, 1), "field=late", 0.5)]
    given = choose_pairs(Abstraction.load(document), ["field=baby"], ["1,2", "0,0"], 1)
    assert [(c.index, p) for c, _, p in given] == [((1, 2), 0.75), ((0, 0), 1.0)]


def test_tied_environments_spread_over_the_cells():
    """With a test set of every environment only, a cell's environments tie: the pairs take
    one environment of each of the lowest cells (rotating which), not the lowest cell's
    environments in label order (which never reached the last label)."""
    from explorer.abstraction.model import Abstraction

    document = abstraction_document()
    for cell, value in zip(document["cells"], [1.0, 0.6, 0.0, 0.97, 0.9, 0.75]):
        cell["precision"] = {"all": {"value": value, "n": 10}}
    document["precision"] = {"all": {"env": None}}
    envs = ["field=baby", "field=small", "field=late"]
    chosen = choose_pairs(Abstraction.load(document), envs, None, 4)
    assert [(c.index, p) for c, _, p in chosen] == [((0, 1), 0.6), ((1, 2), 0.75),
                                                    ((1, 1), 0.9), ((1, 0), 0.97)]
    assert len({env for _, env, _ in chosen}) == 3  # every environment, one cell each first
    more = choose_pairs(Abstraction.load(document), envs, None, 6)
    assert [c.index for c, _, _ in more[4:]] == [(0, 0), (0, 1)]  # then second ones


@pytest.mark.parametrize("options, message", [
    (["--cells", "0,2"], "cell 0,2 has no certified ball"),
    (["--budget", "0"], "bad budget 0"),
    (["--pairs", "0"], "bad pairs 0"),
    (["--patience", "-1"], "bad patience -1"),
    (["--env", "field=moon"], "unknown value field='moon'"),
    (["--env", "weather=rain"], "unknown environment parameter 'weather'"),
    (["--cells", "7,7"], "has no cell [7, 7]"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, options, message):
    write_abstraction(tmp_path / "abstraction.json", abstraction_document())
    assert cli_main(["corners", str(tmp_path / "abstraction.json"), "--out",
                     str(tmp_path / "out"), *options]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_rendered_witness_renders_again_to_the_same_percept(one_cell, tmp_path, capsys):
    """AgBot's shipped CNN on a few renders: the witness's image is stored and its record
    renders the same image and percept again."""
    import cv2

    from explorer.perception.models import cached_model
    from explorer.scene import load_scene, render_sample

    out = tmp_path / "real"
    assert cli_main(["corners", str(one_cell), "--env", "field=baby", "--budget", "3",
                     "--out", str(out)]) == 0
    assert "1 pairs" in capsys.readouterr().out
    row = json.loads((out / "corners.json").read_text())["pairs"][0]
    for method in ("search", "uniform"):
        assert row[method]["renders"] == 3
        witness = row[method]["witness"]
        image = render_sample("agbot", witness)
        stored = cv2.imread(str(out / witness["image"]))[..., ::-1]
        assert np.array_equal(image, stored)
        z, flags = cached_model("agbot", None, None, None, threads=1).perceive(image[None])
        assert flags[0] == witness["flag"] == 0
        assert [float(f"{v:.10g}") for v in z[0]] == [witness["d"], witness["psi"]]
    assert row["search"]["witness"]["seed"] is None  # the search sets the jitter itself
    drawn = row["uniform"]["witness"]
    assert drawn["jitter"] is None and drawn["seed"] > 0
    # a seed's image is the image of the jitter draws it makes
    scene = load_scene("agbot")
    state = (drawn["x"], drawn["y"], drawn["theta"])
    assert np.array_equal(scene.render(state, drawn["env"], -1,
                                       jitter=scene.jitter_draws(drawn["seed"])),
                          render_sample("agbot", drawn))
