"""Adaptive refinement (the paper's future work): split the worst cells, re-solve, repeat.

Each round scores every cell by its *training coverage*, the share of its training pairs
whose percept lies inside the certified ball (0 for a cell without a ball), the only
precision known while abstracting. The worst ``fraction`` of the cells (at least one) whose
four children would each still hold ``min_samples`` training pairs are split in four
(``Cell.split``: halves along y and theta, so boundaries stay shared and the result is a
partition); only the new cells are solved again. Ties go to the smaller radius, then to the
larger cell. Stops after ``rounds`` rounds or when no cell can be split.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.model import parse_radius
from explorer.errors import ExplorerError
from explorer.partition import Partition
from explorer.systems import system_for_document

DEFAULT_FRACTION = 0.1


def choose_cells(
    document: dict[str, Any],
    partition: Partition,
    states: np.ndarray,
    *,
    fraction: float,
    min_samples: int,
) -> list[tuple[int, ...]]:
    """Indices of the cells to split in this round (see the module docstring)."""
    candidates = []
    for cell, entry in zip(partition.cells, document["cells"]):
        children = cell.split()
        counts = []
        for child in children:
            (ylo, yhi), (tlo, thi) = child.bounds["y"], child.bounds["theta"]
            inside = ((states[:, 1] >= ylo) & (states[:, 1] <= yhi)
                      & (states[:, 2] >= tlo) & (states[:, 2] <= thi))
            counts.append(int(inside.sum()))
        if min(counts) < min_samples:
            continue
        coverage = entry.get("train_coverage")
        coverage = 0.0 if coverage is None else float(coverage)
        radius = parse_radius(entry.get("radius"))
        radius = -1.0 if radius is None else (1e300 if math.isinf(radius) else radius)
        area = (cell.bounds["y"][1] - cell.bounds["y"][0]) * \
            (cell.bounds["theta"][1] - cell.bounds["theta"][0])
        if coverage >= 1.0:
            continue
        candidates.append((coverage, radius, -area, cell.index))
    candidates.sort()
    count = max(1, math.ceil(fraction * len(partition.cells)))
    return [c[3] for c in candidates[:count]]


def refine(
    document: dict[str, Any],
    partition: Partition,
    zstar: np.ndarray,
    z: np.ndarray,
    states: np.ndarray,
    *,
    rounds: int,
    fraction: float = DEFAULT_FRACTION,
    progress: Callable[[str], None] | None = None,
    **settings: Any,
) -> tuple[dict[str, Any], Partition]:
    """Up to ``rounds`` refinement rounds; ``settings`` go to ``compute_abstraction``.

    Returns the final document (with ``partition.refinements`` listing the split cells per
    round) and partition.
    """
    if rounds < 0:
        raise ExplorerError(f"--refine must be >= 0, got {rounds}")
    if not 0 < fraction <= 1:
        raise ExplorerError(f"--refine-fraction must be in (0, 1], got {fraction}")
    min_samples = int(settings.get("min_samples", 10))
    history: list[list[list[int]]] = list(document["partition"].get("refinements", []))
    for round_number in range(rounds):
        chosen = choose_cells(document, partition, states, fraction=fraction,
                              min_samples=min_samples)
        if not chosen:
            break
        if progress:
            progress(f"refinement round {round_number + 1}: splitting {len(chosen)} cells")
        previous = {c["key"]: c for c in document["cells"]}
        partition = partition.refine(chosen)
        document = compute_abstraction(
            system_for_document(document), partition, zstar, z, states, previous=previous, **settings
        )
        history.append([list(i) for i in chosen])
        document["partition"]["refinements"] = history
    return document, partition
