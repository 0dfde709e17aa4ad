"""tests/conftest.py: with CI=true a skip off the allow-list fails the run (exit status 1)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")


def _run(tmp_path: Path, ci: str | None, body: str, conftest: str | None = None,
         options: tuple[str, ...] = ()):
    suite = tmp_path / "tests"
    suite.mkdir()
    (suite / "conftest.py").write_text(conftest or CONFTEST.read_text())
    (suite / "test_inner.py").write_text(body)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    # the inner suite needs no plugin: importing the installed ones (nbval, hypothesis)
    # took 7 of the child's 7.5 CPU seconds
    env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    if ci is not None:
        env["CI"] = ci
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *options, "tests"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False,
    )


SKIPPING = "import pytest\n\ndef test_ok():\n    pass\n\ndef test_gone():\n    pytest.skip('tool missing')\n"
MODULE_SKIP = "import pytest\n\npytest.importorskip('no_such_module_here')\n\ndef test_x():\n    pass\n"


@pytest.mark.parametrize("body", [SKIPPING, MODULE_SKIP], ids=["test", "module"])
def test_a_skip_fails_the_run_in_ci(tmp_path, body):
    done = _run(tmp_path, "true", body)
    assert done.returncode == pytest.ExitCode.TESTS_FAILED, done.stdout + done.stderr
    assert "SKIPPED NOT ALLOWED tests/test_inner.py" in done.stdout


@pytest.mark.parametrize("body", [SKIPPING, MODULE_SKIP], ids=["test", "module"])
def test_a_skip_fails_the_run_in_ci_with_two_workers(tmp_path, body):
    """The suite runs under xdist (pyproject.toml's -n 2): the workers' skips reach the
    controller's hooks, which fail the run."""
    done = _run(tmp_path, "true", body, options=("-p", "xdist", "-n", "2"))
    assert done.returncode == pytest.ExitCode.TESTS_FAILED, done.stdout + done.stderr
    assert "SKIPPED NOT ALLOWED tests/test_inner.py" in done.stdout


def test_a_skip_stays_a_skip_outside_ci(tmp_path):
    done = _run(tmp_path, None, SKIPPING)
    assert done.returncode == pytest.ExitCode.OK, done.stdout + done.stderr
    assert "1 skipped" in done.stdout and "NOT ALLOWED" not in done.stdout


def test_an_allowed_skip_passes_in_ci(tmp_path):
    opening = "ALLOWED_SKIPS: dict[str, str] = {"
    assert opening in CONFTEST.read_text()
    conftest = CONFTEST.read_text().replace(
        opening, opening + "\n    'tests/test_inner.py::test_gone': 'allowed here',")
    done = _run(tmp_path, "true", SKIPPING, conftest)
    assert done.returncode == pytest.ExitCode.OK, done.stdout + done.stderr
    assert "1 skipped" in done.stdout
