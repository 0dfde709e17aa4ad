"""The doctor and the tool lookup: real checks on this machine's Ipopt and CBMC.

These tests need the set-up step (``sudo bash scripts/setup.sh``) to have run; they fail,
rather than skip, when it has not, because CI runs the set-up first.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from explorer import doctor, tools
from explorer.cli import doctor as doctor_cli
from explorer.errors import SETUP_COMMAND, MissingToolError


@pytest.fixture
def no_tools(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Point every lookup at empty folders: no .tools, nothing on PATH, no PyNumero."""
    empty = tmp_path / "empty"
    (empty / "bin").mkdir(parents=True)
    monkeypatch.setenv("EXPLORER_TOOLS", str(empty))
    monkeypatch.setenv("PATH", str(empty / "bin"))
    return empty


def test_tools_found_after_setup() -> None:
    for lookup in (
        tools.cbmc_path,
        tools.goto_cc_path,
        tools.goto_instrument_path,
        tools.kissat_path,
    ):
        path = lookup()
        assert path.is_file() and os.access(path, os.X_OK), path


def test_project_tools_come_before_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    project_bin = tmp_path / "tools" / "bin"
    other_bin = tmp_path / "other"
    for folder in (project_bin, other_bin):
        folder.mkdir(parents=True)
        (folder / "cbmc").write_text("#!/bin/sh\n")
        (folder / "cbmc").chmod(0o755)
    monkeypatch.setenv("EXPLORER_TOOLS", str(tmp_path / "tools"))
    monkeypatch.setenv("PATH", str(other_bin))
    assert tools.cbmc_path() == project_bin / "cbmc"
    (project_bin / "cbmc").unlink()
    assert tools.cbmc_path() == other_bin / "cbmc"


@pytest.mark.parametrize(
    "lookup, name",
    [
        (tools.cbmc_path, "cbmc"),
        (tools.goto_cc_path, "goto-cc"),
        (tools.goto_instrument_path, "goto-instrument"),
        (tools.kissat_path, "kissat"),
    ],
)
def test_missing_tool_names_setup_command(no_tools: Path, lookup, name: str) -> None:
    with pytest.raises(MissingToolError) as caught:
        lookup()
    assert caught.value.tool == name
    assert caught.value.fix == SETUP_COMMAND
    assert SETUP_COMMAND in str(caught.value)
    assert str(no_tools / "bin") in str(caught.value)


def test_missing_cbmc_is_one_line_not_a_traceback(no_tools: Path) -> None:
    component = doctor.check_cbmc()
    assert component.status == "MISSING"
    assert component.fix == SETUP_COMMAND
    assert SETUP_COMMAND in component.line()


@pytest.mark.ipopt
def test_ipopt_available_and_solves() -> None:
    available, reason = tools.ipopt_available()
    assert available, reason
    assert reason.startswith("Ipopt 3.")
    assert doctor.solve_tiny_nlp() == pytest.approx(doctor.IPOPT_EXPECTED_OPTIMUM, abs=1e-6)
    component = doctor.check_ipopt()
    assert component.status == "OK", component.line()


def test_configure_environment_points_pyomo_at_project(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "pyomo").mkdir()
    monkeypatch.setenv("EXPLORER_TOOLS", str(tmp_path))
    monkeypatch.delenv("PYOMO_CONFIG_DIR", raising=False)
    from pyomo.common import envvar

    monkeypatch.setattr(envvar, "PYOMO_CONFIG_DIR", envvar.PYOMO_CONFIG_DIR)
    tools.configure_environment()
    assert os.environ["PYOMO_CONFIG_DIR"] == str(tmp_path / "pyomo")
    assert envvar.PYOMO_CONFIG_DIR == str(tmp_path / "pyomo")


def test_configure_environment_keeps_users_choice(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "pyomo").mkdir()
    monkeypatch.setenv("EXPLORER_TOOLS", str(tmp_path))
    monkeypatch.setenv("PYOMO_CONFIG_DIR", "/somewhere/else")
    tools.configure_environment()
    assert os.environ["PYOMO_CONFIG_DIR"] == "/somewhere/else"


@pytest.mark.cbmc
def test_cbmc_proves_the_true_property() -> None:
    sat_args, _ = doctor.sat_backend()
    run = doctor.run_cbmc(doctor.CBMC_HOLDS, sat_args)
    assert run.returncode == 0, run.output
    assert run.verdict == "VERIFICATION SUCCESSFUL"


@pytest.mark.cbmc
def test_cbmc_refutes_the_false_property() -> None:
    sat_args, _ = doctor.sat_backend()
    run = doctor.run_cbmc(doctor.CBMC_FAILS, sat_args)
    assert run.returncode == 10, run.output
    assert run.verdict == "VERIFICATION FAILED"
    assert "false for |x| >= 95" in run.output


@pytest.mark.cbmc
def test_cbmc_uses_kissat() -> None:
    sat_args, text = doctor.sat_backend()
    assert sat_args == ["--external-sat-solver", str(tools.kissat_path())]
    assert text.startswith("SAT: kissat")


@pytest.mark.cbmc
def test_cbmc_component_ok() -> None:
    component = doctor.check_cbmc()
    assert component.status == "OK", component.line()
    assert component.version.startswith("6.")


@pytest.mark.cbmc
def test_cbmc_line_names_verify_backend(capsys: pytest.CaptureFixture[str]) -> None:
    """The CBMC line says which SAT back end and encoding `explorer verify` uses."""
    from explorer.verify import backend_summary

    summary = backend_summary()
    # the set-up step installs CaDiCaL, the fixed-point default (MiniSat without it)
    assert summary.startswith("verify: fixed") and "cadical" in summary
    line = doctor.check_cbmc().line()
    assert summary in line


def test_doctor_exit_zero_when_all_work(capsys: pytest.CaptureFixture[str]) -> None:
    assert doctor_cli.main(argparse.Namespace(json=False)) == 0
    out = capsys.readouterr().out
    for name in (
        "Python",
        "torch",
        "pybullet",
        "numpy",
        "pyomo",
        "Ipopt",
        "CBMC",
        "viser",
        "jupyterlab",
        "ipywidgets",
        "anywidget",
    ):
        assert any(
            line.startswith("OK") and f" {name} " in f"{line} " for line in out.splitlines()
        ), (name, out)


def test_doctor_exit_nonzero_when_tools_missing(
    no_tools: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(doctor, "check_ipopt", lambda: doctor.Component("Ipopt", "MISSING"))
    assert doctor_cli.main(argparse.Namespace(json=False)) == 1
    out = capsys.readouterr().out
    assert "MISSING  CBMC" in out
    assert SETUP_COMMAND in out


def test_doctor_json_report(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    assert doctor_cli.main(argparse.Namespace(json=True)) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True
    assert {c["name"] for c in report["components"]} >= {"Ipopt", "CBMC"}


def test_broken_package_is_failed_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken_import(name: str):
        raise RuntimeError("simulated broken install")

    monkeypatch.setattr(doctor.importlib, "import_module", broken_import)
    component = doctor.check_package("numpy", "numpy")
    assert component.status == "FAILED"
    assert "simulated broken install" in component.detail


def test_absent_package_is_missing() -> None:
    component = doctor.check_package("nothere", "nothere", "explorer-no-such-distribution")
    assert component.status == "MISSING"
    assert component.fix == SETUP_COMMAND


def test_cli_doctor_exit_code() -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "explorer.cli", "doctor"],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "all required components work" in done.stdout
    assert "pybullet build time" not in done.stdout + done.stderr


def test_doctor_checks_the_onnx_and_dask_packages(monkeypatch: pytest.MonkeyPatch) -> None:
    """``--model x.onnx`` needs onnxruntime and onnx, ``--scheduler`` dask and distributed,
    ``explorer corners`` cma: the doctor reports each, and a missing one makes it fail."""
    needed = {"onnxruntime", "onnx", "dask", "distributed", "cma"}
    real_check = doctor.check_package

    def check_package(name: str, module: str, distribution: str | None = None):
        if name in needed:  # the others' imports are slow, and checked by other tests
            return real_check(name, module, distribution)
        return doctor.Component(name, "OK")

    monkeypatch.setattr(doctor, "check_package", check_package)
    monkeypatch.setattr(doctor, "check_ipopt", lambda: doctor.Component("Ipopt", "OK"))
    monkeypatch.setattr(doctor, "check_cbmc", lambda: doctor.Component("CBMC", "OK"))
    report = {c.name: c for c in doctor.check_all()}
    assert needed <= set(report)
    assert all(report[name].ok and report[name].version for name in needed)

    version = doctor.importlib.metadata.version

    def without_onnxruntime(name: str) -> str:
        if name == "onnxruntime":
            raise doctor.importlib.metadata.PackageNotFoundError(name)
        return version(name)

    monkeypatch.setattr(doctor.importlib.metadata, "version", without_onnxruntime)
    components = doctor.check_all()
    assert {c.name: c.status for c in components}["onnxruntime"] == "MISSING"
    assert not doctor.all_required_ok(components)
