"""The notebooks run top to bottom under nbval at the ``ci`` scale, and stay stripped in git.

``pytest --nbval-lax`` executes every cell; cells marked ``# NBVAL_CHECK_OUTPUT`` must
reproduce their saved output (after ``nbconfig/nbval_sanitize.cfg``); other cells pass when
they raise nothing (their asserts are the checks). The scale comes from
``EXPLORER_NOTEBOOK_SCALE=ci``; studies are written to a temporary folder.

This file runs nbval in a child pytest so that a plain ``pytest`` covers the notebooks;
the same can be run directly::

    EXPLORER_NOTEBOOK_SCALE=ci pytest --nbval-lax --nbval-current-env \\
        --nbval-sanitize-with nbconfig/nbval_sanitize.cfg notebooks/
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

pytest.importorskip("nbval")
nbformat = pytest.importorskip("nbformat")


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


@pytest.mark.timeout(900)
@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_under_nbval(notebook, tmp_path):
    env = {
        **os.environ,
        "EXPLORER_NOTEBOOK_SCALE": "ci",
        "EXPLORER_STUDY_DIR": str(tmp_path / "studies"),
    }
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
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
