"""Suite-wide pytest hooks: in CI (``CI=true``) a skip that is not on the allow-list fails the run.

The CI machine runs ``scripts/setup.sh`` first, so CBMC, Ipopt, chromium, playwright and every
Python dependency are there: a test that skips in CI has lost what it checks (a tool that
stopped installing, an import that broke), and a green run would hide it. Locally a skip
stays a skip. The allow-list names each test that may skip in CI and why.
"""

from __future__ import annotations

import os

import pytest

ALLOWED_SKIPS: dict[str, str] = {
    "tests/test_setup_script.py::test_cbmc_wrapper_is_relocatable":
        "on Debian 13 CBMC is the system package, not the private wrapper the test reads",
}
"""Node id -> why it may skip on the CI machine."""

_unexpected: list[tuple[str, str]] = []


@pytest.fixture(scope="session")
def ci_studies(tmp_path_factory):
    """One study folder for the ``ci``-scale studies of this worker (the notebooks' and
    tests/test_pipeline_run.py's): steps are keyed by their inputs, so a study that another
    test made already is found there instead of computed again. Tests that share a study
    are in one ``xdist_group``, so they run on the same worker."""
    return tmp_path_factory.mktemp("studies")


if os.environ.get("PYTEST_XDIST_WORKER"):
    # Two workers share the two cores: one thread each for OpenMP (torch) and BLAS, set
    # before anything imports them; subprocesses of a test inherit it. Two threads per worker
    # on two cores spin against each other.
    for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_variable, "1")
    # and the notebooks' studies run their steps in the kernel: a pool of two workers per
    # step would start torch and the scene's worlds again for every step, on cores that
    # the other test uses already
    os.environ.setdefault("EXPLORER_NOTEBOOK_JOBS", "1")


def weight(item) -> int:
    """How early an xdist worker should get ``item``: 0 for a test of an ``xdist_group``
    (the groups hold the tests that share an expensive run or study, the longest units of
    work), 1 for one marked ``slow``, 2 for the rest."""
    if any(item.iter_markers("xdist_group")):
        return 0
    return 1 if any(item.iter_markers("slow")) else 2


def pytest_collection_modifyitems(config, items) -> None:
    """Under xdist (``-n 2``, pyproject.toml) the longest work goes out first and the short
    tests fill in after it: the controller hands out work in collection order, so a long
    test handed out last would leave the other core idle until it ends. Run without xdist,
    the file order stays. No test depends on the order: every group's tests are order-free."""
    if hasattr(config, "workerinput"):  # inside an xdist worker: the order it reports
        items.sort(key=weight)  # stable: file order within each weight


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() == "true"


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def unexpected_skip(nodeid: str) -> bool:
    """A skip of this node (a test or a whole module) is not allowed in CI."""
    return nodeid not in ALLOWED_SKIPS


def _record(report) -> None:
    if report.skipped and in_ci() and unexpected_skip(report.nodeid):
        _unexpected.append((report.nodeid, _skip_reason(report)))


def pytest_collectreport(report) -> None:
    _record(report)  # a module-level skip (importorskip at import)


def pytest_runtest_logreport(report) -> None:
    if report.when in ("setup", "call"):
        _record(report)


def pytest_sessionfinish(session, exitstatus) -> None:
    if _unexpected and exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter) -> None:
    if not _unexpected:
        return
    terminalreporter.section("unexpected skips (CI=true): each fails the run")
    for nodeid, reason in _unexpected:
        terminalreporter.line(f"SKIPPED NOT ALLOWED {nodeid}: {reason}")
    terminalreporter.line("Install what the test needs (scripts/setup.sh) or, if the skip is "
                          "right on the CI machine, add it to ALLOWED_SKIPS in tests/conftest.py.")
