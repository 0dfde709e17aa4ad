"""The notebooks run top to bottom under nbval at the ``ci`` scale, and stay stripped in git.

``pytest --nbval-lax`` executes every cell; cells marked ``# NBVAL_CHECK_OUTPUT`` must
reproduce their saved output (after ``nbconfig/nbval_sanitize.cfg``); other cells pass when
they raise nothing (their asserts are the checks). The scale comes from
``EXPLORER_NOTEBOOK_SCALE=ci``; studies are written to the worker's ``ci`` study folder
(``ci_studies`` in tests/conftest.py). Tests that share a notebook's study are in its
``xdist_group`` (one worker runs them one after another, in either order): whichever runs
first computes the steps and the other finds them (notebook 03 and its run-again test;
notebook 02 and tests/test_pipeline_run.py's study of the same scale).

This file runs nbval in a child pytest so that a plain ``pytest`` covers the notebooks;
the same can be run directly::

    EXPLORER_NOTEBOOK_SCALE=ci pytest --nbval-lax --nbval-current-env \\
        --nbval-sanitize-with nbconfig/nbval_sanitize.cfg notebooks/
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

pytest.importorskip("nbval")
nbformat = pytest.importorskip("nbformat")

CHILD_PLUGINS = [pin for pin in tomllib.loads((ROOT / "pyproject.toml").read_text())
                 ["tool"]["pytest"]["ini_options"]["required_plugins"]
                 if pin.startswith(("nbval==", "pytest-timeout=="))]
"""The child pytest's plugins, at the versions pyproject.toml requires."""


def test_the_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    assert names == ["01_lane_keeping.ipynb", "02_crop_rows.ipynb", "03_bring_your_own.ipynb",
                     "04_your_own_model.ipynb"]


def test_outputs_are_stripped_except_checked_cells():
    sys.path.insert(0, str(ROOT / "nbconfig"))
    try:
        import strip_outputs
    finally:
        sys.path.pop(0)
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        checked = [c for c in nb.cells if strip_outputs.checked(c)]
        assert checked, f"{path.name} has no checked cell"
        assert all(c.outputs for c in checked), f"{path.name}: a checked cell has no output"
        assert not strip_outputs.strip(nb), (
            f"{path.name} holds outputs: run python nbconfig/strip_outputs.py {path}"
        )


@pytest.mark.slow
@pytest.mark.xdist_group("byo-ci-study")
def test_notebook_03_run_again_reuses_its_steps(monkeypatch, ci_studies):
    """Restart + Run All: the second run of notebook 03's cells calls no command again (the
    abstraction and CBMC come from their step folders). It shares nbval's study folder: run
    first, it computes the steps nbval's run of 03 reuses; run after it, it removes them
    first, so the first run here always computes every step."""
    import contextlib
    import io
    import shutil

    from explorer.ui.study import SCALE_VARIABLE

    monkeypatch.setenv(SCALE_VARIABLE, "ci")
    monkeypatch.setenv("EXPLORER_STUDY_DIR", str(ci_studies))
    shutil.rmtree(ci_studies / "byo-ci" / "steps", ignore_errors=True)  # the notebook's folder
    nb = nbformat.read(ROOT / "notebooks" / "03_bring_your_own.ipynb", as_version=4)
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    last = next(k for k, source in enumerate(code) if '"verify"' in source)
    commands: list[list[str]] = []

    def counted(command):
        return lambda args: commands.append(args) or command(args)

    def run_all() -> str:  # a fresh kernel: a new namespace, the same study folder
        namespace: dict = {}
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            for k, source in enumerate(code[: last + 1]):
                source = "\n".join(line for line in source.splitlines()
                                   if not line.startswith("%"))
                exec(source, namespace)  # noqa: S102 - the notebook's own cells
                if k == 0:
                    namespace["explorer"] = counted(namespace["explorer"])
        return printed.getvalue()

    first = run_all()
    assert [a[0] for a in commands] == ["import", "abstract", "precision", "verify"], first
    commands.clear()
    second = run_all()
    assert commands == [], second
    assert "(reused)" in second and "reused abstract-" in second
    result = re.compile(r"^cell \S+ radius \S+ -> (\w+)", re.MULTILINE)
    assert result.findall(second) == result.findall(first) != []  # the same CBMC result


STUDY_GROUPS = {"02_crop_rows": "agbot-ci-study", "03_bring_your_own": "byo-ci-study"}
"""Notebooks whose study folder another test shares (tests/test_pipeline_run.py's study and
explorer run; the run-again test above): each group runs on one worker, one after another."""


def _nbval_case(notebook: Path):
    group = STUDY_GROUPS.get(notebook.stem)
    mark = pytest.mark.xdist_group(group) if group else pytest.mark.slow
    return pytest.param(notebook, id=notebook.stem, marks=mark)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("notebook", [_nbval_case(p) for p in NOTEBOOKS])
def test_notebook_runs_under_nbval(notebook, ci_studies):
    env = {
        **os.environ,
        "EXPLORER_NOTEBOOK_SCALE": "ci",
        "EXPLORER_STUDY_DIR": str(ci_studies),
        # the plugins the child needs, not every installed one (hypothesis: 2 CPU s a start)
        "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1",
    }
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "nbval",
            "-p",
            "timeout",
            "-o",
            f"required_plugins={' '.join(CHILD_PLUGINS)}",
            "-p",
            "no:cacheprovider",
            "--nbval-lax",
            "--nbval-current-env",
            "--nbval-sanitize-with",
            str(ROOT / "nbconfig" / "nbval_sanitize.cfg"),
            "--rootdir",
            str(ROOT),
            "-o",
            "addopts=",
            "-o",
            "testpaths=notebooks",
            str(notebook),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=880,
        check=False,
    )
    tail = (proc.stdout + proc.stderr)[-6000:]
    assert proc.returncode == 0, tail
    assert " passed" in proc.stdout and "failed" not in proc.stdout, tail


# ----------------------------------------------------------------------------- every scale
# The checked cells of the study notebooks must print the same at every scale of the one
# scale table (nbval compares their saved output at whatever scale the notebook runs). This
# runs them against each scale's configuration with an abstraction per partition made up
# from that configuration alone (no data, CNN, Ipopt or CBMC): seconds, not hours.
STUDY_NOTEBOOKS = {"01_lane_keeping": "gem", "02_crop_rows": "agbot"}


def _made_up_abstraction(study, partition: str, invariant: str | None = None) -> dict:
    from explorer.partition import parse_shape

    rows, cols = parse_shape(partition)
    invariant = invariant or "V1"
    precision = {name: {"value": 0.5, "n": 10} for name in study.test_names}
    verified = study.config.cbmc_cells != 0 and invariant == "V1"
    return {
        "invariant": invariant,
        "cells": [{"index": [i, j], "radius": 0.1, "radius_estimate": 0.12}
                  for i in range(rows) for j in range(cols)],
        "precision": precision,
        "cbmc": {"counts": {"VERIFIED": 1} if verified else {}},
    }


def checked_outputs(notebook: str, scale: str, monkeypatch, tmp_path) -> list[str]:
    """What each checked cell of ``notebook`` prints at ``scale`` (after its set-up cell)."""
    import contextlib
    import io

    from explorer.ui.study import SCALE_VARIABLE, Study

    monkeypatch.setenv(SCALE_VARIABLE, scale)
    monkeypatch.setenv("EXPLORER_STUDY_DIR", str(tmp_path))
    monkeypatch.setattr(Study, "abstraction", _made_up_abstraction)
    nb = nbformat.read(ROOT / "notebooks" / f"{notebook}.ipynb", as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    setup = "\n".join(line for line in code[0].source.splitlines() if not line.startswith("%"))
    namespace: dict = {}
    with contextlib.redirect_stdout(io.StringIO()):
        exec(setup, namespace)  # noqa: S102 - the notebook's own set-up cell
    outputs = []
    for cell in code:
        if cell.source.lstrip().startswith("# NBVAL_CHECK_OUTPUT"):
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                exec(cell.source, namespace)  # noqa: S102
            outputs.append(printed.getvalue())
    return outputs


def _saved_outputs(notebook: str) -> list[str]:
    nb = nbformat.read(ROOT / "notebooks" / f"{notebook}.ipynb", as_version=4)
    return ["".join(o.get("text", "") for o in c.outputs if o.output_type == "stream")
            for c in nb.cells
            if c.cell_type == "code" and c.source.lstrip().startswith("# NBVAL_CHECK_OUTPUT")]


@pytest.mark.parametrize("notebook", sorted(STUDY_NOTEBOOKS))
def test_checked_cells_hold_at_every_scale(notebook, monkeypatch, tmp_path):
    from explorer.pipeline.scales import SCALE_NAMES

    saved = _saved_outputs(notebook)
    for scale in SCALE_NAMES:
        printed = checked_outputs(notebook, scale, monkeypatch, tmp_path)
        assert printed == saved, f"{notebook} at scale {scale}: {printed} != saved {saved}"


def test_notebook_jobs_come_from_the_environment(monkeypatch):
    from explorer.errors import ExplorerError
    from explorer.ui.study import JOBS_VARIABLE, Study

    monkeypatch.delenv(JOBS_VARIABLE, raising=False)
    assert Study("agbot", "ci").jobs == 2
    monkeypatch.setenv(JOBS_VARIABLE, "1")
    assert Study("agbot", "ci").jobs == 1
    assert Study("agbot", "ci", jobs=3).jobs == 3  # an explicit value wins
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(JOBS_VARIABLE, bad)
        with pytest.raises(ExplorerError, match=f"{JOBS_VARIABLE}='{bad}'"):
            Study("agbot", "ci")


def test_notebook_03_runs_at_every_scale_name():
    # its per-cell sample count is looked up by scale: every scale must have one
    from explorer.pipeline.scales import SCALE_NAMES

    nb = nbformat.read(ROOT / "notebooks" / "03_bring_your_own.ipynb", as_version=4)
    source = next(c.source for c in nb.cells if "per_cell =" in c.source)
    line = next(line for line in source.splitlines() if line.startswith("per_cell ="))
    for scale in SCALE_NAMES:
        namespace = {"SCALE": scale}
        exec(line, namespace)  # noqa: S102
        assert namespace["per_cell"] > 0, scale
