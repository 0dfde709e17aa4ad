"""Tables and figures of finished ``explorer run`` folders, for ``docs/results.md``.

    .venv/bin/python benchmarks/results_summary.py runs/gem-medium runs/agbot-medium \
        --figures docs/results

For each run folder (``run.json``) it prints, as Markdown:

* the wall time of every step (cached steps show the time they took when they ran);
* one row per abstraction: cells with a certified ball, precision per test set, the share
  of cells above 90 % precision, CBMC results;
* the paper's "white band" check: the mean precision of the cells that V's zero set
  crosses (where V(m*(x)) = 0 somewhere in the cell, so no percept error is allowed that
  raises V) against all other cells;

and writes the paper-style heatmap grid of each invariant (``heatmap_SYSTEM_V1.png``, ...).
A reading of results, not a test.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def zero_set_cells(document: dict, grid: int = 41) -> np.ndarray:
    """True for the cells that V's zero set crosses: over a grid of states of the closed
    cell, the smallest V(m*(x)) is under 5 % of the largest."""
    from explorer.systems import get_system

    system = get_system(document["system"])
    out = []
    for cell in document["cells"]:
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        y, t = np.meshgrid(np.linspace(ylo, yhi, grid), np.linspace(tlo, thi, grid))
        states = np.stack([np.zeros(y.size), y.ravel(), t.ravel()], axis=1)
        v = system.tracking_error(document["invariant"], system.ground_truth(states))
        out.append(v.min() <= 0.05 * v.max())
    return np.array(out)


def _precision_of_cells(document: dict, name: str) -> np.ndarray:
    values = []
    for cell in document["cells"]:
        entry = (cell.get("precision") or {}).get(name) or {}
        value = entry.get("value")
        values.append(np.nan if value is None else float(value))
    return np.array(values)


def _pct(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f} %"


def summarise_run(folder: Path, figures: Path | None) -> str:
    from explorer.abstraction.model import Abstraction, read_abstraction
    from explorer.pipeline.report import summarise
    from explorer.report.precision_maps import precision_grid_figure

    run = json.loads((folder / "run.json").read_text())
    documents = [read_abstraction(a["abstraction"]) for a in run["abstractions"]]
    lines = [f"### {run['system']} --scale {run['scale']}", "",
             f"Settings: {json.dumps({k: run['settings'][k] for k in ('data_partition', 'train_per_cell', 'test_per_cell')})}",
             "", "| step | seconds |", "|---|---|"]
    for step in run["steps"]:
        lines.append(f"| {step['step']} | {step.get('built_seconds', step['seconds']):.1f}"
                     f"{' (cached)' if step['cached'] else ''} |")
    lines.append(f"| **total (this call)** | {run['wall_seconds']:.1f} |")
    tests = sorted({k for d in documents for k in d.get("precision", {})})
    lines += ["", "| partition | V | certified / cells | "
              + " | ".join(f"precision {t}" for t in tests)
              + " | cells > 90 % | zero-set cells: mean precision | other cells | CBMC |",
              "|---" * (7 + len(tests)) + "|"]
    for document in documents:
        s = summarise(document)
        first = tests[0] if tests else None
        cell_precision = _precision_of_cells(document, first) if first else np.array([])
        band = zero_set_cells(document)
        above = np.nanmean(cell_precision > 0.9) if cell_precision.size else np.nan
        cbmc = ", ".join(f"{k} {v}" for k, v in s["cbmc"].items()) or "not run"
        lines.append(
            f"| {document['partition']['name']} | {document['invariant']} | "
            f"{s['positive'] + s['inf']} / {s['cells']} | "
            + " | ".join(_pct(s["precision"].get(t)) for t in tests)
            + f" | {int(np.nansum(cell_precision > 0.9))} ({_pct(above)}) | "
            f"{_pct(np.nanmean(cell_precision[band]) if band.any() else None)} "
            f"({int(band.sum())} cells) | "
            f"{_pct(np.nanmean(cell_precision[~band]) if (~band).any() else None)} | {cbmc} |"
        )
    if figures is not None:
        import matplotlib.pyplot as plt

        figures.mkdir(parents=True, exist_ok=True)
        for invariant in sorted({d["invariant"] for d in documents}):
            chosen = [d for d in documents if d["invariant"] == invariant]
            fig = precision_grid_figure([Abstraction.load(d) for d in chosen], tests)
            path = figures / f"heatmap_{run['system']}_{invariant}.png"
            fig.savefig(path, dpi=90)
            plt.close(fig)
            lines.append(f"\n![{run['system']} {invariant}]({path.as_posix()})")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (holding run.json)")
    parser.add_argument("--figures", type=Path, default=None, help="write heatmap PNGs here")
    args = parser.parse_args()
    for folder in args.runs:
        print(summarise_run(folder, args.figures))
        print()


if __name__ == "__main__":
    main()
