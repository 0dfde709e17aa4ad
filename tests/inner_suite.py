"""Run a small pytest suite in a child process with the project's real conftest (or a
variant of it): the tests of the suite's own machinery (CI skips, the parallel run) use it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

CONFTEST = Path(__file__).with_name("conftest.py")


def run_inner_suite(tmp_path: Path, body: str, *, conftest: str | None = None,
                    ci: str | None = None, options: tuple[str, ...] = (),
                    env: dict[str, str] | None = None,
                    pyproject: str | None = None) -> subprocess.CompletedProcess:
    """``pytest tests`` in ``tmp_path`` over ``tests/test_inner.py`` = ``body``; ``CI`` is
    unset unless ``ci`` is given."""
    suite = tmp_path / "tests"
    suite.mkdir()
    (suite / "conftest.py").write_text(conftest or CONFTEST.read_text())
    (suite / "test_inner.py").write_text(body)
    if pyproject is not None:
        (tmp_path / "pyproject.toml").write_text(pyproject)
    child_env = {k: v for k, v in os.environ.items() if k != "CI"}
    # the inner suite needs no plugin but those it names: importing the installed ones
    # (nbval, hypothesis) took 7 of the child's 7.5 CPU seconds
    child_env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    child_env.update(env or {})
    if ci is not None:
        child_env["CI"] = ci
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *options, "tests"],
        cwd=tmp_path, env=child_env, capture_output=True, text=True, timeout=120, check=False,
    )
