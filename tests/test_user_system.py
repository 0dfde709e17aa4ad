"""A third system, defined outside the package, through every command that needs no rendering.

The unicycle of ``tests/user_systems/unicycle.py`` (its own dynamics, controller with one
saturation, tracking errors, domain and unsafe set; no scene) goes through ``explorer
import`` (CSV), ``abstract`` (certified radii), ``verify`` (CBMC: a certified cell VERIFIED,
the same cell at 3x its radius FAILED and replayed real), ``loop`` in its abstract modes and
``view`` (serves on 127.0.0.1), with no edit to the package: only ``--system FILE.py:build``
on the first command; the later ones find the system from what the first wrote.

Bad input: a missing file, a function that returns no System, a system file edited since the
abstraction was made, commands that need a scene: each a one-line error.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from explorer.abstraction.model import validation_errors
from explorer.cli import main
from explorer.errors import ExplorerError, MissingToolError
from explorer.systems import (
    definition_hash,
    get_system,
    load_system,
    register,
    system_for_document,
    system_record,
)

ROOT = Path(__file__).resolve().parents[1]
SYSTEM_FILE = Path(__file__).resolve().parent / "user_systems" / "unicycle.py"
SPEC = f"{SYSTEM_FILE}:build"
COLUMNS = ("split", "x", "y", "theta", "env", "d_true", "psi_true", "d", "psi")


def _write_csv(path: Path, per_split: int, seed: int = 0) -> Path:
    """Samples of a made-up perception: m*(x) plus 1 cm / 0.01 rad of seeded noise."""
    system = load_system(SPEC)
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    lines = [",".join(COLUMNS)]
    for split in ("train", "test"):
        states = np.column_stack([rng.uniform(*system.x_range, per_split),
                                  rng.uniform(ylo, yhi, per_split),
                                  rng.uniform(tlo, thi, per_split)])
        truth = system.ground_truth(states)
        percepts = truth + 0.01 * rng.standard_normal(truth.shape)
        for s, t, p in zip(states, truth, percepts, strict=True):
            lines.append(",".join([split, *map(repr, s.tolist()), "flat",
                                   *map(repr, t.tolist()), *map(repr, p.tolist())]))
    path.write_text("\n".join(lines) + "\n")
    return path


def _one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """CSV -> import -> abstract, once for the module.

    ``--rtol 0.3``: a coarser certificate (each radius proven, up to 30 % below the largest
    safe one), whose margin the fixed-point CBMC check decides in seconds, not minutes.
    """
    folder = tmp_path_factory.mktemp("unicycle")
    csv = _write_csv(folder / "samples.csv", per_split=640)
    samples = folder / "samples"
    assert main(["import", str(csv), "--system", SPEC, "--out", str(samples)]) == 0
    abstraction = folder / "abstraction.json"
    assert main(["abstract", "--samples", str(samples), "--out", str(abstraction),
                 "--jobs", "1", "--starts", "1", "--rtol", "0.3"]) == 0
    return {"folder": folder, "csv": csv, "samples": samples, "abstraction": abstraction}


def _certified(doc: dict) -> list[dict]:
    return [c for c in doc["cells"] if isinstance(c["radius"], float) and c["radius"] > 0]


def test_import_and_abstract_record_the_system(study):
    manifest = json.loads((study["samples"] / "manifest.json").read_text())
    doc = json.loads(study["abstraction"].read_text())
    system = load_system(SPEC)
    expected = {"name": "unicycle", "source": SPEC, "hash": definition_hash(system)}
    assert manifest["system_record"] == expected
    assert doc["system"] == "unicycle" and doc["system_record"] == expected
    assert doc["partition"]["name"] == system.partitions[-1]
    assert validation_errors(doc) == []
    certified = _certified(doc)
    assert certified, "no cell of the unicycle has a certified radius"
    for cell in certified:  # the certificate is a lower bound of the solver's estimate
        assert cell["radius"] <= cell["radius_estimate"] * (1 + 1e-9)
    assert system_for_document(doc) is system


def test_cbmc_verifies_a_certified_cell_and_fails_it_at_three_times_the_radius(study, tmp_path):
    from explorer.verify import _cbmc

    try:
        _cbmc.cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))
    doc = json.loads(study["abstraction"].read_text())
    cell = max(_certified(doc), key=lambda c: c["radius"])
    arg = ",".join(map(str, cell["index"]))
    safe, big = tmp_path / "safe.json", tmp_path / "big.json"
    safe.write_text(json.dumps(doc))
    for entry in doc["cells"]:
        if entry["key"] == cell["key"]:
            entry["radius"] = 3 * cell["radius"]
    big.write_text(json.dumps(doc))

    assert main(["verify", str(safe), "--cells", arg, "--jobs", "1", "--timeout", "240"]) == 0
    record = next(c for c in json.loads(safe.read_text())["cells"]
                  if c["key"] == cell["key"])["cbmc"]
    assert record["result"] == "VERIFIED", record

    assert main(["verify", str(big), "--cells", arg, "--jobs", "1", "--timeout", "240"]) == 1
    written = json.loads(big.read_text())
    record = next(c for c in written["cells"] if c["key"] == cell["key"])["cbmc"]
    assert record["result"] == "FAILED", record
    assert record["counterexample"]["replay"] == "real", record["counterexample"]
    assert validation_errors(written) == []


def test_loop_runs_the_abstract_modes(study, tmp_path):
    out = tmp_path / "loop"
    assert main(["loop", str(study["abstraction"]), "--out", str(out), "--modes",
                 "random,adversarial,perfect", "--samples", "3", "--steps", "20",
                 "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["system"] == "unicycle"
    assert set(summary["modes"]) == {"random", "adversarial", "perfect"}
    assert summary["modes"]["perfect"]["overall"]["safe"]["rate"] == 1.0
    assert (out / "heatmap_random.png").is_file()


def test_view_serves_on_loopback(study):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "explorer.cli", "view", str(study["abstraction"]),
         "--seconds", "60", "--port", "8093"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT,
    )
    try:
        url, lines = None, []
        deadline = time.monotonic() + 90
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "serving the 3D viewer at " in line:
                url = line.split(" at ", 1)[1].split()[0]
        assert url is not None and url.startswith("http://127.0.0.1:"), "".join(lines)
        assert any("unicycle" in line for line in lines), "".join(lines)
        with urllib.request.urlopen(url, timeout=20) as response:
            assert response.status == 200
    finally:
        proc.terminate()
        proc.wait(timeout=30)


# ------------------------------------------------------------------ bad input
def test_missing_file_is_one_line(capsys, tmp_path):
    err = _one_line_error(capsys, ["import", str(tmp_path / "x.csv"), "--system",
                                   "nowhere.py:build", "--out", str(tmp_path / "s")])
    assert "nowhere.py" in err and "no such file" in err


def test_function_returning_no_system_is_one_line(capsys, study, tmp_path):
    err = _one_line_error(capsys, ["import", str(study["csv"]), "--system",
                                   f"{SYSTEM_FILE}:not_a_system", "--out", str(tmp_path / "s")])
    assert "returned dict, not an explorer.systems.System" in err


def test_missing_function_and_broken_module_are_one_line(capsys, study, tmp_path):
    err = _one_line_error(capsys, ["import", str(study["csv"]), "--system",
                                   f"{SYSTEM_FILE}:nothing", "--out", str(tmp_path / "s")])
    assert "has no function 'nothing'" in err
    broken = tmp_path / "broken.py"
    broken.write_text("import no_such_module_anywhere\n")
    err = _one_line_error(capsys, ["import", str(study["csv"]), "--system",
                                   f"{broken}:build", "--out", str(tmp_path / "s")])
    assert "failed to import" in err and "no_such_module_anywhere" in err


def test_changed_definition_is_one_line_naming_both_hashes(capsys, study, tmp_path):
    edited = tmp_path / "unicycle.py"
    shutil.copy(SYSTEM_FILE, edited)
    text = edited.read_text()
    assert '"Kp": 2.0,' in text
    edited.write_text(text.replace('"Kp": 2.0,', '"Kp": 2.5,'))
    doc = json.loads(study["abstraction"].read_text())
    doc["system_record"]["source"] = f"{edited}:build"  # the file the abstraction was made with
    path = tmp_path / "abstraction.json"
    path.write_text(json.dumps(doc))
    now = definition_hash(load_system(f"{edited}:build"))
    for argv in (["verify", str(path)], ["loop", str(path), "--out", str(tmp_path / "l")],
                 ["view", str(path), "--seconds", "0"]):
        err = _one_line_error(capsys, argv)
        assert "changed since" in err, err
        assert now[:16] in err and doc["system_record"]["hash"][:16] in err, err


def test_commands_that_render_say_the_system_has_no_scene(capsys, study, tmp_path):
    err = _one_line_error(capsys, ["data", SPEC, "--out", str(tmp_path / "d")])
    assert "has no scene" in err and "explorer data" in err
    err = _one_line_error(capsys, ["loop", str(study["abstraction"]), "--out",
                                   str(tmp_path / "l"), "--modes", "real"])
    assert "has no scene" in err and "--modes real" in err
    err = _one_line_error(capsys, ["perceive", SPEC, "--data", str(study["samples"]),
                                   "--out", str(tmp_path / "p")])
    assert "has no scene" in err


def test_a_different_system_than_recorded_is_refused(capsys, study, tmp_path):
    err = _one_line_error(capsys, ["abstract", "--samples", str(study["samples"]),
                                   "--system", "gem", "--out", str(tmp_path / "a.json")])
    assert "'gem'" in err and "'unicycle'" in err


# ------------------------------------------------------------------ the registry
def test_register_entry_names_and_module_specs():
    register("my_unicycle", lambda: load_system(SPEC))
    system = get_system("my_unicycle")
    assert system.name == "unicycle" and system.source == "my_unicycle"
    assert load_system(SPEC).source == SPEC  # the file's System keeps its own source
    assert system_record(system)["hash"] == definition_hash(load_system(SPEC))
    with pytest.raises(ExplorerError, match="built-in"):
        register("gem", lambda: load_system(SPEC))
    assert get_system("explorer.systems.gem:build").name == "gem"
    with pytest.raises(ExplorerError, match="known systems: gem, agbot"):
        get_system("no_such_system")


def test_documents_without_a_record_find_builtin_systems_by_name():
    assert system_for_document({"system": "agbot"}) is get_system("agbot")
    with pytest.raises(ExplorerError, match="no system recorded"):
        system_for_document({})


def test_definition_hash_is_deterministic_and_sees_constants(tmp_path):
    edited = tmp_path / "unicycle.py"
    edited.write_text(SYSTEM_FILE.read_text().replace('"v": 1.0,', '"v": 1.1,'))
    assert definition_hash(load_system(SPEC)) == definition_hash(load_system(SPEC))
    assert definition_hash(load_system(f"{edited}:build")) != definition_hash(load_system(SPEC))
    assert definition_hash(get_system("gem")) != definition_hash(get_system("agbot"))
