"""Closed-loop simulation (``explorer.closedloop``, ``explorer loop``): the abstract loops
against the certificate, the real loop against ``System.step``, seeding, rates, CLI errors.

The abstraction is computed here from synthetic samples with the interval certifier (no
Ipopt), so its radii are certified lower bounds: the adversarial loop may never make V grow
at a step taken in a certified cell.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from explorer.abstraction.model import norm_of
from explorer.closedloop.abstract import abstract_loop
from explorer.closedloop.balls import CERTIFIED, NO_RADIUS, OUTSIDE, Balls
from explorer.closedloop.starts import cell_starts, starts
from explorer.closedloop.stats import rate, wilson
from explorer.closedloop.summary import TOL, measures
from explorer.systems import get_system


@pytest.fixture(scope="module")
def gem_doc():
    from explorer.abstraction.engine import compute_abstraction
    from explorer.abstraction.synthetic import synthetic_samples
    from explorer.partition import uniform_grid

    system = get_system("gem")
    part = uniform_grid(system.domain, "8x5")
    s = synthetic_samples("gem", 40 * len(part.cells), A=((0.97, 0.02), (0.01, 0.95)),
                          b=(0.01, -0.005), noise=(0.02, 0.01), partition=part, seed=1)
    doc = compute_abstraction("gem", part, s.ground_truth(), s.percepts(), s.states(),
                              use_ipopt=False)
    doc["samples"] = {"path": "synthetic", "hash": None}
    return doc


@pytest.fixture(scope="module")
def gem_file(gem_doc, tmp_path_factory):
    path = tmp_path_factory.mktemp("abs") / "abstraction.json"
    path.write_text(json.dumps(gem_doc))
    return path


def _certified_position(balls: Balls, low: float = 0.05) -> int:
    return next(k for k, r in enumerate(balls.radius) if math.isfinite(r) and r > low)


def test_adversarial_keeps_v_in_certified_cells(gem_doc):
    system, balls = get_system("gem"), Balls.from_abstraction(gem_doc)
    positions = [k for k, r in enumerate(balls.radius) if math.isfinite(r)]
    x0, cells = starts(balls.abstraction, positions, 4, seed=2)
    t = abstract_loop(system, balls, x0, 25, "adversarial", cell=cells)
    certified = t.status == CERTIFIED
    assert certified[:, 0].all() and certified.sum() > 2 * len(x0)
    assert (t.margin[certified] >= -TOL).all()
    assert measures(t)["v_kept"].all()
    # the adversary's percepts lie on the ball's boundary (the balls sit well inside Z)
    x = t.states[:, 0]
    centre = balls.centres(system.ground_truth(x), cells)
    assert np.allclose(norm_of(t.percepts[:, 0] - centre, "l2"), balls.radius[cells])
    # ... and it is the worst of its candidates: no other boundary point of the first step
    # shrinks the margin more than the chosen one (up to the discretisation)
    margin_chosen = system.invariant_margin("V1", x, t.percepts[:, 0])
    angle = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = np.column_stack([np.cos(angle), np.sin(angle)])
    for k in range(0, len(x), 7):
        pts = centre[k] + balls.radius[cells[k]] * ring
        worst = system.invariant_margin("V1", np.repeat(x[k:k + 1], 400, 0), pts).min()
        assert margin_chosen[k] <= worst + 1e-3 * balls.radius[cells[k]]


def test_inflated_radius_breaks_the_invariant(gem_doc):
    system = get_system("gem")
    inflated = copy.deepcopy(gem_doc)
    for cell in inflated["cells"]:
        if isinstance(cell["radius"], float):
            cell["radius"] *= 20.0
    balls = Balls.from_abstraction(inflated)
    positions = [k for k, r in enumerate(balls.radius) if math.isfinite(r)]
    x0, cells = starts(balls.abstraction, positions, 3, seed=0)
    t = abstract_loop(system, balls, x0, 5, "adversarial", cell=cells)
    certified = t.status == CERTIFIED
    assert (t.margin[certified] < -1e-6).any()
    assert not measures(t)["v_kept"].all()


def test_random_percepts_stay_inside_the_ball(gem_doc):
    system, balls = get_system("gem"), Balls.from_abstraction(gem_doc)
    x0, cells = starts(balls.abstraction, range(len(balls.radius)), 5, seed=4)
    t = abstract_loop(system, balls, x0, 15, "random", seed=9, cell=cells)
    x = t.states[:, :-1].reshape(-1, 3)
    z = t.percepts.reshape(-1, 2)
    status = t.status.reshape(-1)
    where = balls.locate(x)
    truth = system.ground_truth(x)
    inside = status == CERTIFIED
    dist = norm_of(z[inside] - balls.centres(truth[inside], where[inside]), "l2")
    r = balls.radius[where[inside]]
    assert inside.sum() > 100 and (dist <= r * (1 + 1e-12)).all()
    assert t.in_ball.reshape(-1)[inside].all()
    # uniform in the disc, not on its rim: the mean of (dist / r)^2 is 1/2
    assert abs(np.mean((dist / r) ** 2) - 0.5) < 0.1
    none = status == NO_RADIUS
    assert none.any()
    assert np.allclose(z[none], balls.centres(truth[none], where[none]))
    out = status == OUTSIDE
    assert np.allclose(z[out], truth[out])


def test_outside_steps_and_uncovered_runs_are_recorded(gem_doc):
    system, balls = get_system("gem"), Balls.from_abstraction(gem_doc)
    x0 = np.array([[0.0, 1.5, 0.0], [0.0, 0.0, 0.0]])  # outside, and in a cell without a ball
    t = abstract_loop(system, balls, x0, 3, "adversarial")
    assert t.status[0, 0] == OUTSIDE and t.status[1, 0] == NO_RADIUS
    m = measures(t)
    assert not m["covered"].any() and not m["in_partition"][0]
    # a cell with too few samples has no regression (A, b null): perfect perception there
    doc = copy.deepcopy(gem_doc)
    k = _certified_position(balls)
    doc["cells"][k].update(A=None, b=None, radius=None)
    unfitted = Balls.from_abstraction(doc)
    x = cell_starts(unfitted.abstraction, k, 3, seed=0)
    z, status = unfitted.choose("adversarial", system, "V1", x)
    assert (status == NO_RADIUS).all() and np.allclose(z, system.ground_truth(x))


def test_same_seed_same_bytes_and_the_viewer_format(gem_file, tmp_path):
    from explorer.closedloop.runner import LoopConfig, run_loops
    from explorer.closedloop.trajectories import read_trajectories

    config = LoopConfig(modes=("random", "adversarial", "perfect"), samples=2, steps=6, seed=5)
    for name in ("a", "b"):
        run_loops(gem_file, config, tmp_path / name, progress=False)
    other = LoopConfig(**{**config.__dict__, "seed": 6})
    run_loops(gem_file, other, tmp_path / "c", progress=False)
    for file in ("trajectories.npz", "summary.json"):
        assert (tmp_path / "a" / file).read_bytes() == (tmp_path / "b" / file).read_bytes()
        assert (tmp_path / "a" / file).read_bytes() != (tmp_path / "c" / file).read_bytes()
    runs = read_trajectories(tmp_path / "a" / "trajectories.npz")
    assert list(runs) == ["random", "adversarial", "perfect"]
    for t in runs.values():
        assert t.states.shape == (80, 7, 3) and t.percepts.shape == (80, 6, 2)
        assert t.unsafe.shape == (80,) and t.unsafe.dtype == bool
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    cell = summary["modes"]["perfect"]["cells"][0]
    assert cell["n"] == 2 and cell["safe"]["n"] == 2
    from explorer.report.loop_figures import write_loop_figures

    written = write_loop_figures(tmp_path / "a", gem_file)  # what `explorer loop` draws
    names = ("heatmap_random.png", "heatmap_adversarial.png", "heatmap_perfect.png",
             "trajectories.png")
    assert sorted(p.name for p in written) == sorted(names)
    for name in names:
        assert (tmp_path / "a" / name).stat().st_size > 10_000


def test_starts_do_not_depend_on_the_other_cells(gem_doc):
    balls = Balls.from_abstraction(gem_doc)
    a = balls.abstraction
    x_all, _ = starts(a, range(len(a.cells)), 3, seed=1)
    x_one = cell_starts(a, 7, 2, seed=1)
    assert np.array_equal(x_all[7 * 3 : 7 * 3 + 2], x_one)
    assert (balls.locate(x_all) == np.repeat(np.arange(len(a.cells)), 3)).all()


def test_wilson_interval_contains_the_rate():
    for k, n in ((0, 10), (3, 10), (10, 10), (1, 1), (57, 200), (0, 1)):
        lo, hi = wilson(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        entry = rate(k, n)
        assert entry["ci95"][0] <= entry["rate"] <= entry["ci95"][1]
    lo, hi = wilson(5, 10)  # textbook value: 0.2366 .. 0.7634
    assert abs(lo - 0.2366) < 1e-4 and abs(hi - 0.7634) < 1e-4
    assert wilson(0, 20)[1] == pytest.approx(0.1611, abs=1e-4)
    assert rate(0, 0)["rate"] is None
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_real_loop_runs_the_cnn_and_the_system_step(gem_doc):
    pytest.importorskip("pybullet")
    pytest.importorskip("torch")
    from explorer.closedloop.real import _model, real_loop, trajectory_seed
    from explorer.scene import load_scene

    system, balls = get_system("gem"), Balls.from_abstraction(gem_doc)
    env = "road=2lane,light=day"
    x0 = np.array([[0.0, 0.4, 0.05], [0.0, -0.7, -0.1]])
    t, timing = real_loop(system, balls, x0, [env], 3, seed=3, cell=np.array([0, 0]))
    assert t.states.shape == (2, 4, 3) and t.percepts.shape == (2, 3, 2)
    assert np.isfinite(t.percepts).all() and np.isfinite(t.states).all()
    for k in range(3):
        assert np.allclose(t.states[:, k + 1], system.step(t.states[:, k], t.percepts[:, k]))
    # the first percepts are the CNN's on the rendered images of the start states
    scene, pipe = load_scene("gem"), _model({"system": "gem", "weights": None})
    images = np.stack([scene.render(x, env, trajectory_seed(3, 0, r)) for r, x in enumerate(x0)])
    z, flags = pipe.perceive(images)
    ok = flags == 0
    assert np.allclose(t.percepts[ok, 0], z[ok]) and (t.flagged[:, 0] == ~ok).all()
    # a rough lane estimate: d within 0.5 m of -y
    assert (np.abs(t.percepts[ok, 0, 0] + x0[ok, 1]) < 0.5).all()
    assert timing["steps"] == 6 and timing["steps_per_second"] > 0


def test_real_loop_runs_a_model_given_as_spec(gem_doc, tmp_path, capsys):
    """``--model``: a Python adapter drives the loop, and a broken one stops it in one line."""
    pytest.importorskip("pybullet")
    from explorer.cli import main
    from explorer.closedloop.real import real_loop

    adapter = tmp_path / "straight.py"
    adapter.write_text("import numpy as np\n\n\ndef make():\n"
                       "    return lambda images: np.zeros((len(images), 2))\n")
    system, balls = get_system("gem"), Balls.from_abstraction(gem_doc)
    x0 = np.array([[0.0, 0.4, 0.05]])
    t, _ = real_loop(system, balls, x0, ["road=2lane,light=day"], 2, seed=1,
                     model=f"{adapter}:make")
    assert (t.percepts == 0).all()  # (0, 0) every step: the adapter's percepts
    assert np.allclose(t.states[:, 1], system.step(x0, np.zeros((1, 2))))
    bad = tmp_path / "bad.py"
    bad.write_text("def make():\n    return lambda images: [[0.0, 0.0, 0.0]] * len(images)\n")
    abstraction = tmp_path / "a.json"
    abstraction.write_text(json.dumps(gem_doc))
    status = main(["loop", str(abstraction), "--out", str(tmp_path / "o"), "--quiet",
                   "--modes", "real", "--real-cells", "1", "--steps", "2",
                   "--model", f"{bad}:make"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and err.startswith("explorer loop: error:") and "shape (6, 3)" in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("argv,message", [
    (["--modes", "real,bogus"], "unknown mode(s) bogus"),
    (["--steps", "0"], "--steps must be at least 1"),
    (["--samples", "0", "--modes", "random"], "--samples must be at least 1"),
    (["--env", "road=9lane"], "unknown value road='9lane'"),
    (["--jobs", "0"], "--jobs must be at least 1"),
])
def test_cli_bad_input_is_a_clear_error(gem_file, tmp_path, capsys, argv, message):
    from explorer.cli import main

    status = main(["loop", str(gem_file), "--out", str(tmp_path / "o"), "--quiet", *argv])
    err = capsys.readouterr().err
    assert status == 2 and "explorer loop: error:" in err and message in err, err
    assert not (tmp_path / "o").exists()


def test_cli_missing_abstraction(tmp_path, capsys):
    from explorer.cli import main

    status = main(["loop", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2 and "no abstraction file at" in err


def test_loop_notes_a_model_other_than_the_abstractions(tmp_path, capsys):
    from explorer.closedloop.runner import LoopConfig, _note_other_model
    from explorer.perception.models import resolve

    adapter = tmp_path / "mine.py"
    adapter.write_text("def make():\n    return None\n")
    document = {"perception": resolve("gem", f"{adapter}:make").record()}
    _note_other_model(document, "gem", LoopConfig(model=f"{adapter}:make"))
    assert capsys.readouterr().err == ""
    _note_other_model(document, "gem", LoopConfig())
    err = capsys.readouterr().err
    assert "fitted to percepts of the python model" in err and "shipped model lanenet" in err
