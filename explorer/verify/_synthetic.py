"""Small abstraction documents for tests and benchmarks: the identity centre map (A = I, b = 0)
over a uniform grid, with radii from the abstraction engine's certificate (scaled).

These are what ``explorer abstract`` would write for a perception that is exact on average
(schema-valid, with no samples behind them: ``n_train`` 0, no fit statistics).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from explorer.abstraction.invariant_form import DECREASE, InvariantForm
from explorer.abstraction.model import SCHEMA
from explorer.abstraction.problem import PERCEPT_DOMAIN
from explorer.partition import uniform_grid
from explorer.systems import get_system


def certified_radius(system_name: str, invariant: str, norm: str, bounds: dict,
                     A=((1.0, 0.0), (0.0, 1.0)), b=(0.0, 0.0),
                     form: InvariantForm = DECREASE) -> float | str | None:
    """The abstraction engine's certified radius of one cell (a float, "inf" or None)."""
    from explorer.abstraction.certify import certify_cell
    from explorer.abstraction.problem import CellProblem

    problem = CellProblem(get_system(system_name), invariant, norm, bounds, A, b, form=form)
    return certify_cell(problem).radius


def synthetic_abstraction(
    system_name: str,
    partition: str,
    *,
    invariant: str = "V1",
    norm: str = "l2",
    cells: Sequence[tuple[int, int]] | None = None,
    radii: dict[tuple[int, int], float | str | None] | None = None,
    scale: float = 1.0,
    form: InvariantForm = DECREASE,
) -> dict[str, Any]:
    """An abstraction document; radii certified (times ``scale``) unless given per cell;
    ``form``: the invariant form the radii are certified for (and the document records)."""
    system = get_system(system_name)
    grid = uniform_grid(system.domain, partition)
    wanted = None if cells is None else {tuple(c) for c in cells}
    out_cells = []
    for cell in grid.cells:
        if wanted is not None and cell.index not in wanted:
            continue
        bounds = {a: [float(v) for v in cell.bounds[a]] for a in ("y", "theta")}
        if radii is not None and cell.index in radii:
            radius = radii[cell.index]
        else:
            radius = certified_radius(system_name, invariant, norm, bounds, form=form)
            if isinstance(radius, float):
                radius *= scale
        entry = {
            "index": list(cell.index), "key": cell.key, "bounds": bounds,
            "A": [[1.0, 0.0], [0.0, 1.0]], "b": [0.0, 0.0],
            "radius": radius, "radius_estimate": None,
            # no samples behind this centre map (the schema's required keys, empty)
            "n_train": 0, "r2": None, "branches": {}, "certificate": None,
        }
        if radius is None:
            entry["reason"] = "the certificate found no safe ball around the centre"
        out_cells.append(entry)
    return {
        "schema": SCHEMA,
        "system": system_name,
        "constants": dict(system.constants),
        "invariant": invariant,
        "invariant_form": form.to_json(),
        "norm": norm,
        "partition": {**grid.to_json(), "cells": len(grid.cells)},
        "percept_domain": {k: list(v) for k, v in PERCEPT_DOMAIN.items()},
        "cells": out_cells,
    }
