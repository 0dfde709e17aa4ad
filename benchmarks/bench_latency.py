"""How fast the quick answers come (a benchmark, not a test): the timings the tests used to assert.

    .venv/bin/python benchmarks/bench_latency.py            # all three
    .venv/bin/python benchmarks/bench_latency.py --skip-rerun

* ``unreachable scheduler``: ``get_executor(scheduler=...)`` on a port nobody listens on
  raises its clear error (goal: under 30 s);
* ``explorer run --scheduler`` to that port exits 2 with the error (goal: under 60 s);
* ``explorer run gem --scale tiny`` a second time in the same root: every step is a cache
  hit, and the run's own ``wall_seconds`` (goal: under 60 s).

Prints wall seconds and the load average (the 2-core machine is shared: compare runs taken
at the same load). The tests keep the behaviour (the error, the exit status, the cache hits).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

UNREACHABLE = "tcp://127.0.0.1:9"
EXPLORER = [sys.executable, "-m", "explorer.cli"]


def _timed(fn) -> tuple[float, object]:
    start = time.monotonic()
    out = fn()
    return time.monotonic() - start, out


def executor_error() -> float:
    from explorer.errors import ExplorerError
    from explorer.executor import get_executor

    def connect():
        try:
            get_executor(scheduler=UNREACHABLE)
        except ExplorerError as error:
            return str(error)
        raise SystemExit("get_executor did not refuse an unreachable scheduler")

    seconds, _ = _timed(connect)
    return seconds


def run_scheduler_error(root: Path) -> float:
    seconds, done = _timed(lambda: subprocess.run(
        [*EXPLORER, "run", "gem", "--scale", "tiny", "--root", str(root), "--scheduler",
         UNREACHABLE], capture_output=True, text=True, timeout=600, check=False))
    if done.returncode != 2:
        raise SystemExit(f"explorer run exited {done.returncode}, expected 2: {done.stderr}")
    return seconds


def rerun_seconds(root: Path) -> tuple[float, float]:
    """(wall seconds of the cached re-run, its own wall_seconds) after a first tiny run."""
    argv = [*EXPLORER, "run", "gem", "--scale", "tiny", "--root", str(root)]
    subprocess.run(argv, capture_output=True, text=True, timeout=3600, check=True)
    seconds, _ = _timed(lambda: subprocess.run(argv, capture_output=True, text=True,
                                               timeout=600, check=True))
    summary = json.loads((root / "run.json").read_text())
    if not all(step["cached"] for step in summary["steps"]):
        raise SystemExit("the re-run was not all cache hits")
    return seconds, float(summary["wall_seconds"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-rerun", action="store_true",
                        help="leave out the tiny run (it runs the whole pipeline once first)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        print(f"unreachable scheduler, get_executor: {executor_error():.2f} s (goal < 30)")
        print(f"unreachable scheduler, explorer run: {run_scheduler_error(root / 'a'):.2f} s "
              "(goal < 60)")
        if not args.skip_rerun:
            wall, own = rerun_seconds(root / "b")
            print(f"cached re-run of explorer run gem --scale tiny: {wall:.2f} s "
                  f"(run.json wall_seconds {own:.2f}, goal < 60)")
    print(f"load average: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
