"""Comparing CBMC encodings on the same cells (``benchmarks/bench_cbmc.py --compare``): the
candidate's options and sub-boxes, and a run of both encodings on one AgBot cell whose
verdicts follow the radius (0.7x certified: VERIFIED; 3x that: FAILED, replayed as real)."""

from __future__ import annotations

import importlib.util
import itertools
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_cbmc.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_cbmc", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_candidate_options_parse_as_harness_fields():
    bench = _bench()
    assert bench._parse_changes(["max_degree=2", "tolerance=1e-4", "mode=contract"]) == {
        "max_degree": 2, "tolerance": 1e-4, "mode": "contract"}
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        bench._parse_changes(["no_such_field=3"])
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        bench._parse_changes(["max_degree"])


@pytest.mark.parametrize("levels", [0, 1, 2])
def test_sub_boxes_cover_the_cell_exactly(levels):
    bench = _bench()
    bounds = {"y": [-0.3, 0.3], "theta": [0.1, 0.2]}
    boxes = bench._sub_boxes(bounds, levels)
    assert len(boxes) == 4**levels
    area = sum((b["y"][1] - b["y"][0]) * (b["theta"][1] - b["theta"][0]) for b in boxes)
    assert area == pytest.approx(0.6 * 0.1)
    for box in boxes:
        assert bounds["y"][0] <= box["y"][0] < box["y"][1] <= bounds["y"][1]
        assert bounds["theta"][0] <= box["theta"][0] < box["theta"][1] <= bounds["theta"][1]
    corners = {(b["y"][0], b["theta"][0]) for b in boxes}
    assert len(corners) == len(boxes)  # no two sub-boxes alike


def test_cell_verdict_is_the_conjunction_of_its_runs():
    bench = _bench()
    verified = {"result": "VERIFIED", "seconds": 1.0, "cpu_seconds": 1.0}
    failed = {"result": "FAILED", "seconds": 2.0, "cpu_seconds": 2.0, "property": "invariant",
              "counterexample": {"replay": "real"}}
    assert bench._cell_record([verified, verified])["result"] == "VERIFIED"
    record = bench._cell_record([verified, failed])
    assert (record["result"], record["property"], record["replay"]) == (
        "FAILED", "invariant", "real")
    assert record["seconds"] == 3.0 and record["runs"] == 2
    timed_out = {"result": "TIMEOUT", "seconds": 5.0, "cpu_seconds": None}
    record = bench._cell_record([verified, timed_out])
    assert record["result"] == "TIMEOUT" and record["cpu_seconds"] is None


def test_candidate_bool_options_parse_as_bools():
    bench = _bench()
    assert bench._parse_changes(["lemmas=true"]) == {"lemmas": True}
    assert bench._parse_changes(["lemmas=False"]) == {"lemmas": False}
    with pytest.raises(SystemExit, match="true or false"):
        bench._parse_changes(["lemmas=maybe"])


@pytest.mark.parametrize("quantity", ["y", "theta", "V1"])
def test_pieces_cover_every_state_of_the_cell(quantity):
    from explorer.systems import get_system
    from explorer.verify._pieces import split_pieces

    bounds = {"y": [-1.2, -0.9], "theta": [-0.26, -0.21]}
    pieces = split_pieces(get_system("gem"), quantity, "V1", bounds, 3)
    assert [p.index for p in pieces] == [0, 1, 2] and {p.count for p in pieces} == {3}
    assert pieces[0].lo is None and pieces[-1].hi is None  # open ends: nothing left out
    for before, after in itertools.pairwise(pieces):
        assert after.lo == before.hi
    if quantity in bounds:  # the cuts lie inside the cell's range of the quantity
        assert bounds[quantity][0] < pieces[1].lo < pieces[1].hi < bounds[quantity][1]


def test_pieces_with_a_gap_or_a_closed_end_are_refused():
    from explorer.errors import ExplorerError
    from explorer.verify._pieces import Piece, check_cover

    with pytest.raises(ExplorerError, match="gap"):
        check_cover([Piece("y", None, 0.1, 0, 2), Piece("y", 0.2, None, 1, 2)])
    with pytest.raises(ExplorerError, match="open"):
        check_cover([Piece("y", -1.0, 0.1, 0, 2), Piece("y", 0.1, None, 1, 2)])
    with pytest.raises(ExplorerError, match="same quantity"):
        check_cover([Piece("y", None, 0.1, 0, 2), Piece("theta", 0.1, None, 1, 2)])


@pytest.mark.parametrize("comparison", ["rounded", "increment"])
def test_a_piece_and_lemmas_only_add_assumptions_to_the_harness(comparison):
    """The piece's interval and the lemmas are assumptions (a lemma right after the assertion
    of the same range); the program, the assertions and their order stay today's."""
    import re

    from explorer.systems import get_system
    from explorer.verify._harness import HarnessOptions, build_harness
    from explorer.verify._pieces import split_pieces

    system = get_system("gem")
    bounds = {"y": [-1.2, -0.9], "theta": [-0.26, -0.21]}
    kw = {"invariant": "V1", "norm": "l2", "bounds": bounds, "A": [[1, 0], [0, 1]],
          "b": [0, 0], "radius": 0.1}
    today = build_harness(system, options=HarnessOptions(comparison=comparison), **kw).source
    piece = split_pieces(system, "V1", "V1", bounds, 2)[1]
    new = build_harness(system, options=HarnessOptions(lemmas=True, comparison=comparison),
                        piece=piece, **kw).source

    def asserts(text):
        return re.findall(r"__CPROVER_assert\((.*)\);", text)

    assert len(asserts(new)) == len(asserts(today))
    if comparison == "rounded":  # V(now) is computed once, for the piece and the assertion
        invariant = ('gem_V1(next_truth[0], next_truth[1]) <= piece_v_now, '
                     '"invariant: V1(next) <= V1(now)"')
        assert asserts(new)[-2:] == [invariant, asserts(today)[-1]]
    else:
        assert asserts(new)[-3:] == asserts(today)[-3:]
    ranges = re.findall(r"__CPROVER_assert\((x >= .*), \"encoding", new)
    assert ranges and all(f"__CPROVER_assume({r});" in new for r in ranges)
    assert "piece_v_now >= " in new and "piece_v_now <= " not in new
    assert "+lemmas" in new and "+lemmas" not in today


@pytest.mark.cbmc
@pytest.mark.parametrize("scale, expected, candidate, runs", [
    (1.0, "VERIFIED", ["--new", "lemmas=true", "--new-pieces", "V1:2"], 2),
    (3.0, "FAILED", ["--new", "max_degree=2", "lemmas=true", "--new-split", "1"], 4),
])
def test_compare_runs_both_encodings_on_the_same_cell(tmp_path, capsys, scale, expected,
                                                       candidate, runs):
    from explorer.errors import MissingToolError
    from explorer.partition import uniform_grid
    from explorer.systems import get_system
    from explorer.verify import _cbmc
    from explorer.verify._synthetic import certified_radius, synthetic_abstraction

    try:
        _cbmc.cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))
    cell = uniform_grid(get_system("agbot").domain, "10x10").cell((2, 2))
    bounds = {a: [float(v) for v in cell.bounds[a]] for a in ("y", "theta")}
    radius = certified_radius("agbot", "V1", "l2", bounds)
    assert isinstance(radius, float) and radius > 0.01
    doc = synthetic_abstraction("agbot", "10x10", cells=[(2, 2)],
                                radii={(2, 2): 0.7 * radius * scale})
    path = tmp_path / "agbot.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    code = _bench().main(["--abstraction", str(path), "--compare", *candidate,
                          "--jobs", "1", "--timeout", "240", "--out", str(out)])
    assert code == 0
    result = json.loads((out / "bench-cbmc-compare-agbot-10x10.json").read_text())
    (row,) = result["cells"]
    assert row["key"] == doc["cells"][0]["key"]
    assert row["today"]["result"] == expected, row
    assert row["new"]["result"] == expected, row
    assert row["today"]["runs"] == 1 and row["new"]["runs"] == runs
    if expected == "FAILED":
        assert row["today"]["property"] == "invariant" and row["today"]["replay"] == "real"
        assert row["new"]["property"] == "invariant" and row["new"]["replay"] == "real"
        assert result["summary"]["new"]["split_levels"] == 1
    else:
        assert result["summary"]["new"]["pieces"] == candidate[-1]
    assert "today" in capsys.readouterr().out


def _fake_solver(tmp_path, name, version="9.9.9"):
    path = tmp_path / name
    path.write_text(f"#!/bin/sh\necho {version}\n")
    path.chmod(0o755)
    return path


def test_auto_picks_cadical_for_fixed_point_and_kissat_for_double(tmp_path, monkeypatch):
    from explorer.verify import _cbmc

    cadical = _fake_solver(tmp_path, "cadical", "1.7.3")
    kissat = _fake_solver(tmp_path, "kissat", "4.0.2")
    monkeypatch.setitem(_cbmc.EXTERNAL, "cadical", lambda: cadical)
    monkeypatch.setitem(_cbmc.EXTERNAL, "kissat", lambda: kissat)
    fixed = _cbmc.backend("auto", "fixed")
    assert (fixed.name, fixed.version) == ("cadical-unsat", "1.7.3")
    plain = _cbmc.backend("cadical", "fixed")
    assert plain.options == ("--external-sat-solver", str(cadical))
    assert _cbmc.backend("auto", "double").name == "kissat"
    assert _cbmc.backend("minisat", "fixed").options == ()


def test_cadical_unsat_preset_runs_cadical_with_its_option(tmp_path, monkeypatch):
    """CBMC takes one program name for --external-sat-solver: the preset's script runs the
    installed CaDiCaL with --unsat before the CNF file CBMC passes."""
    import subprocess

    from explorer.verify import _cbmc

    cadical = tmp_path / "cadical"
    cadical.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo 1.7.3; '
                       'else echo "args: $*"; fi\n')
    cadical.chmod(0o755)
    monkeypatch.setitem(_cbmc.EXTERNAL, "cadical", lambda: cadical)
    preset = _cbmc.backend("cadical-unsat", "fixed")
    flag, script = preset.options
    assert flag == "--external-sat-solver" and script != str(cadical)
    done = subprocess.run([script, "formula.cnf"], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "args: --unsat formula.cnf"
    assert _cbmc.backend("cadical-unsat", "fixed").options == preset.options  # written once


def test_missing_cadical_falls_back_to_minisat_unless_named(tmp_path, monkeypatch):
    from explorer.errors import MissingToolError
    from explorer.verify import _cbmc

    def missing():
        raise MissingToolError("cadical", fix="scripts/setup.sh", detail="not here")

    monkeypatch.setitem(_cbmc.EXTERNAL, "cadical", missing)
    assert _cbmc.backend("auto", "fixed").name == "minisat"
    for name in ("cadical", "cadical-unsat"):
        with pytest.raises(MissingToolError, match="cadical"):
            _cbmc.backend(name, "fixed")
    broken = tmp_path / "cadical"
    broken.write_text("#!/bin/sh\nexit 3\n")
    broken.chmod(0o755)
    monkeypatch.setitem(_cbmc.EXTERNAL, "cadical", lambda: broken)
    assert _cbmc.backend("auto", "fixed").name == "minisat"
    with pytest.raises(MissingToolError, match="does not run"):
        _cbmc.backend("cadical", "fixed")
    with pytest.raises(ValueError, match="unknown SAT back end"):
        _cbmc.backend("glucose", "fixed")


def _require_cadical():
    from explorer.errors import MissingToolError
    from explorer.verify import _cbmc

    try:
        _cbmc.cbmc_version()
        return _cbmc.backend("cadical", "fixed")
    except MissingToolError as error:
        pytest.skip(str(error))


@pytest.mark.cbmc
def test_cadical_keeps_the_verdicts(tmp_path):
    """Non-vacuity with plain CaDiCaL (``--sat cadical``, no preset): a certified radius
    (0.7x) VERIFIES, 3x that radius FAILS on the invariant (replayed as real), and a
    controller with a planted wrong-sign saturation FAILS. The back end reads the solver's
    answer and model the same way for every system, so an AgBot cell (CBMC decides it in
    seconds) shows it; a GEM box with the default back end is decided in
    tests/test_verify_cbmc.py. Catches a back end that swaps or drops the solver's answer,
    or that runs another solver than the one named."""
    from explorer.partition import uniform_grid
    from explorer.systems import get_system
    from explorer.verify import _cbmc
    from explorer.verify._harness import build_harness
    from explorer.verify._synthetic import certified_radius, synthetic_abstraction
    from explorer.verify._verify import verify_abstraction

    sat = _require_cadical()
    cell = uniform_grid(get_system("agbot").domain, "10x10").cell((2, 2))
    bounds = {a: [float(v) for v in cell.bounds[a]] for a in ("y", "theta")}
    radius = 0.7 * certified_radius("agbot", "V1", "l2", bounds)
    for scale, expected in ((1.0, "VERIFIED"), (3.0, "FAILED")):
        doc = synthetic_abstraction("agbot", "10x10", cells=[(2, 2)],
                                    radii={(2, 2): radius * scale})
        path = tmp_path / f"agbot-{scale}.json"
        path.write_text(json.dumps(doc))
        verify_abstraction(path, timeout=240, sat="cadical", split=0)
        record = json.loads(path.read_text())["cells"][0]["cbmc"]
        assert record["result"] == expected, record
        assert record["encoding"]["backend"].startswith("cadical")
        if expected == "FAILED":
            assert record["property"] == "invariant", record
            assert record["counterexample"]["replay"] == "real", record
    # the upper saturation's sign flipped: +omega_max -> -omega_max
    harness = build_harness(get_system("agbot"), invariant="V1", norm="l2",
                            bounds=bounds, A=[[1.0, 0.0], [0.0, 1.0]], b=[0.0, 0.0],
                            radius=radius)
    correct = "t3 = ((explorer_real)0.5);"
    assert harness.source.count(correct) == 1
    planted = tmp_path / "planted.c"
    planted.write_text(harness.source.replace(correct, "t3 = -((explorer_real)0.5);"))
    outcome = _cbmc.run(planted, timeout=240, sat=sat)
    assert outcome.result == "FAILED", outcome
    assert outcome.failed_description.startswith("invariant")


def test_phase_seconds_reads_cbmc_timers():
    from explorer.verify import _cbmc

    messages = [{"messageText": "Runtime Symex: 0.0952s"}, {"messageText": "converting SSA"},
                {"messageText": "Runtime Convert SSA: 0.25s"},
                {"messageText": "Runtime Solver: 5.5e+01s"}, {"result": []}, "not a message"]
    assert _cbmc.phase_seconds(messages) == {"symex": 0.0952, "convert ssa": 0.25,
                                             "solver": 55.0}
    assert _cbmc.phase_seconds([{"messageText": "Runtime Solver: 1s extra"}]) == {}


@pytest.mark.cbmc
def test_breakdown_sizes_and_times_each_assertion_alone(tmp_path, capsys):
    """``--breakdown`` on one AgBot cell: the run with all assertions and one run per main
    assertion (invariant and the two unsafe bounds), each with its CNF size and timers; an
    assertion alone gives a formula no larger than all of them together."""
    from explorer.partition import uniform_grid
    from explorer.systems import get_system
    from explorer.verify._synthetic import certified_radius, synthetic_abstraction

    _require_cadical()
    cell = uniform_grid(get_system("agbot").domain, "10x10").cell((2, 2))
    bounds = {a: [float(v) for v in cell.bounds[a]] for a in ("y", "theta")}
    radius = 0.7 * certified_radius("agbot", "V1", "l2", bounds)
    doc = synthetic_abstraction("agbot", "10x10", cells=[(2, 2)], radii={(2, 2): radius})
    path = tmp_path / "agbot.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    assert _bench().main(["--abstraction", str(path), "--breakdown", "--timeout", "240",
                          "--out", str(out)]) == 0
    runs = json.loads((out / "bench-cbmc-breakdown-agbot-10x10.json").read_text())["runs"]
    assert [r["property"] for r in runs] == ["all", "invariant", "unsafe", "unsafe"]
    assert all(r["result"] == "VERIFIED" for r in runs), runs
    assert len({r["name"] for r in runs}) == 4 and runs[0]["name"] is None
    every = runs[0]
    for run in runs:
        assert 0 < run["variables"] <= every["variables"]
        assert 0 < run["clauses"] <= every["clauses"]
        assert run["solver_seconds"] is not None and run["build_seconds"] > 0
    assert "invariant" in capsys.readouterr().out
