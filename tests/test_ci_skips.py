"""tests/conftest.py: with CI=true a skip off the allow-list fails the run (exit status 1)."""

from __future__ import annotations

from pathlib import Path

import pytest
from inner_suite import CONFTEST, run_inner_suite


def _run(tmp_path: Path, ci: str | None, body: str, conftest: str | None = None,
         options: tuple[str, ...] = ()):
    return run_inner_suite(tmp_path, body, conftest=conftest, ci=ci, options=options)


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
