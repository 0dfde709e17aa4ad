"""The operating envelope: anytime-valid decisions per (cell, environment), the map's error
rule, ``explorer envelope --pool`` on samples of known precision, resuming, bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from explorer.abstraction.model import write_abstraction
from explorer.cli import main as cli_main
from explorer.envelope import EnvelopeConfig, run_envelope
from explorer.envelope.sequential import (
    confidence_sequence,
    log_e_imprecise,
    log_e_precise,
    rejections,
    wilson_decisions,
)
from explorer.envelope.study import _State
from explorer.errors import ExplorerError
from explorer.samples import Samples, write_samples
from explorer.systems import get_system, system_record

TAU, ALPHA = 0.9, 0.05
THETA = 0.5235987755982988
# the precision of each cell of a 2x3 agbot grid (None: no certified ball)
PRECISION = {(0, 0): 1.0, (0, 1): 0.6, (0, 2): None, (1, 0): 0.97, (1, 1): 0.9, (1, 2): 0.75}
ENVS = ("field=a", "field=b")
Y_EDGES, T_EDGES = np.linspace(-0.228, 0.228, 3), np.linspace(-THETA, THETA, 4)


# ------------------------------------------------------------------ the statistics
def streams(p: float, runs: int, length: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(inside so far, images so far) after every image of ``runs`` Bernoulli(p) streams."""
    inside = np.cumsum(np.random.default_rng(seed).random((runs, length)) < p, axis=1)
    return inside, np.broadcast_to(np.arange(1, length + 1), inside.shape)


@pytest.mark.parametrize("p", [TAU, TAU - 0.03])
def test_checked_after_every_image_the_e_processes_keep_their_level(p):
    """At precision tau (and just below it), checked after each of 300 images, the
    e-process decides "precise" wrongly in at most alpha of 1000 streams; a Wilson
    interval re-checked the same way decides wrongly far more often."""
    s, n = streams(p, 1000, 300, seed=1)
    wrong_precise = (log_e_precise(s, n, TAU).max(axis=1) >= np.log(1 / ALPHA)).mean()
    assert wrong_precise <= ALPHA
    wilson_precise, wilson_imprecise = wilson_decisions(s, n, TAU, ALPHA)
    if p == TAU:  # both answers are wrong at tau itself
        wrong_imprecise = (log_e_imprecise(s, n, TAU).max(axis=1) >= np.log(1 / ALPHA)).mean()
        assert wrong_imprecise <= ALPHA
        assert (wilson_precise | wilson_imprecise).any(axis=1).mean() > 5 * ALPHA
    else:
        assert wilson_precise.any(axis=1).mean() > 2 * wrong_precise


def test_the_confidence_sequence_covers_at_every_image_and_decides_clear_streams():
    s, n = streams(TAU, 500, 300, seed=2)
    lower, upper = confidence_sequence(s, n, ALPHA)
    assert ((lower > TAU) | (upper < TAU)).any(axis=1).mean() <= ALPHA
    assert np.all(lower <= s / n) and np.all(s / n <= upper)
    lower, upper = confidence_sequence(np.array([0, 100]), np.array([0, 100]), ALPHA)
    assert (lower[0], upper[0]) == (0.0, 1.0) and upper[1] == 1.0 and 0.9 < lower[1] < 0.95
    # all 100 images inside: strong evidence for "precise", none for "imprecise"
    assert log_e_precise(100, 100, TAU) > np.log(1000) and log_e_imprecise(100, 100, TAU) < 0
    assert log_e_precise(0, 0, TAU) == pytest.approx(0.0)


def test_the_map_rules_reject_as_stated():
    """e-BH: the largest k with e_(k) >= K / (alpha k); Holm: step down on 1/e;
    Bonferroni: e >= K / alpha."""
    e = np.log([400.0, 150.0, 40.0, 30.0, 1.0])
    assert rejections(e, ALPHA, "ebh").tolist() == [True, True, True, True, False]
    assert rejections(e, ALPHA, "holm").tolist() == [True, True, False, False, False]
    assert rejections(e, ALPHA, "bonferroni").tolist() == [True, True, False, False, False]
    e = np.log([400.0, 90.0, 1.0, 1.0, 1.0])
    assert rejections(e, ALPHA, "holm").sum() == 2 and rejections(e, ALPHA, "bonferroni").sum() == 1


# ------------------------------------------------------------------ a pool of known precision
def abstraction_document(balls: bool = True) -> dict:
    """A 2x3 agbot abstraction with identity centres and radius 0.1 where PRECISION has a
    number."""
    cells = []
    for (i, j), p in PRECISION.items():
        radius = 0.1 if balls and p is not None else None
        entry = {"index": [i, j], "bounds": {"y": [Y_EDGES[i], Y_EDGES[i + 1]],
                                             "theta": [T_EDGES[j], T_EDGES[j + 1]]},
                 "A": [[1.0, 0.0], [0.0, 1.0]], "b": [0.0, 0.0], "n_train": 100,
                 "r2": [0.9, 0.9], "radius": radius, "radius_estimate": radius,
                 "branches": {}, "certificate": None, "precision": {}}
        if radius is None:
            entry["reason"] = "test"
        cells.append(entry)
    return {"schema": "explorer.abstraction/1", "system": "agbot",
            "system_record": system_record(get_system("agbot")), "constants": {"v": 1.0},
            "invariant": "V1", "norm": "l2",
            "partition": {"axes": ["y", "theta"],
                          "domain": {"y": [-0.228, 0.228], "theta": [-THETA, THETA]},
                          "shape": [2, 3], "name": "2x3"},
            "percept_domain": {"d": [-5.0, 5.0], "psi": [-1.5707963267948966,
                                                         1.5707963267948966]},
            "cells": cells, "precision": {}}


def pool_samples(per_pair: int = 400, seed: int = 1) -> Samples:
    """Test rows per cell and environment; a percept is inside its ball (offset 0) with the
    cell's precision, else 0.5 away (the radius is 0.1)."""
    rng = np.random.default_rng(seed)
    parts = []
    for (i, j), p in PRECISION.items():
        for env in ENVS:
            y = rng.uniform(Y_EDGES[i], Y_EDGES[i + 1] - 1e-9, per_pair)
            theta = rng.uniform(T_EDGES[j], T_EDGES[j + 1] - 1e-9, per_pair)
            inside = rng.random(per_pair) < (p or 0.0)
            parts.append((y, theta, [env] * per_pair, [f"{i}_{j}"] * per_pair, inside))
    y, theta, env, cell, inside = (np.concatenate(c) for c in zip(*parts))
    return Samples.from_columns(split="test", cell=cell, x=np.zeros(y.size), y=y, theta=theta,
                                env=env, d_true=-y, psi_true=-theta,
                                d=-y + np.where(inside, 0.0, 0.5), psi=-theta,
                                seed=np.arange(y.size))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("envelope")
    write_abstraction(folder / "abstraction.json", abstraction_document())
    write_samples(folder / "pool", pool_samples(),
                  {"system": "agbot", "system_record": system_record(get_system("agbot"))})
    return folder


def by_pair(document: dict) -> dict:
    return {(row["cell"], row["environment"]): row for row in document["pairs"]}


def test_pool_decisions_agree_with_the_known_precision(study, tmp_path):
    result = run_envelope(study / "abstraction.json", study / "pool", tmp_path / "out",
                          EnvelopeConfig(batch=20), progress=False)
    assert result.complete
    rows = by_pair(result.document)
    expected = {1.0: "precise", 0.97: "precise", 0.6: "imprecise", 0.75: "imprecise",
                0.9: "undecided", None: "no ball"}
    for (i, j), p in PRECISION.items():
        for env in ENVS:
            row = rows[(f"{i},{j}", env)]
            assert row["decision"] == expected[p], (i, j, env, row)
            assert row["pool_images"] == 400 and 0 <= row["inside"] <= row["images"]
            if p is None:  # nothing drawn where there is no ball
                assert row["images"] == 0 and row["lower"] is None
            elif p == TAU:  # at tau the budget is spent
                assert row["images"] == 300
            else:
                assert row["images"] < 300 and row["lower"] <= row["inside"] / row["images"]
    assert rows[("0,0", "field=a")]["inside"] == rows[("0,0", "field=a")]["images"] <= 100
    assert rows[("0,1", "field=a")]["images"] <= 50  # 60 %: clear after a few images
    totals = result.document["totals"]
    assert totals["images"] == sum(r["images"] for r in rows.values()) < totals["pool_images"]
    assert result.document["comparison"] == {
        "fixed_decided": 8, "adaptive_decided": 8, "both_decided": 8, "agree": 8,
        "contradict": 0, "images": totals["images"], "fixed_images": 4800}
    # the pool's share inside agrees with the known precision (what the table was built of)
    assert rows[("1,2", "field=b")]["pool_inside"] / 400 == pytest.approx(0.75, abs=0.06)
    # a budget of 30 leaves the slow ones undecided and spends at most 30 per pair
    small = run_envelope(study / "abstraction.json", study / "pool", tmp_path / "small",
                         EnvelopeConfig(budget=30, batch=20), progress=False).document
    assert max(r["images"] for r in small["pairs"]) == 30
    assert small["fewest_images_precise"] == {"any_test": 29, "any_e_process": 36,
                                              "this_map": 51}
    assert by_pair(small)[("1,0", "field=b")]["decision"] == "undecided"


def test_the_fewest_images_of_a_precise_decision():
    """No valid test decides "precise" at tau 0.9, alpha 0.05 before 29 images (0.9^29 <=
    0.05 < 0.9^28), no e-process reaches e-BH's lowest threshold 2/alpha = 40 before 36;
    the shipped one, never above that bound, reaches it at 51; the family-wise rules need
    more."""
    from explorer.envelope.sequential import budget_note, fewest_images_precise

    fewest = fewest_images_precise(0.9, 0.05)
    assert fewest == {"any_test": 29, "any_e_process": 36, "this_map": 51}
    assert 0.9**29 <= 0.05 < 0.9**28 and 0.9**-36 >= 40 > 0.9**-35
    n = np.arange(1, 301, dtype=float)
    log_e = log_e_precise(n, n, 0.9)
    assert np.all(log_e <= -n * np.log(0.9) + 1e-9)  # E <= 1 / P(all inside | p = tau)
    assert log_e[49] < np.log(40) <= log_e[50]
    assert fewest_images_precise(0.9, 0.05, "bonferroni", 200)["this_map"] == 101
    assert fewest_images_precise(0.9, 0.05, "holm", 200)["this_map"] > 51
    assert budget_note(300, 0.9, 0.05, "ebh", 200) is None
    assert "after 51 images" in budget_note(10, 0.9, 0.05, "ebh", 200)


def test_the_command_writes_json_csv_and_one_map_per_environment(study, tmp_path, capsys):
    out = tmp_path / "cli"
    assert cli_main(["envelope", str(study / "abstraction.json"), "--pool", str(study / "pool"),
                     "--out", str(out), "--batch", "50", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "4 precise, 4 imprecise, 2 undecided, 2 without a ball of 12" in printed
    document = json.loads((out / "envelope.json").read_text())
    with open(out / "envelope.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 12 and table[0]["cell"] == "0,0"
    assert {k: table[0][k] for k in ("environment", "decision")} == {
        "environment": "field=a", "decision": "precise"}
    assert [r["images"] for r in table] == [str(r["images"]) for r in document["pairs"]]
    assert document["abstraction"]["hash"].startswith("sha256:")
    pictures = sorted(p.name for p in out.glob("*.png"))
    assert pictures == ["envelope_0_field_a.png", "envelope_1_field_b.png",
                        "envelope_worst.png"]
    assert (out / pictures[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_killed_run_resumes_to_the_same_decisions(study, tmp_path, monkeypatch):
    config = EnvelopeConfig(batch=25)
    whole = run_envelope(study / "abstraction.json", study / "pool", tmp_path / "whole", config,
                         progress=False).document
    # stopped by a batch limit, twice, then finished
    part = tmp_path / "part"
    for _ in range(2):
        stopped = run_envelope(study / "abstraction.json", study / "pool", part, config,
                               max_batches=7, progress=False)
        assert not stopped.complete and not (part / "envelope.json").exists()
    assert run_envelope(study / "abstraction.json", study / "pool", part, config,
                        progress=False).document == whole
    # killed by an exception in the middle of writing its state
    killed, saves, save = tmp_path / "killed", [], _State.save

    def dying_save(self):
        saves.append(1)
        if len(saves) == 12:
            raise KeyboardInterrupt
        save(self)

    monkeypatch.setattr(_State, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        run_envelope(study / "abstraction.json", study / "pool", killed, config, progress=False)
    monkeypatch.setattr(_State, "save", save)
    assert json.loads((killed / "state.json").read_text())["rounds"] == 11
    assert run_envelope(study / "abstraction.json", study / "pool", killed, config,
                        progress=False).document == whole
    # a folder of other settings is refused
    with pytest.raises(ExplorerError, match="other settings"):
        run_envelope(study / "abstraction.json", study / "pool", killed,
                     EnvelopeConfig(batch=25, tau=0.8), progress=False)


@pytest.mark.parametrize("options, message", [
    (["--tau", "1.5"], "bad tau 1.5"), (["--tau", "0"], "bad tau 0"),
    (["--alpha", "0"], "bad alpha 0"), (["--alpha", "1"], "bad alpha 1"),
    (["--budget", "0"], "bad budget 0"), (["--batch", "0"], "bad batch 0"),
    (["--seed", "-1"], "bad seed -1"), (["--split", "valid"], "unknown split 'valid'"),
])
def test_bad_settings_are_one_line_errors(study, tmp_path, capsys, options, message):
    assert cli_main(["envelope", str(study / "abstraction.json"), "--pool", str(study / "pool"),
                     "--out", str(tmp_path / "out"), *options]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_bad_inputs_are_one_line_errors(study, tmp_path, capsys):
    write_abstraction(tmp_path / "no_balls.json", abstraction_document(balls=False))
    other = dict(system_record(get_system("agbot")), hash="0" * 64)
    write_samples(tmp_path / "changed", pool_samples(20), {"system": "agbot",
                                                           "system_record": other})
    write_samples(tmp_path / "gem", pool_samples(20),
                  {"system": "gem", "system_record": system_record(get_system("gem"))})
    cases = [(tmp_path / "no_balls.json", study / "pool", "no cell with a certified ball"),
             (study / "abstraction.json", tmp_path / "changed", "system definition"),
             (study / "abstraction.json", tmp_path / "gem", "of system 'gem'")]
    for abstraction, pool, message in cases:
        assert cli_main(["envelope", str(abstraction), "--pool", str(pool),
                         "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


# ------------------------------------------------------------------ without a pool: rendering
def one_cell_off_by_a_metre(tmp_path) -> Path:
    """``tmp_path/abstraction.json``: one AgBot cell near the row centre; returns the file of
    a model (``FILE:make``) whose percept is always 1 m off, outside every ball."""
    document = abstraction_document()
    box = {"y": [-0.05, 0.05], "theta": [-0.05, 0.05]}
    document["partition"].update(shape=[1, 1], name="1x1", domain=box)
    document["cells"] = [dict(document["cells"][0], index=[0, 0], bounds=box)]
    write_abstraction(tmp_path / "abstraction.json", document)
    model = tmp_path / "off.py"
    model.write_text("import numpy as np\n\n\ndef make():\n    return lambda images: "
                     "(np.tile([1.0, 0.0], (len(images), 1)), np.zeros(len(images), np.int32))\n")
    return model


def test_without_a_pool_it_renders_where_needed_and_resumes(tmp_path, capsys):
    """A 1x1 AgBot cell near the row centre and a model whose percept is always 1 m off:
    every image is outside the ball, so 'imprecise' after 4 rendered images; a run stopped
    after one round resumes without rendering anything twice, and gives the same rows as an
    uninterrupted run."""
    from explorer.envelope.render import image_seed
    from explorer.samples import read_samples

    model = one_cell_off_by_a_metre(tmp_path)
    args = ["envelope", str(tmp_path / "abstraction.json"), "--env", "field=baby",
            "--model", f"{model}:make", "--budget", "10", "--batch", "2", "--quiet"]
    assert cli_main([*args, "--out", str(tmp_path / "a"), "--max-batches", "1"]) == 0
    assert "run the same command again" in capsys.readouterr().out
    assert len(read_samples(tmp_path / "a" / "rendered")[0]) == 2
    assert cli_main([*args, "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    assert "1 imprecise" in printed and "4 images rendered" in printed
    rows, manifest = read_samples(tmp_path / "a" / "rendered")
    assert rows.seed.tolist() == [image_seed(0, "field=baby", (0, 0), k) for k in range(4)]
    assert set(rows.env.tolist()) == {"field=baby"} and np.all(np.abs(rows.y) <= 0.05)
    assert cli_main([*args, "--out", str(tmp_path / "b")]) == 0
    assert read_samples(tmp_path / "b" / "rendered")[1]["content_hash"] == manifest["content_hash"]
    row = json.loads((tmp_path / "a" / "envelope.json").read_text())["pairs"][0]
    assert (row["decision"], row["images"], row["inside"], row["fixed_decision"]) == (
        "imprecise", 4, 0, None)
    assert cli_main([*args, "--out", str(tmp_path / "c"), "--pool", str(tmp_path / "a" /
                                                                        "rendered")]) == 2
    assert "with --pool nothing is" in capsys.readouterr().err


def test_images_of_another_envelope_are_reused_not_rendered(tmp_path, capsys, monkeypatch):
    """An envelope over field=baby given the rendered folder of one over field=baby and
    field=adult (same system, model and seed) takes its field=baby rows, renders nothing,
    and decides the same; a folder of another seed is refused."""
    from explorer.envelope.render import RenderSource
    from explorer.samples import read_samples

    model = one_cell_off_by_a_metre(tmp_path)
    run_envelope(tmp_path / "abstraction.json",
                 RenderSource({"field": ["baby", "adult"]}, model=f"{model}:make"),
                 tmp_path / "both", EnvelopeConfig(budget=10, batch=2), progress=False)
    both, _ = read_samples(tmp_path / "both" / "rendered")
    assert set(both.env.tolist()) == {"field=baby", "field=adult"}

    rendered = []
    render = RenderSource._render_and_perceive

    def counted(self, states, envs, seeds):
        rendered.extend(seeds.tolist())
        return render(self, states, envs, seeds)

    monkeypatch.setattr(RenderSource, "_render_and_perceive", counted)
    source = RenderSource("field=baby", model=f"{model}:make",
                          reuse=(tmp_path / "both" / "rendered",))
    result = run_envelope(tmp_path / "abstraction.json", source, tmp_path / "baby",
                          EnvelopeConfig(budget=10, batch=2), progress=False)
    rows, manifest = read_samples(tmp_path / "baby" / "rendered")
    baby = both.take(np.flatnonzero(both.env == "field=baby"))
    held = len(baby)
    assert 0 < held and rows.seed.tolist()[:held] == baby.seed.tolist()
    assert np.array_equal(rows.d[:held], baby.d)  # the reused percepts, not new ones
    assert rendered == rows.seed.tolist()[held:]  # only the images the folder lacked
    assert manifest["reused"]["rows"] == held
    assert result.document["pairs"][0]["decision"] == "imprecise"
    other = RenderSource("field=baby", model=f"{model}:make",
                         reuse=(tmp_path / "both" / "rendered",))
    with pytest.raises(ExplorerError, match="another system, model, seed"):
        run_envelope(tmp_path / "abstraction.json", other, tmp_path / "seed1",
                     EnvelopeConfig(budget=10, batch=2, seed=1), progress=False)


def test_a_sublevel_form_renders_only_states_of_inv(tmp_path, capsys):
    """The same 1x1 cell under V1's sublevel form at a level that leaves about half of it
    in Inv_c: every rendered state lies in Inv_c (each one counts towards precision), draws
    outside it give way to the next redraw's seed, and every row re-draws from its seed."""
    from explorer.abstraction.invariant_form import make_form
    from explorer.abstraction.model import Abstraction
    from explorer.data import draw_sample
    from explorer.envelope.render import image_seed, pair_image
    from explorer.samples import read_samples
    from explorer.scene import load_spec
    from explorer.systems import require_scene

    agbot = get_system("agbot")
    form = make_form(agbot, "V1", "sublevel", 0.0255)
    document = abstraction_document()
    box = {"y": [-0.05, 0.05], "theta": [-0.05, 0.05]}
    document["partition"].update(shape=[1, 1], name="1x1", domain=box)
    document["cells"] = [dict(document["cells"][0], index=[0, 0], bounds=box)]
    document["invariant_form"] = form.to_json()
    write_abstraction(tmp_path / "abstraction.json", document)
    model = tmp_path / "off.py"
    model.write_text("import numpy as np\n\n\ndef make():\n    return lambda images: "
                     "(np.tile([1.0, 0.0], (len(images), 1)), np.zeros(len(images), np.int32))\n")
    assert cli_main(["envelope", str(tmp_path / "abstraction.json"), "--env", "field=baby",
                     "--model", f"{model}:make", "--budget", "10", "--batch", "2", "--quiet",
                     "--out", str(tmp_path / "a")]) == 0, capsys.readouterr().err
    rows, _ = read_samples(tmp_path / "a" / "rendered")
    states = np.stack([rows.x, rows.y, rows.theta], axis=-1)
    assert len(rows) == 4 and form.contains(agbot, "V1", states).all()
    first_draws = [image_seed(0, "field=baby", (0, 0), k) for k in range(4)]
    assert rows.seed.tolist() != first_draws  # some first draws fell outside Inv_c
    cell = Abstraction.read(tmp_path / "abstraction.json").partition().cells[0]
    space = load_spec(require_scene(agbot, "the test")).space.restrict("field=baby")
    for row_seed, state in zip(rows.seed.tolist(), states, strict=True):
        assert np.allclose(draw_sample(row_seed, cell, agbot.x_range, space)[:3], state)
    with pytest.raises(ExplorerError, match=r"cell 0_0: no state of the invariant set in 1000"):
        pair_image(0, "field=baby", cell, 0, agbot.x_range, space,
                   lambda states: np.zeros(len(states), bool))
