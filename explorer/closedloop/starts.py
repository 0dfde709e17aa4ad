"""Initial states of the Monte Carlo runs: uniform in each start cell, seeded per cell.

State k of cell (i, j) comes from ``SeedSequence(seed, spawn_key=(len(index), *index, k))``,
so it does not depend on which other cells or how many states are asked for: the real loop's
first states of a cell are the abstract loops' first states of that cell.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from explorer.abstraction.model import Abstraction


def cell_starts(
    abstraction: Abstraction, position: int, count: int, *, seed: int, x: float = 0.0
) -> np.ndarray:
    """``count`` states (count, 3) of the cell at ``position``: x fixed, (y, theta) uniform."""
    cell = abstraction.cells[position]
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    out = np.empty((count, 3))
    for k in range(count):
        key = (len(cell.index), *(int(i) for i in cell.index), k)
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))
        out[k] = (x, rng.uniform(ylo, yhi), rng.uniform(tlo, thi))
    return out


def starts(
    abstraction: Abstraction, positions: Sequence[int], per_cell: int, *, seed: int,
    x: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(states (n, 3), start cell position (n,))`` for ``per_cell`` states of each cell."""
    if per_cell < 1 or not len(positions):
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    states = np.concatenate(
        [cell_starts(abstraction, p, per_cell, seed=seed, x=x) for p in positions]
    )
    cells = np.repeat(np.asarray(positions, np.int64), per_cell)
    return states, cells


def spread(count: int, total: int, *, seed: int) -> list[int]:
    """``count`` of ``range(total)`` drawn without replacement (seeded; all when count >=
    total). Drawn rather than evenly strided: a stride through the cell list follows the
    grid's diagonals, which for V1 is the band without safe balls."""
    if count >= total:
        return list(range(total))
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(13,)))
    return sorted(int(p) for p in rng.choice(total, size=count, replace=False))
