"""explorer.verify without CBMC: encodings' error bounds, harness text, trace parsing, replay,
the missing-tool error."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from explorer import tools
from explorer.errors import SETUP_COMMAND, MissingToolError
from explorer.partition import uniform_grid
from explorer.systems import get_system
from explorer.verify import _cbmc, _encoding, _replay
from explorer.verify._harness import HarnessOptions, build_harness, to_fixed_point
from explorer.verify._synthetic import PERCEPT_DOMAIN

NUMPY = {"sin": np.sin, "cos": np.cos, "atan": np.arctan}
BITS = _encoding.FIXED_FRACTION


def _fixed_horner(approx: _encoding.Approximation, x: np.ndarray, bits: int) -> np.ndarray:
    """The fixed-point evaluation with the worst rounding per product (one ulp off)."""
    q = 2.0**-bits
    h = x - approx.centre
    out = np.full_like(x, approx.coefficients[-1])
    for c in reversed(approx.coefficients[:-1]):
        product = out * h
        # CBMC may round either way: take the grid neighbour farther from the exact product
        down, up = np.floor(product / q) * q, np.ceil(product / q) * q
        out = np.where(np.abs(down - product) > np.abs(up - product), down, up) + c
    return out


@pytest.mark.parametrize("function", ["sin", "cos", "atan"])
@pytest.mark.parametrize("precision", ["double", "float", "fixed"])
def test_encoding_bound_holds_densely(function, precision):
    rng = np.random.default_rng(3)
    for _ in range(5):
        centre, width = rng.uniform(-0.8, 0.8), rng.uniform(0.01, 0.9)
        lo, hi = centre - width / 2, centre + width / 2
        if precision == "fixed":
            lo = float(_encoding.grid(lo, BITS, "down"))
            hi = float(_encoding.grid(hi, BITS, "up"))
        approx = _encoding.approximate(function, lo, hi, precision=precision, tolerance=1e-4,
                                       max_degree=4)
        x = np.linspace(lo, hi, 20001)
        if precision == "fixed":
            x = np.unique(_encoding.grid(x, BITS))
            x = x[(x >= lo) & (x <= hi)]
            value = _fixed_horner(approx, x, BITS)
        elif precision == "float":
            h = (x - approx.centre).astype(np.float32)
            value = np.full_like(h, np.float32(approx.coefficients[-1]))
            for c in reversed(approx.coefficients[:-1]):
                value = (value * h + np.float32(c)).astype(np.float32)
            value = value.astype(float)
        else:
            value = approx.evaluate(x)
        error = np.max(np.abs(NUMPY[function](x) - value))
        assert error <= approx.error, (function, precision, lo, hi, error, approx.error)
        # and the bound is not absurdly loose (within the safety factor and rounding terms)
        assert approx.error <= 4 * max(approx.fit, 1e-15) + 4 * approx.evaluation + 1e-4


def test_encoding_lowest_degree_meets_tolerance():
    tight = _encoding.approximate("sin", -0.3, 0.5, precision="double", tolerance=1e-9)
    loose = _encoding.approximate("sin", -0.3, 0.5, precision="double", tolerance=1e-4)
    assert tight.error <= 1e-9 and loose.error <= 1e-4
    assert loose.degree < tight.degree


def _cell(system_name, spec, index):
    system = get_system(system_name)
    return system, uniform_grid(system.domain, spec).cell(index)


@pytest.mark.parametrize("arithmetic", ["fixed", "double"])
@pytest.mark.parametrize("system_name,spec,index", [("gem", "8x10", (5, 0)),
                                                    ("agbot", "10x10", (2, 2))])
def test_harness_ranges_cover_the_arguments(system_name, spec, index, arithmetic):
    """Every sin/cos/atan argument met by sampled states and percepts lies in its range."""
    system, cell = _cell(system_name, spec, index)
    radius = 0.05
    harness = build_harness(system, invariant="V1", norm="l2", bounds=cell.bounds,
                            A=np.eye(2), b=np.zeros(2), radius=radius,
                            options=HarnessOptions(arithmetic=arithmetic))
    rng = np.random.default_rng(0)
    n = 20000
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    y, theta = rng.uniform(ylo, yhi, n), rng.uniform(tlo, thi, n)
    angle, rad = rng.uniform(0, 2 * np.pi, n), radius * np.sqrt(rng.uniform(0, 1, n))
    d, psi = -y + rad * np.cos(angle), -theta + rad * np.sin(angle)
    u = system.control_values(np.stack([d, psi], axis=1))
    c = system.constants
    states = np.stack([np.zeros(n), y, theta], axis=1)
    nxt = system.step(states, np.stack([d, psi], axis=1))
    atan_args = [c["K"] * d / c["v"], c["K"] * -y / c["v"], c["K"] * -nxt[:, 1] / c["v"]]
    if system_name == "gem":
        sin_args, cos_args = [theta + u, u], [theta + u]
    else:
        sin_args, cos_args = [theta], [theta]
    for name, args in (("sin", sin_args), ("cos", cos_args), ("atan", atan_args)):
        approx = harness.encodings[name]
        for values in args:
            assert approx.lo <= values.min() and values.max() <= approx.hi, name
    assert f"{system.name}_controller" in harness.source
    assert "__CPROVER_assume" in harness.source
    assert "invariant: V1(next) <= V1(now)" in harness.properties


def test_harness_contract_mode_has_requires_and_ensures():
    system, cell = _cell("gem", "8x10", (5, 0))
    harness = build_harness(system, invariant="V1", norm="l2", bounds=cell.bounds,
                            A=np.eye(2), b=np.zeros(2), radius=0.05,
                            options=HarnessOptions(mode="contract"))
    assert "__CPROVER_requires(" in harness.source
    assert "__CPROVER_ensures(" in harness.source
    assert "__CPROVER_return_value.d" in harness.source


def test_harness_radius_inf_uses_the_percept_domain():
    system, cell = _cell("agbot", "10x10", (2, 2))
    harness = build_harness(system, invariant="V1", norm="l2", bounds=cell.bounds,
                            A=np.eye(2), b=np.zeros(2), radius=math.inf,
                            percept_domain=PERCEPT_DOMAIN)
    assert harness.percept_box["d"] == tuple(PERCEPT_DOMAIN["d"])
    assert "radius inf" in harness.source


def test_fixed_point_rewrite_casts_literals_only():
    code = to_fixed_point("double f(double d) {\n    const double t0 = (0.45 * state[1]);\n"
                          "    return t0 * 1e-05;\n}\n")
    assert "double" not in code
    assert "((explorer_real)0.45)" in code and "((explorer_real)1e-05)" in code
    assert "state[1]" in code


def _trace_step(name, value, function="main"):
    return {"stepType": "assignment", "hidden": False, "lhs": name,
            "sourceLocation": {"function": function}, "value": {"data": str(value)}}


def test_parse_failed_run_takes_main_witnesses():
    trace = [_trace_step("state_y", 0.5), _trace_step("state_theta", -0.25),
             _trace_step("d", 9.0, "explorer_perceive"), _trace_step("percept_d", -0.6),
             _trace_step("percept_psi", 0.2), _trace_step("percept_d", 7.0)]
    messages = [{"program": "CBMC 6.6.0"},
                {"property": "main.assertion.1", "description": "invariant: V1(next) <= V1(now)",
                 "status": "failed", "trace": trace},
                {"cProverStatus": "failure"}]
    outcome = _cbmc.parse(json.dumps(messages), 10, 1.5)
    assert outcome.result == "FAILED"
    assert outcome.values == {"y": 0.5, "theta": -0.25, "d": -0.6, "psi": 0.2}
    ok = _cbmc.parse(json.dumps([{"result": [{"property": "p", "status": "SUCCESS"}]},
                                 {"cProverStatus": "success"}]), 0, 1.0)
    assert ok.result == "VERIFIED"
    assert _cbmc.parse("not json", 6, 1.0).result == "ERROR"


def test_double_from_binary_is_exact():
    value = -0.1
    bits = format(np.float64(value).view(np.uint64), "064b")
    assert _cbmc._double({"binary": bits, "data": "-0.1000"}) == value


def test_replay_tells_real_from_artefact():
    system = get_system("gem")
    state = [0.0, 0.5998, -0.20996]
    truth = system.ground_truth(np.array(state))
    bad = truth + np.array([-0.011, -0.069])  # about 0.07 from the centre: breaks V1
    assert system.invariant_margin("V1", np.array(state), bad) < 0
    common = {"invariant": "V1", "norm": "l2", "A": np.eye(2), "b": np.zeros(2),
              "kind": "invariant"}
    real = _replay.classify(system, radius=0.08, values=dict(zip(("x", "y", "theta"), state),
                            d=bad[0], psi=bad[1]), **common)
    assert real["replay"] == "real" and real["margin"] < 0
    good = truth + np.array([0.001, 0.001])
    artefact = _replay.classify(system, radius=0.08, values=dict(
        zip(("x", "y", "theta"), state), d=good[0], psi=good[1]), **common)
    assert artefact["replay"] == "artefact" and artefact["cause"] == "encoding"


def _abstraction(tmp_path, radius):
    from explorer.verify._synthetic import synthetic_abstraction

    doc = synthetic_abstraction("agbot", "10x10", cells=[(2, 2)], radii={(2, 2): radius})
    path = tmp_path / "abstraction.json"
    path.write_text(json.dumps(doc))
    return path


def test_missing_cbmc_names_the_set_up_command(tmp_path, monkeypatch, capsys):
    def missing(name):
        raise MissingToolError(name, fix=SETUP_COMMAND, detail="not installed (test)")

    monkeypatch.setattr(tools, "find_tool", missing)
    path = _abstraction(tmp_path, 0.1)
    from explorer.verify._verify import verify_abstraction

    with pytest.raises(MissingToolError, match="sudo bash scripts/setup.sh"):
        verify_abstraction(path)
    from explorer.cli import main

    assert main(["verify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "cbmc is not available" in err and "sudo bash scripts/setup.sh" in err


def test_null_radius_is_skipped_without_running_cbmc(tmp_path, monkeypatch):
    monkeypatch.setattr(_cbmc, "cbmc_version", lambda: "6.6.0 (test)")
    monkeypatch.setattr(_cbmc, "backend",
                        lambda name="auto", arithmetic="fixed": _cbmc.Backend("minisat", "", ()))

    def no_run(*args, **kwargs):
        raise AssertionError("CBMC must not run for a null radius")

    monkeypatch.setattr(_cbmc, "run", no_run)
    path = _abstraction(tmp_path, None)
    from explorer.verify._verify import verify_abstraction

    summary = verify_abstraction(path)
    doc = json.loads(path.read_text())
    assert doc["cells"][0]["cbmc"]["result"] == "SKIPPED"
    assert summary["counts"] == {"SKIPPED": 1}
    assert doc["cbmc"]["claim"].startswith("For every fixed-point state")


def test_replay_record_is_json_for_radius_inf():
    system = get_system("agbot")
    record = _replay.classify(system, invariant="V1", norm="l2", A=np.eye(2), b=np.zeros(2),
                              radius=math.inf, kind="invariant",
                              values={"x": 0.0, "y": 0.1, "theta": 0.2, "d": -0.1, "psi": -0.2})
    assert json.loads(json.dumps(record, allow_nan=False))["radius"] == "inf"


def test_backend_summary_names_both_programs():
    from explorer.verify import backend_summary

    line = backend_summary()
    # the set-up step installs CaDiCaL, the fixed point's default (MiniSat without it)
    assert "fixed32.24+poly" in line and "cadical" in line and "double+poly-double" in line


def test_radius_zero_is_skipped_and_output_validates(tmp_path, monkeypatch):
    """Radius 0 (no ball, only the exact centre) is not checked; the file fits the schema."""
    from explorer.abstraction.model import validation_errors
    from explorer.verify._verify import verify_abstraction

    monkeypatch.setattr(_cbmc, "cbmc_version", lambda: "6.6.0 (test)")
    monkeypatch.setattr(_cbmc, "run", lambda *a, **k: pytest.fail("CBMC ran for radius 0"))
    path = _abstraction(tmp_path, 0.0)
    summary = verify_abstraction(path)
    doc = json.loads(path.read_text())
    record = doc["cells"][0]["cbmc"]
    assert record["result"] == "SKIPPED" and "radius 0" in record["reason"]
    assert summary["counts"] == {"SKIPPED": 1}
    assert validation_errors(doc) == []


def test_schema_rejects_a_bad_cbmc_record():
    from explorer.abstraction.model import validation_errors
    from explorer.verify._synthetic import synthetic_abstraction

    doc = synthetic_abstraction("agbot", "10x10", cells=[(2, 2)], radii={(2, 2): 0.1})
    doc["cells"][0]["cbmc"] = {"result": "PROVED", "seconds": 1.0, "counterexample": None}
    assert any(e.startswith("cells/0/cbmc/result") for e in validation_errors(doc))
    doc["cells"][0]["cbmc"] = {"result": "FAILED", "seconds": 1.0, "property": "invariant",
                               "counterexample": {"state": [0, 0, 0], "percept": [0, 0]}}
    # a counterexample without its replay verdict does not fit
    assert any(e.startswith("cells/0/cbmc/counterexample") for e in validation_errors(doc))


def test_split_bounds_cover_the_cell():
    from explorer.verify._verify import split_bounds

    subs = split_bounds({"y": [0.0, 1.0], "theta": [-0.5, 0.5]})
    assert len(subs) == 4
    assert {tuple(s["y"]) for s in subs} == {(0.0, 0.5), (0.5, 1.0)}
    assert {tuple(s["theta"]) for s in subs} == {(-0.5, 0.0), (0.0, 0.5)}


def _fake_runs(monkeypatch, verdicts):
    """check_box replaced: the whole cell times out, sub-box k gets verdicts[k]."""
    from explorer.verify import _verify

    monkeypatch.setattr(_cbmc, "cbmc_version", lambda: "6.6.0 (test)")
    seen = []

    def fake(task):
        seen.append(task.name)
        sub = task.name.rpartition("_s")[2] if "_s" in task.name else None
        result = "TIMEOUT" if sub is None else verdicts[int(sub)]
        record = {"result": result, "seconds": 1.0,
                  "cpu_seconds": None if result == "TIMEOUT" else 0.5,
                  "property": None, "counterexample": None}
        if result == "FAILED":
            record.update(property="unsafe", failed_property="unsafe: ...", counterexample={
                "state": [0.0, 0.1, 0.2], "percept": [0.0, 0.0], "property": "unsafe",
                "replay": "real", "cause": "mathematics"})
        return {"record": record, "log": "", "output": ""}

    monkeypatch.setattr(_verify, "check_box", fake)
    return seen


@pytest.mark.parametrize("verdicts,expected", [
    (["VERIFIED"] * 4, "VERIFIED"),
    (["VERIFIED", "FAILED", "VERIFIED", "TIMEOUT"], "FAILED"),
    (["VERIFIED", "TIMEOUT", "VERIFIED", "VERIFIED"], "TIMEOUT"),
])
def test_a_timed_out_cell_is_decided_by_its_sub_boxes(tmp_path, monkeypatch, verdicts, expected):
    from explorer.abstraction.model import validation_errors
    from explorer.verify._verify import verify_abstraction

    seen = _fake_runs(monkeypatch, verdicts)
    path = _abstraction(tmp_path, 0.1)
    summary = verify_abstraction(path, jobs=1, split=1)
    assert seen == ["cell_2_2", "cell_2_2_s0", "cell_2_2_s1", "cell_2_2_s2", "cell_2_2_s3"]
    doc = json.loads(path.read_text())
    record = doc["cells"][0]["cbmc"]
    assert record["result"] == expected
    assert [s["box"] for s in record["subboxes"]] == ["0", "1", "2", "3"]
    assert record["seconds"] == 5.0
    if expected == "FAILED":
        assert record["property"] == "unsafe" and summary["failed_property"] == {"unsafe": 1}
        assert record["counterexample"]["replay"] == "real"
    assert (tmp_path / "abstraction.cbmc" / "cell_2_2_s3.c").is_file()
    assert validation_errors(doc) == []


def test_no_split_leaves_the_time_out(tmp_path, monkeypatch):
    from explorer.verify._verify import verify_abstraction

    seen = _fake_runs(monkeypatch, ["VERIFIED"] * 4)
    summary = verify_abstraction(_abstraction(tmp_path, 0.1), jobs=1, split=0)
    assert seen == ["cell_2_2"] and summary["counts"] == {"TIMEOUT": 1}


def test_a_deeper_split_runs_only_the_boxes_without_a_verdict(tmp_path, monkeypatch):
    """Each box's own run is kept (keyed by harness, options and limit): --split 1 after
    --split 0 runs just the four sub-boxes, the same run again runs nothing, --force all."""
    from explorer.verify._verify import verify_abstraction

    seen = _fake_runs(monkeypatch, ["VERIFIED"] * 4)
    path = _abstraction(tmp_path, 0.1)
    verify_abstraction(path, jobs=1, split=0)
    assert seen == ["cell_2_2"]
    seen.clear()
    summary = verify_abstraction(path, jobs=1, split=1)
    assert seen == ["cell_2_2_s0", "cell_2_2_s1", "cell_2_2_s2", "cell_2_2_s3"]
    assert summary["counts"] == {"VERIFIED": 1}
    seen.clear()
    # another time limit is another key: the whole cell runs again
    verify_abstraction(path, jobs=1, split=0, timeout=301.0)
    assert seen == ["cell_2_2"]
    seen.clear()
    verify_abstraction(path, jobs=1, split=1, force=True)
    assert seen == ["cell_2_2", "cell_2_2_s0", "cell_2_2_s1", "cell_2_2_s2", "cell_2_2_s3"]


def test_a_larger_limit_runs_again_only_the_boxes_that_timed_out(tmp_path, monkeypatch):
    """After --split 1 (the cell and sub-box 1 TIMEOUT), --timeout 600 runs sub-box 1
    alone: the VERIFIED sub-boxes hold under any limit, and the cell, whose sub-boxes were
    run, is decided by them; a smaller limit than a TIMEOUT's runs nothing."""
    from explorer.verify._verify import verify_abstraction

    seen = _fake_runs(monkeypatch, ["VERIFIED", "TIMEOUT", "VERIFIED", "VERIFIED"])
    path = _abstraction(tmp_path, 0.1)
    verify_abstraction(path, jobs=1, split=1, timeout=300.0)
    assert len(seen) == 5
    seen.clear()
    verify_abstraction(path, jobs=1, split=1, timeout=600.0)
    assert seen == ["cell_2_2_s1"]
    seen.clear()
    summary = verify_abstraction(path, jobs=1, split=1, timeout=200.0)
    assert seen == [] and summary["counts"] == {"TIMEOUT": 1}


def test_an_interrupted_split_resumes_where_it_stopped(tmp_path, monkeypatch):
    from explorer.verify import _verify

    seen = _fake_runs(monkeypatch, ["VERIFIED", "VERIFIED", "FAILED", "VERIFIED"])
    fake = _verify.check_box

    def interrupted(task):
        if task.name == "cell_2_2_s2":
            raise KeyboardInterrupt
        return fake(task)

    monkeypatch.setattr(_verify, "check_box", interrupted)
    path = _abstraction(tmp_path, 0.1)
    with pytest.raises(KeyboardInterrupt):
        _verify.verify_abstraction(path, jobs=1, split=1)
    assert seen == ["cell_2_2", "cell_2_2_s0", "cell_2_2_s1"]
    seen.clear()
    monkeypatch.setattr(_verify, "check_box", fake)
    summary = _verify.verify_abstraction(path, jobs=1, split=1)
    assert seen == ["cell_2_2_s2", "cell_2_2_s3"]
    assert summary["counts"] == {"FAILED": 1}


def test_the_time_limit_counts_cpu_seconds_of_the_whole_group(tmp_path):
    """A run that waits uses no CPU and is not stopped; a grandchild that spins is."""
    import io
    import sys

    waiting = _cbmc._run(["sleep", "1.5"], 0.5, tmp_path, io.StringIO())
    assert waiting[0] == 0
    spin = f"{sys.executable} -c 'while True: pass'"
    code, _, _, cpu = _cbmc._run(["sh", "-c", spin], 1.0, tmp_path, io.StringIO())
    assert code is None and cpu >= 1.0


def test_cells_go_through_the_executor_with_picklable_tasks(tmp_path, monkeypatch):
    """explorer verify --scheduler hands the runs to explorer.executor.get_executor; the work
    function is importable by name and its tasks pickle (for process pools and Dask)."""
    import pickle

    from explorer import executor as executor_module
    from explorer.cli import main
    from explorer.verify import _verify

    seen = _fake_runs(monkeypatch, ["VERIFIED"] * 4)
    asked = []

    class Inline:
        jobs = 3

        def as_completed(self, fn, items):
            for index, item in enumerate(items):
                assert pickle.loads(pickle.dumps(item)) == item
                assert fn is _verify.check_box  # (the fake stands in for it here)
                yield index, fn(item)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

    def get_executor(jobs, scheduler=None):
        asked.append((jobs, scheduler))
        return Inline()

    monkeypatch.setattr(executor_module, "get_executor", get_executor)
    path = _abstraction(tmp_path, 0.1)
    assert main(["verify", str(path), "--jobs", "2", "--scheduler", "tcp://127.0.0.1:8786"]) == 0
    assert asked == [(2, "tcp://127.0.0.1:8786")]
    assert seen[0] == "cell_2_2" and len(seen) == 5
    assert json.loads(path.read_text())["cbmc"]["jobs"] == 3


def test_check_box_is_module_level():
    from explorer.verify._verify import BoxTask, check_box

    assert check_box.__module__ == "explorer.verify._verify"
    assert check_box.__qualname__ == "check_box"
    assert BoxTask.__module__ == "explorer.verify._verify"


# --------------------------------------------------------- every harness path, as text
HARNESS_PATHS = [(s, v, n, m) for s in ("gem", "agbot") for v in ("V1", "V2", "V3")
                 for n in ("l2", "l1", "linf") for m in ("assume", "contract")]
_FLOAT_CAST = re.compile(r"\((?:double|float)\)")


def _strip_comments(source: str) -> str:
    return re.sub(r"/\*.*?\*/", "", source, flags=re.DOTALL)


@pytest.mark.parametrize("system_name,invariant,norm,mode", HARNESS_PATHS)
def test_fixed_point_harness_never_leaves_fixed_point(system_name, invariant, norm, mode):
    """CBMC ignores casts between fixedbv and floating point and leaves the value free (the
    V3 harness's double sqrt did that): no fixed-point harness may hold a double or float,
    a libm call, or a float literal that is not cast to the fixed-point type."""
    system, cell = _cell(system_name, "8x10" if system_name == "gem" else "10x10", (5, 7))
    A, b = [[0.9, 0.1], [-0.05, 1.1]], [0.02, -0.01]
    harness = build_harness(system, invariant=invariant, norm=norm, bounds=cell.bounds,
                            A=A, b=b, radius=0.05, options=HarnessOptions(mode=mode))
    code = _strip_comments(harness.source)
    assert not re.search(r"\b(double|float)\b", code), invariant
    assert "#include <math.h>" not in code
    assert not re.search(r"(?<![\w.])(sqrt|sin|cos|atan2|fabs)\s*\(", code)
    literal = r"(?:\d+\.\d*(?:[eE][+-]?\d+)?|0x[0-9a-f.]+p[+-]?\d+)"
    cast = rf"\(\((?:explorer_real|explorer_wide|explorer_square)\)-?{literal}\)"
    rest = re.sub(cast, "CAST", re.sub(r'"[^"]*"', '""', code))
    bare = re.findall(rf"(?<![\w.]){literal}", rest)
    assert not bare, bare[:5]
    assert not _FLOAT_CAST.search(code)
    # the centre map reaches the harness as it is: A's entries and b, not I and 0
    centre = re.search(r"explorer_real centre_d = (.*);", code).group(1)
    assert centre.count("truth[0]") == 1 and centre.count("truth[1]") == 1
    for value in (0.9, 0.1, 0.02):
        assert float(value).hex()[:8] in centre or f"{float(value).hex()}" in centre


@pytest.mark.parametrize("arithmetic", ["fixed", "double"])
def test_v3_assertion_compares_the_radicands(arithmetic):
    """sqrt is monotone: the V3 assertion compares d**2 + psi**2 of next and now (the
    rounded comparison; the increment check bounds the radicand's increment instead,
    tests/test_verify_increments.py)."""
    system, cell = _cell("agbot", "10x10", (7, 3))
    options = HarnessOptions(arithmetic=arithmetic, comparison="rounded")
    harness = build_harness(system, invariant="V3", norm="l2", bounds=cell.bounds,
                            A=np.eye(2), b=np.zeros(2), radius=0.05, options=options)
    assertion = next(line for line in harness.source.splitlines()
                     if "invariant: V3(next) <= V3(now)" in line and "assert" in line)
    assert "agbot_V3_radicand(next_truth[0], next_truth[1]) <= " \
           "agbot_V3_radicand(truth[0], truth[1])" in assertion
    assert "invariant: V3(next) <= V3(now)" in harness.properties
    v1 = build_harness(system, invariant="V1", norm="l2", bounds=cell.bounds, A=np.eye(2),
                       b=np.zeros(2), radius=0.05, options=options)
    assert "radicand" not in v1.source  # V1 = |.| is compared as it is


def test_a_run_where_cbmc_ignored_a_cast_is_an_error():
    messages = [{"program": "CBMC 6.6.0"},
                {"messageText": "warning: ignoring typecast\n  * type: floatbv",
                 "messageType": "WARNING"},
                {"result": [{"property": "p", "status": "SUCCESS"}]},
                {"cProverStatus": "success"}]
    outcome = _cbmc.parse(json.dumps(messages), 0, 1.0)
    assert outcome.result == "ERROR" and "ignored a type conversion" in outcome.message


@pytest.mark.parametrize("comparison", ["increment", "rounded"])
def test_verify_command_writes_the_chosen_comparison(tmp_path, monkeypatch, comparison):
    """``explorer verify --comparison``: the harness checks the invariant that way, and the
    run's claim says which V it is about (CBMC stubbed: the harness is what is tested)."""
    from explorer.cli import main

    monkeypatch.setattr(_cbmc, "cbmc_version", lambda: "6.6.0 (test)")
    monkeypatch.setattr(_cbmc, "backend",
                        lambda name="auto", arithmetic="fixed": _cbmc.Backend("minisat", "", ()))
    monkeypatch.setattr(_cbmc, "run", lambda *a, **k: _cbmc.Outcome("VERIFIED", 1.0))
    path = _abstraction(tmp_path, 0.05)
    assert main(["verify", str(path), "--jobs", "1", "--comparison", comparison]) == 0
    (source,) = [p.read_text() for p in (tmp_path / "abstraction.cbmc").glob("*.c")]
    doc = json.loads(path.read_text())
    record = doc["cells"][0]["cbmc"]
    assert record["encoding"]["comparison"] == comparison
    if comparison == "increment":
        assert "explorer_fabs(inc_s + inc_k) <= explorer_fabs(inc_s)" in source
        assert "exact tracking error" in doc["cbmc"]["claim"]
    else:
        assert "agbot_V1(next_truth[0], next_truth[1]) <= agbot_V1(truth[0], truth[1])" in source
        assert "exact tracking error" not in doc["cbmc"]["claim"]


def test_generator_fingerprint_follows_the_generator_and_the_system(tmp_path, monkeypatch):
    """The pipeline keys its CBMC step on this hash: it is the same for the same sources and
    system, and changes with the system's C and with any source that writes the harness."""
    from explorer.verify import _harness, generator_fingerprint

    gem, agbot = get_system("gem"), get_system("agbot")
    assert generator_fingerprint(gem) == generator_fingerprint(gem)
    assert generator_fingerprint(gem) != generator_fingerprint(agbot)
    assert all(path.is_file() for path in _harness._GENERATOR_SOURCES)
    source = tmp_path / "_encoding.py"
    source.write_text("SAFETY = 2.0\n")
    monkeypatch.setattr(_harness, "_GENERATOR_SOURCES", (source,))
    before = generator_fingerprint(gem)
    source.write_text("SAFETY = 2.5\n")
    assert generator_fingerprint(gem) != before
