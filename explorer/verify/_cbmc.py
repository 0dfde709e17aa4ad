"""Running CBMC on one harness: command line, time limit, verdict and counterexample values.

The SAT back end (``backend()``, also for ``explorer doctor`` and the report): ``auto`` picks
CaDiCaL (``--external-sat-solver``, installed by the set-up script) with its ``--unsat``
preset for the fixed-point program (``cadical-unsat``; a VERIFIED cell is an unsatisfiable
formula; on four GEM cells the preset needs 0.56-0.78 of CaDiCaL's default CPU, which needs
0.5-0.8 of MiniSat's; docs/results.md), else CBMC's built-in MiniSat (1.3-1.7x faster
than kissat there); and kissat for the double program (where MiniSat timed out and kissat
did not). ``cadical`` (CaDiCaL's default preset) and ``minisat`` stay selectable.
A run gets its own process group, so a time-out kills CBMC and the SAT solver it started;
the time limit is CPU seconds of the group, so time spent waiting for a core does not
count (a verdict near the limit still depends on the machine's speed).
Verdicts come from ``--json-ui``: CBMC's
exit status 0 (all properties hold) or 10 (one fails) together with the properties'
statuses; anything else is ERROR, and so is a run in which CBMC warned that it ignored a
typecast (it leaves that value free, so neither verdict would mean anything).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import signal
import struct
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import psutil

from explorer import tools
from explorer.errors import SETUP_COMMAND, MissingToolError

Result = Literal["VERIFIED", "FAILED", "TIMEOUT", "ERROR"]
C_DIR = Path(__file__).resolve().parent.parent / "c"
"""Package data: ``explorer_cbmc.h``."""

BASE_OPTIONS = ["--no-standard-checks", "--slice-formula", "--stop-on-fail"]


@dataclass(frozen=True)
class Backend:
    """The SAT solver CBMC uses: its name, version and the CBMC options that select it."""

    name: str
    version: str
    options: tuple[str, ...]

    @property
    def description(self) -> str:
        return f"{self.name} {self.version}".strip()


def _first_line(path: Path, *args: str) -> str:
    try:
        done = subprocess.run(
            [str(path), *args], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    lines = done.stdout.strip().splitlines()
    return lines[0].strip() if done.returncode == 0 and lines else ""


def cbmc_version() -> str:
    """``cbmc --version`` (raises MissingToolError when CBMC is not installed)."""
    cbmc = tools.cbmc_path()
    version = _first_line(cbmc, "--version")
    if not version:
        raise MissingToolError("cbmc", fix=SETUP_COMMAND, detail=f"{cbmc} does not run")
    return version


BACKENDS = ("auto", "cadical-unsat", "cadical", "kissat", "minisat")
EXTERNAL = {"cadical": tools.cadical_path, "kissat": tools.kissat_path}
"""External SAT solvers CBMC runs on a DIMACS file, and where to find each."""
PRESETS = {"cadical-unsat": ("cadical", ("--unsat",))}
"""Back ends that are an external solver with options: name -> (solver, its options).
``--unsat`` is CaDiCaL's preset of its search heuristics for unsatisfiable formulas (a
VERIFIED cell is one); the solver stays complete, so the verdicts mean what they mean."""


def _with_arguments(path: Path, arguments: tuple[str, ...]) -> Path:
    """An executable that runs ``path`` with ``arguments`` before CBMC's file argument.

    CBMC runs its ``--external-sat-solver`` value as one program name (no arguments), so a
    preset needs a two-line shell script; it is written once per content (its name is the
    hash of its text) into a folder of the temporary directory, atomically."""
    text = "#!/bin/sh\nexec " + " ".join(shlex.quote(a) for a in (str(path), *arguments)) + ' "$@"\n'
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"explorer-sat-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    script = folder / f"{path.name}-{digest}.sh"
    if not script.is_file():
        partial = folder / f".{script.name}.{os.getpid()}"
        partial.write_text(text)
        partial.chmod(0o755)
        os.replace(partial, script)
    return script


def _external(name: str) -> Backend | None:
    """The external solver ``name`` (or preset) if it is installed and runs, else None."""
    solver, arguments = PRESETS.get(name, (name, ()))
    try:
        path = EXTERNAL[solver]()
    except MissingToolError:
        return None
    version = _first_line(path, "--version")
    if not version:
        return None
    command = _with_arguments(path, arguments) if arguments else path
    return Backend(name, version, ("--external-sat-solver", str(command)))


AUTO = {"fixed": "cadical-unsat", "double": "kissat"}
"""What ``auto`` picks for each arithmetic (when installed; MiniSat otherwise)."""


def backend(name: str = "auto", arithmetic: str = "fixed") -> Backend:
    """The SAT back end: ``cadical-unsat``, ``cadical`` or ``kissat`` (external), ``minisat``
    (built in) or ``auto`` (``AUTO``: CaDiCaL with its ``--unsat`` preset for the
    fixed-point program, kissat for the double program, each when installed, MiniSat
    otherwise). A solver named explicitly must be installed."""
    if name not in BACKENDS:
        raise ValueError(f"unknown SAT back end {name!r}; choose {', '.join(BACKENDS)}")
    if name == "minisat":
        return Backend("minisat", "(built in)", ())
    wanted = name if name != "auto" else AUTO.get(arithmetic, "cadical-unsat")
    found = _external(wanted)
    if found is not None:
        return found
    if name != "auto":
        solver = PRESETS.get(name, (name, ()))[0]
        EXTERNAL[solver]()  # raises MissingToolError (with the set-up command) when absent
        raise MissingToolError(solver, fix=SETUP_COMMAND, detail="does not run")
    return Backend("minisat", "(built in)", ())


@dataclass
class Outcome:
    """What one CBMC run said."""

    result: Result
    seconds: float
    failed_property: str | None = None
    failed_description: str | None = None
    values: dict[str, float] = field(default_factory=dict)  # main's nondet choices
    message: str = ""
    cpu_seconds: float = 0.0  # CBMC, goto tools and the SAT solver together
    phases: dict[str, float] = field(default_factory=dict)  # PHASE_OPTIONS: CBMC's own timers


WALL_FACTOR = 4.0
"""A run is also stopped after this many times its CPU limit in wall-clock seconds (plus
a minute): a backstop for a starved machine, far past what the CPU limit allows when a core
is free."""
POLL_SECONDS = 0.25


def group_cpu_seconds(process: psutil.Process) -> float:
    """CPU seconds of ``process``, of the children it has reaped (CBMC waits for its SAT
    solver) and of its live descendants (the solver while it runs)."""
    try:
        times = process.cpu_times()
        total = times.user + times.system + times.children_user + times.children_system
        children = process.children(recursive=True)
    except psutil.Error:
        return 0.0
    for child in children:
        try:
            times = child.cpu_times()
        except psutil.Error:
            continue
        total += times.user + times.system
    return total


def _run(
    command: list[str], cpu_limit: float, cwd: Path, log
) -> tuple[int | None, str, str, float]:
    """Run in a new process group; kill the whole group when it has used ``cpu_limit``
    CPU seconds (CBMC and its SAT solver together), so a time-out does not depend on how
    busy the machine is (``WALL_FACTOR`` bounds the wall-clock time as a backstop).

    Returns (exit status or None when timed out, stdout, stderr, CPU seconds of the process
    and the children it waited for, e.g. the SAT solver; at a time-out, the last reading of
    the group's CPU). Output goes through temporary files, and ``os.wait4`` reaps the
    process to read its resource usage.
    """
    with tempfile.TemporaryFile("w+") as out_file, tempfile.TemporaryFile("w+") as err_file:
        process = subprocess.Popen(
            command, cwd=cwd, stdout=out_file, stderr=err_file, text=True,
            start_new_session=True,
        )
        watched = psutil.Process(process.pid)
        finished, timed_out = threading.Event(), threading.Event()
        used = [0.0]  # the watcher's last reading of the group's CPU seconds
        wall_limit = WALL_FACTOR * cpu_limit + 60.0

        def watch() -> None:
            started = time.monotonic()
            while not finished.wait(POLL_SECONDS):
                used[0] = max(used[0], group_cpu_seconds(watched))
                if used[0] >= cpu_limit or time.monotonic() - started >= wall_limit:
                    timed_out.set()
                    try:
                        os.killpg(process.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    return

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            _, status, usage = os.wait4(process.pid, 0)
        finally:
            finished.set()
            watcher.join()
        process.returncode = os.waitstatus_to_exitcode(status)
        try:  # the SAT solver may outlive CBMC in the group after a kill
            os.killpg(process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        cpu = usage.ru_utime + usage.ru_stime
        out_file.seek(0)
        err_file.seek(0)
        out, err = out_file.read(), err_file.read()
    if timed_out.is_set():
        log.write(f"$ {' '.join(command)}\n(stopped after {used[0]:.0f} CPU s, limit "
                  f"{cpu_limit:.0f})\n")
        return None, out, err, used[0]
    log.write(f"$ {' '.join(command)}\n(exit {process.returncode}, {cpu:.1f} CPU s)\n{err}\n")
    return process.returncode, out, err, cpu


def run(
    harness: Path,
    *,
    mode: str = "assume",
    timeout: float = 300.0,
    sat: Backend | None = None,
    extra_options: list[str] | None = None,
) -> Outcome:
    """Check ``harness`` (a .c file); writes ``NAME.log`` and ``NAME.json`` beside it.

    ``timeout``: CPU seconds for the whole check (goto tools, CBMC and the SAT solver)."""
    cbmc = tools.cbmc_path()
    sat = sat or backend()
    harness = Path(harness).resolve()
    workdir = harness.parent
    stem = harness.stem
    include = ["-I", str(C_DIR)]
    start = time.monotonic()
    cpu = 0.0
    with open(workdir / f"{stem}.log", "w") as log:
        if mode == "contract":
            goto_cc, goto_instrument = tools.goto_cc_path(), tools.goto_instrument_path()
            compiled, instrumented = workdir / f"{stem}.gb", workdir / f"{stem}.dfcc.gb"
            steps = [
                [str(goto_cc), *include, str(harness), "-o", str(compiled)],
                [str(goto_instrument), "--dfcc", "main", "--replace-call-with-contract",
                 "explorer_perceive", str(compiled), str(instrumented)],
            ]
            for step in steps:
                code, out, err, used = _run(step, max(timeout - cpu, 1.0), workdir, log)
                cpu += used
                if code is None:
                    return Outcome("TIMEOUT", time.monotonic() - start, cpu_seconds=cpu)
                if code != 0:
                    text = (err or out).strip().splitlines()
                    return Outcome("ERROR", time.monotonic() - start,
                                   message=f"{Path(step[0]).name}: {text[-1] if text else code}")
            target = [str(instrumented)]
        else:
            target = [*include, str(harness)]
        command = [
            str(cbmc), *target, *BASE_OPTIONS, *(extra_options or []), *sat.options,
            "--trace", "--json-ui",
        ]
        code, out, err, used = _run(command, max(timeout - cpu, 1.0), workdir, log)
        cpu += used
        seconds = time.monotonic() - start
        (workdir / f"{stem}.json").write_text(out)
    if code is None:
        return Outcome("TIMEOUT", seconds, cpu_seconds=cpu)
    outcome = parse(out, code, seconds, err)
    outcome.cpu_seconds = cpu
    return outcome


PHASE_OPTIONS = ["--verbosity", "8"]
"""CBMC options that make ``--json-ui`` report its phase times (``Outcome.phases``)."""
_PHASE = re.compile(r"^Runtime (Symex|Convert SSA|Solver|decision procedure): ([0-9.eE+-]+)s$")


def phase_seconds(messages: list) -> dict[str, float]:
    """CBMC's ``Runtime PHASE: Ts`` messages (with PHASE_OPTIONS) as {phase: seconds}:
    ``symex`` and ``convert ssa`` build the formula, ``solver`` solves it."""
    phases: dict[str, float] = {}
    for m in messages:
        match = _PHASE.match(str(m.get("messageText", ""))) if isinstance(m, dict) else None
        if match:
            phases[match.group(1).lower()] = float(match.group(2))
    return phases


def _cbmc_json(harness: Path, options: list[str], timeout: float) -> list:
    """CBMC's ``--json-ui`` messages for ``harness`` with ``options`` (ERROR if it fails)."""
    harness = Path(harness).resolve()
    command = [str(tools.cbmc_path()), "-I", str(C_DIR), str(harness), *BASE_OPTIONS,
               *options, "--json-ui"]
    with open(os.devnull, "w") as log:
        code, out, err, _ = _run(command, timeout, harness.parent, log)
    if code not in (0, 10):
        raise RuntimeError(f"cbmc {' '.join(options)} on {harness.name}: exit {code}: "
                           + ((err or out).strip().splitlines() or [""])[-1])
    return json.loads(out) if out.strip() else []


def property_names(harness: Path, timeout: float = 120.0) -> dict[str, str]:
    """The harness's assertions as {CBMC property name: description} (``--property NAME``
    checks one alone)."""
    messages = _cbmc_json(harness, ["--show-properties"], timeout)
    return {p["name"]: p.get("description", "") for m in messages if isinstance(m, dict)
            for p in m.get("properties", [])}


def formula_size(harness: Path, options: list[str] | None = None,
                 timeout: float = 300.0) -> tuple[int, int]:
    """(variables, clauses) of the CNF CBMC hands the SAT solver for ``harness`` (with
    ``options``, e.g. ``--property NAME``): the ``p cnf`` line of its ``--dimacs`` output."""
    with tempfile.TemporaryDirectory() as folder:
        cnf = Path(folder) / "formula.cnf"
        _cbmc_json(harness, [*(options or []), "--dimacs", "--outfile", str(cnf)], timeout)
        with open(cnf) as text:
            for line in text:
                if line.startswith("p cnf "):
                    variables, clauses = line.split()[2:4]
                    return int(variables), int(clauses)
    raise RuntimeError(f"no 'p cnf' line in CBMC's DIMACS output for {harness}")


IGNORED_CAST = "ignoring typecast"
IGNORED_CAST_MESSAGE = (
    "CBMC ignored a type conversion it cannot encode (e.g. between fixed point and floating "
    "point) and left its result unconstrained: the harness is not the program it claims to be"
)
"""CBMC's warning for a cast its bit-vector back end does not support, and our ERROR text."""


def parse(out: str, code: int, seconds: float, err: str = "") -> Outcome:
    """Verdict and counterexample from CBMC's ``--json-ui`` output and exit status."""
    try:
        messages = json.loads(out)
    except json.JSONDecodeError:
        tail = (err or out).strip().splitlines()
        last = tail[-1] if tail else "no output"
        return Outcome("ERROR", seconds, message=f"exit {code}: {last}")
    errors = [m["messageText"] for m in messages
              if isinstance(m, dict) and m.get("messageType") == "ERROR"]
    ignored = [m for m in messages
               if isinstance(m, dict) and IGNORED_CAST in str(m.get("messageText", ""))]
    if ignored:  # the value cast is left free: any verdict would be about another program
        return Outcome("ERROR", seconds, message=IGNORED_CAST_MESSAGE)
    results = [p for m in messages if isinstance(m, dict) and "result" in m for p in m["result"]]
    # with --stop-on-fail the failed property comes as a message of its own
    results += [m for m in messages if isinstance(m, dict) and "property" in m and "status" in m]
    failed = [p for p in results if str(p.get("status")).lower() in ("failure", "failed")]
    status = next((m["cProverStatus"] for m in messages
                   if isinstance(m, dict) and "cProverStatus" in m), None)
    phases = phase_seconds(messages)
    if code == 0 and status == "success" and not failed:
        return Outcome("VERIFIED", seconds, phases=phases)
    if code == 10 and failed:
        prop = failed[0]
        return Outcome(
            "FAILED", seconds, prop.get("property"), prop.get("description"),
            trace_values(prop.get("trace", [])), phases=phases,
        )
    detail = "; ".join(errors) or (err.strip().splitlines() or [f"exit {code}"])[-1]
    return Outcome("ERROR", seconds, message=f"exit {code}: {detail}")


WITNESS_NAMES = {
    "state_x": "x", "state_y": "y", "state_theta": "theta", "percept_d": "d", "percept_psi": "psi",
}
"""Variables of the harness's ``main`` that hold the nondeterministic choices."""


def _double(value: dict) -> float | None:
    bits = value.get("binary")
    if isinstance(bits, str) and len(bits) == 64 and set(bits) <= {"0", "1"}:
        return struct.unpack(">d", int(bits, 2).to_bytes(8, "big"))[0]
    try:
        return float(value.get("data"))
    except (TypeError, ValueError):
        return None


def trace_values(trace: list[dict]) -> dict[str, float]:
    """The first assignment in ``main`` of each witness variable, as x, y, theta, d, psi."""
    values: dict[str, float] = {}
    for step in trace:
        if step.get("stepType") != "assignment" or step.get("hidden"):
            continue
        location = step.get("sourceLocation") or {}
        if location.get("function") != "main":
            continue
        name = WITNESS_NAMES.get(step.get("lhs"))
        if name is not None and name not in values:
            number = _double(step.get("value") or {})
            if number is not None:
                values[name] = number
    return values


def backend_summary() -> str:
    """One line for ``explorer doctor``: the SAT back end ``explorer verify`` uses by default."""
    from explorer.verify._harness import HarnessOptions

    fixed = HarnessOptions()
    double = HarnessOptions(arithmetic="double")
    return (
        f"verify: {fixed.name} with SAT {backend('auto', 'fixed').description} (default); "
        f"{double.name} with SAT {backend('auto', 'double').description}"
    )
