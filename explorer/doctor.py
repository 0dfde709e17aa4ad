"""``explorer doctor``: what is installed and working, one line per component.

Each check does a small real piece of work rather than only looking for files: Ipopt solves
a tiny nonlinear programme and CBMC proves one tiny C program and refutes another. Heavy
libraries are imported inside the checks, so a broken part shows up as one FAILED line.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import math
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from explorer import tools
from explorer.errors import SETUP_COMMAND, MissingToolError

Status = Literal["OK", "MISSING", "FAILED"]

CBMC_TIMEOUT_S = 60.0

# A property that holds and one that does not; CBMC must prove the first (exit 0) and
# refute the second (exit 10) - a checker that says "successful" to everything is broken.
CBMC_HOLDS = """\
int main(void) {
  int x;
  __CPROVER_assume(x > -100 && x < 100);
  int y = x * x;
  __CPROVER_assert(y >= 0 && y < 10000, "square stays in range");
  return 0;
}
"""
CBMC_FAILS = """\
int main(void) {
  int x;
  __CPROVER_assume(x > -100 && x < 100);
  __CPROVER_assert(x * x < 9000, "false for |x| >= 95");
  return 0;
}
"""

# min (x-1)^2 + (y-2)^2  s.t.  x^2 + y^2 <= 1: optimum at (1, 2)/sqrt(5), value 6 - 2 sqrt(5).
IPOPT_EXPECTED_OPTIMUM = 6.0 - 2.0 * math.sqrt(5.0)


@dataclass(frozen=True)
class Component:
    """One line of the doctor's report."""

    name: str
    status: Status
    version: str = ""
    detail: str = ""
    fix: str = ""
    required: bool = True

    @property
    def ok(self) -> bool:
        return self.status == "OK"

    def line(self) -> str:
        text = f"{self.status:<8} {self.name:<11} {self.version or '-':<14}"
        if self.detail:
            text += f" {self.detail}"
        if not self.ok and self.fix:
            text += f"  [fix: {self.fix}]"
        return text.rstrip()


@dataclass(frozen=True)
class CbmcRun:
    """Outcome of one CBMC run on a C source: exit code and the verdict line."""

    returncode: int
    verdict: str
    output: str


# --- Python and packages --------------------------------------------------------------------
def check_python() -> Component:
    version = ".".join(str(part) for part in sys.version_info[:3])
    if sys.version_info[:2] == (3, 11):
        return Component("Python", "OK", version, sys.executable)
    return Component(
        "Python",
        "FAILED",
        version,
        "explorer needs Python 3.11",
        fix=f"install python3.11, then {SETUP_COMMAND}",
    )


def check_package(name: str, module: str, distribution: str | None = None) -> Component:
    """Import MODULE and report the installed version of its distribution."""
    try:
        version = importlib.metadata.version(distribution or name)
    except importlib.metadata.PackageNotFoundError:
        return Component(name, "MISSING", detail="not installed", fix=SETUP_COMMAND)
    try:
        with tools.quiet_c_output():
            importlib.import_module(module)
    except Exception as error:  # noqa: BLE001 - any import failure is this line's FAILED
        return Component(name, "FAILED", version, f"import {module}: {error}", SETUP_COMMAND)
    return Component(name, "OK", version)


# name, module to import, distribution name
PACKAGES: tuple[tuple[str, str, str], ...] = (
    ("torch", "torch", "torch"),
    ("pybullet", "pybullet", "pybullet"),
    ("numpy", "numpy", "numpy"),
    ("pyomo", "pyomo.environ", "pyomo"),
    ("onnxruntime", "onnxruntime", "onnxruntime"),  # --model PATH.onnx
    ("onnx", "onnx", "onnx"),  # reading and exporting ONNX models
    ("dask", "dask", "dask"),  # --scheduler ADDRESS
    ("distributed", "distributed", "distributed"),
    ("cma", "cma", "cma"),  # explorer corners (CMA-ES)
    ("viser", "viser", "viser"),
    ("jupyterlab", "jupyterlab", "jupyterlab"),
    ("ipywidgets", "ipywidgets", "ipywidgets"),
    ("anywidget", "anywidget", "anywidget"),  # the notebook's heatmap widget
)


# --- Ipopt ----------------------------------------------------------------------------------
def solve_tiny_nlp() -> float:
    """Solve the tiny NLP with Pyomo's cyipopt; return the optimal objective value."""
    import pyomo.environ as pyo

    model = pyo.ConcreteModel()
    model.x = pyo.Var(initialize=0.0)
    model.y = pyo.Var(initialize=0.0)
    model.obj = pyo.Objective(expr=(model.x - 1.0) ** 2 + (model.y - 2.0) ** 2)
    model.disc = pyo.Constraint(expr=model.x**2 + model.y**2 <= 1.0)
    result = pyo.SolverFactory("cyipopt").solve(model, options={"print_level": 0, "sb": "yes"})
    condition = str(result.solver.termination_condition)
    if condition != "optimal":
        raise RuntimeError(f"termination condition {condition}")
    return float(pyo.value(model.obj))


def check_ipopt() -> Component:
    available, reason = tools.ipopt_available()
    if not available:
        return Component("Ipopt", "MISSING", detail=reason, fix=SETUP_COMMAND)
    version = reason.split()[1]
    try:
        optimum = solve_tiny_nlp()
    except Exception as error:  # noqa: BLE001 - a solver crash is a FAILED line
        return Component("Ipopt", "FAILED", version, f"tiny NLP: {error}", SETUP_COMMAND)
    if abs(optimum - IPOPT_EXPECTED_OPTIMUM) > 1e-6:
        detail = f"tiny NLP optimum {optimum:.9f}, expected {IPOPT_EXPECTED_OPTIMUM:.9f}"
        return Component("Ipopt", "FAILED", version, detail, SETUP_COMMAND)
    return Component("Ipopt", "OK", version, "via Pyomo cyipopt; tiny NLP optimum correct")


# --- CBMC -----------------------------------------------------------------------------------
def tool_version(path: Path) -> str:
    """First line of ``PATH --version``; empty when the tool does not run."""
    try:
        done = subprocess.run(
            [str(path), "--version"], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    lines = done.stdout.strip().splitlines()
    return lines[0].strip() if done.returncode == 0 and lines else ""


def sat_backend() -> tuple[list[str], str]:
    """CBMC options for the SAT solver in use, and its description."""
    try:
        kissat = tools.kissat_path()
    except MissingToolError:
        return [], "SAT: minisat (built in)"
    version = tool_version(kissat)
    if not version:
        return [], f"SAT: minisat (built in; {kissat} does not run)"
    return ["--external-sat-solver", str(kissat)], f"SAT: kissat {version} ({kissat})"


def run_cbmc(source: str, extra_args: list[str] | None = None) -> CbmcRun:
    """Run CBMC on a C source text; exit 0 = all properties hold, 10 = one fails."""
    cbmc = tools.cbmc_path()
    with tempfile.TemporaryDirectory(prefix="explorer-doctor-") as tmp:
        program = Path(tmp) / "check.c"
        program.write_text(source)
        done = subprocess.run(
            [str(cbmc), *(extra_args or []), str(program)],
            capture_output=True,
            text=True,
            timeout=CBMC_TIMEOUT_S,
            check=False,
            cwd=tmp,
        )
    output = done.stdout + done.stderr
    verdicts = [line for line in output.splitlines() if line.startswith("VERIFICATION")]
    return CbmcRun(done.returncode, verdicts[-1] if verdicts else "", output)


def check_cbmc() -> Component:
    try:
        cbmc = tools.cbmc_path()
    except MissingToolError:
        detail = f"cbmc not in {tools.tools_dir() / 'bin'} nor on PATH"
        return Component("CBMC", "MISSING", detail=detail, fix=SETUP_COMMAND)
    version = tool_version(cbmc).split(" ")[0]
    if not version:
        return Component("CBMC", "FAILED", detail=f"{cbmc} --version fails", fix=SETUP_COMMAND)
    sat_args, sat_text = sat_backend()
    try:
        holds = run_cbmc(CBMC_HOLDS, sat_args)
        fails = run_cbmc(CBMC_FAILS, sat_args)
    except subprocess.TimeoutExpired:
        return Component("CBMC", "FAILED", version, "tiny check timed out", SETUP_COMMAND)
    problems = []
    if (holds.returncode, holds.verdict) != (0, "VERIFICATION SUCCESSFUL"):
        problems.append(f"true property: exit {holds.returncode} {holds.verdict!r}")
    if (fails.returncode, fails.verdict) != (10, "VERIFICATION FAILED"):
        problems.append(f"false property: exit {fails.returncode} {fails.verdict!r}")
    if problems:
        return Component("CBMC", "FAILED", version, "; ".join(problems), SETUP_COMMAND)
    # what `explorer verify` uses by default (its SAT back end differs from this check's)
    from explorer.verify import backend_summary

    try:
        verify_text = backend_summary()
    except MissingToolError as error:  # pragma: no cover - cbmc ran just above
        verify_text = f"verify: {error}"
    return Component(
        "CBMC", "OK", version, f"{sat_text}; proves and refutes ({cbmc}); {verify_text}"
    )


# --- all ------------------------------------------------------------------------------------
def _package_check(name: str) -> Callable[[], Component]:
    spec = next(spec for spec in PACKAGES if spec[0] == name)
    return lambda: check_package(*spec)


def checks() -> list[Callable[[], Component]]:
    """The checks in report order: the numerical stack (with the ONNX models, a Dask
    cluster and the corner-case search), the solvers, then the UI parts."""
    return [
        check_python,
        *(_package_check(name) for name in ("torch", "pybullet", "numpy", "pyomo",
                                            "onnxruntime", "onnx", "dask", "distributed",
                                            "cma")),
        check_ipopt,
        check_cbmc,
        *(_package_check(name)
          for name in ("viser", "jupyterlab", "ipywidgets", "anywidget")),
    ]


def check_all() -> list[Component]:
    """Run every check; never raises for a missing or broken part."""
    tools.configure_environment()
    return [check() for check in checks()]


def all_required_ok(components: list[Component]) -> bool:
    return all(component.ok for component in components if component.required)
