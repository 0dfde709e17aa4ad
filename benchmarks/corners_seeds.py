"""Renders to the first failure, CMA-ES against uniform sampling, over several seeds.

    .venv/bin/python benchmarks/corners_seeds.py DIR/seed-0 DIR/seed-1 ... [--rare 0.05]

Each argument is the ``--out`` folder of one ``explorer corners`` command of the same
abstraction, pairs and budget, with another ``--seed``. Per (cell, environment) pair it
pools the uniform draws of every seed into the pair's failure rate, then, over the pairs
whose rate is above 0 and at most ``--rare``, and over the commonly failing pairs, says
in how many runs each method found a failure, the median renders to it among those runs
(and their range), and the mean counting a run without one as the budget plus one; and
in how many runs CMA-ES found the larger worst objective. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

METHODS = {"search": "CMA-ES", "uniform": "uniform"}


def read_runs(folders: list[Path]) -> tuple[dict[tuple[str, str], list[dict]], int]:
    """Per pair, its record in each folder's corners.json; and the budget."""
    runs: dict[tuple[str, str], list[dict]] = defaultdict(list)
    budgets = set()
    for folder in folders:
        document = json.loads((folder / "corners.json").read_text(encoding="utf-8"))
        budgets.add(document["settings"]["budget"])
        for pair in document["pairs"]:
            runs[(pair["cell"], pair["environment"])].append(pair)
    if len(budgets) != 1:
        raise SystemExit(f"the folders were run with different budgets: {sorted(budgets)}")
    return runs, budgets.pop()


def failure_rate(records: list[dict]) -> float:
    failures = sum(r["uniform"]["failures"] for r in records)
    return failures / sum(r["uniform"]["renders"] for r in records)


def describe(group: str, records: list[dict], budget: int) -> list[str]:
    lines = [f"{group}: {len(records)} runs"]
    for method, name in METHODS.items():
        first = [r[method]["first_failure"] for r in records]
        found = sorted(v for v in first if v is not None)
        mean = statistics.mean(v if v is not None else budget + 1 for v in first)
        spread = (f"median {statistics.median(found):g} ({found[0]} to {found[-1]})"
                  if found else "none")
        lines.append(f"  {name}: a failure in {len(found)} of {len(first)} runs, renders to "
                     f"it {spread}; mean counting a miss as {budget + 1}: {mean:.1f}")
    larger = sum(1 for r in records if r["search"]["worst"] > r["uniform"]["worst"])
    lines.append(f"  CMA-ES found the larger worst objective in {larger} of {len(records)}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--rare", type=float, default=0.05,
                        help="the highest failure rate of a rare-failure pair (0.05)")
    args = parser.parse_args()
    runs, budget = read_runs(args.folders)
    groups: dict[str, list[dict]] = defaultdict(list)
    for (cell, env), records in sorted(runs.items()):
        rate = failure_rate(records)
        group = ("no failure" if rate == 0 else f"rare (at most {100 * args.rare:g} %)"
                 if rate <= args.rare else f"above {100 * args.rare:g} %")
        groups[group].extend(records)
        print(f"{cell} {env}: uniform failure rate {100 * rate:.1f} % ({group}); first "
              f"failure CMA-ES {[r['search']['first_failure'] for r in records]}, uniform "
              f"{[r['uniform']['first_failure'] for r in records]}")
    for group, records in groups.items():
        print("\n".join(describe(group, records, budget)))


if __name__ == "__main__":
    main()
