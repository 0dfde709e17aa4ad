"""The suite's own parallel run (pyproject.toml: ``-n 2 --dist loadgroup``, tests/conftest.py):
the tests of one ``xdist_group`` run on one worker (so a module-scoped run or a shared study
is made once), and the long work is handed out first. Checked on an inner suite with the
real conftest."""

from __future__ import annotations

from pathlib import Path

from inner_suite import run_inner_suite

INNER = '''
import os
import pytest

def _log(name):
    with open(os.environ["ORDER_LOG"], "a") as log:
        log.write(f"{os.environ['PYTEST_XDIST_WORKER']} {name}\\n")

@pytest.mark.parametrize("k", range(4))
def test_short(k):
    _log(f"short{k}")

@pytest.mark.xdist_group("shared")
@pytest.mark.parametrize("k", range(4))
def test_grouped(k):
    _log(f"grouped{k}")

@pytest.mark.slow
def test_slow():
    _log("slow")
'''


def _run(tmp_path: Path) -> list[tuple[str, str]]:
    log = tmp_path / "order.log"
    done = run_inner_suite(
        tmp_path, INNER, env={"ORDER_LOG": str(log)},
        options=("-p", "xdist", "-n", "2", "--dist", "loadgroup", "--no-loadscope-reorder"),
        pyproject='[tool.pytest.ini_options]\n'
                  'markers = ["slow: long", "xdist_group(name): one worker"]\n')
    assert done.returncode == 0, done.stdout + done.stderr
    return [tuple(line.split()) for line in log.read_text().splitlines()]


def test_a_group_runs_on_one_worker_and_long_work_goes_first(tmp_path):
    runs = _run(tmp_path)
    assert sorted(name for _, name in runs) == sorted(
        [f"short{k}" for k in range(4)] + [f"grouped{k}" for k in range(4)] + ["slow"])
    grouped = [(worker, name) for worker, name in runs if name.startswith("grouped")]
    assert len({worker for worker, _ in grouped}) == 1, runs  # one worker ran the group
    assert [name for _, name in grouped] == [f"grouped{k}" for k in range(4)]  # in a row
    # each worker's first test is one of the long ones (the group, or the slow test)
    first = {}
    for worker, name in runs:
        first.setdefault(worker, name)
    assert all(not name.startswith("short") for name in first.values()), runs
