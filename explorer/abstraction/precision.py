"""Precision of an abstraction (paper Section 4.4): per cell, the share of test pairs
(z*, z) whose percept z lies inside the cell's safe ball ``||z - (A z* + b)|| <= r``.

A test pair belongs to the cell holding its state (y, theta) (half-open cells, as
``explorer.partition.Partition.locate``); pairs outside the partition domain are left out.
A pair whose perception failed (``flag != 0``) counts as outside the ball: the perception
system produced no usable percept. A cell with no safe ball (radius null or 0, or no
abstraction) has precision 0 when it has test pairs; a cell without test pairs has
precision null. Radius "inf" covers the percept domain Z (``percept_domain``).

Sublevel form: the abstraction claims nothing for states outside Inv_c, so precision counts
only the test pairs whose state lies in Inv_c; the others are reported apart per cell
(``outside_invariant``: their count and share of the cell's pairs).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction
from explorer.errors import ExplorerError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
_LABELS_SHOWN = 8  # environment labels named when a filter selects no row


def check_name(name: str) -> str:
    if not _NAME.match(str(name)):
        raise ExplorerError(
            f"bad precision name {name!r}: use letters, digits, '_', '.', '-' "
            "(starting with a letter or digit)"
        )
    return str(name)


def pair_outcomes(
    document: dict[str, Any] | Abstraction,
    states: np.ndarray,
    zstar: np.ndarray,
    z: np.ndarray,
    flags: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per test pair: ``(where, inside, counted)``.

    ``where``: the position in ``cells`` of the cell holding its state (-1 outside the
    partition); ``inside``: its percept lies in that cell's safe ball (a failed perception
    counts as outside); ``counted``: it counts towards precision (sublevel form: its state
    lies in Inv_c; otherwise always).

    Args:
        states: (n, 3) [x, y, theta]; zstar, z: (n, 2); flags: (n,) perception flags.
    """
    states = np.asarray(states, float).reshape(-1, 3)
    zstar = np.asarray(zstar, float).reshape(-1, 2)
    z = np.asarray(z, float).reshape(-1, 2)
    ok = np.ones(states.shape[0], bool) if flags is None else (np.asarray(flags) == 0)
    if np.any(ok & ~np.all(np.isfinite(z), axis=1)):
        raise ExplorerError(
            "test samples without percepts (d, psi are NaN): run `explorer perceive` first"
        )
    abstraction = Abstraction.load(document)
    where = abstraction.locate(states[:, 1], states[:, 2])
    inside = abstraction.ball_contains(where, zstar, z) & ok
    in_inv = inv_membership(abstraction)  # only pairs in Inv count; the rest reported apart
    counted = np.ones(states.shape[0], bool) if in_inv is None else in_inv(states)
    return where, inside, counted


def inv_membership(abstraction: Abstraction) -> Callable[[np.ndarray], np.ndarray] | None:
    """states (n, 3) [x, y, theta] -> whether each lies in the abstraction's Inv (V1's Inv_c
    or a certificate's Inv), the states whose test pairs count towards precision; None for
    the paper's decrease form, where every state counts."""
    form = form_from_json(abstraction.data)
    if not form.sublevel:
        return None
    system, invariant = abstraction.definition(), abstraction.invariant
    return lambda states: form.contains(system, invariant, states)


def cell_precision(
    document: dict[str, Any],
    states: np.ndarray,
    zstar: np.ndarray,
    z: np.ndarray,
    flags: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    """Per cell (in the document's order): {"value", "n", "inside"} (:func:`pair_outcomes`).

    Args:
        states: (n, 3) [x, y, theta]; zstar, z: (n, 2); flags: (n,) perception flags.
    """
    abstraction = Abstraction.load(document)
    where, inside, asked = pair_outcomes(abstraction, states, zstar, z, flags)
    sublevel = form_from_json(abstraction.data).sublevel
    out = []
    for k in range(len(abstraction.cells)):
        located = where == k
        mask = located & asked
        n = int(mask.sum())
        entry: dict[str, Any] = {"value": None, "n": n, "inside": 0}
        if n:
            hits = int(inside[mask].sum())
            entry.update(value=hits / n, inside=hits)
        if sublevel:
            total = int(located.sum())
            entry["outside_invariant"] = {"n": total - n,
                                          "share": (total - n) / total if total else None}
        out.append(entry)
    return out


def add_precision(
    document: dict[str, Any],
    name: str,
    per_cell: list[dict[str, Any]],
    meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``per_cell`` into ``cells[k].precision[name]`` and a summary into
    ``precision[name]`` (overall share over all located test pairs); returns the summary."""
    check_name(name)
    if len(per_cell) != len(document["cells"]):
        raise ValueError("one precision entry per cell is needed")
    for cell, entry in zip(document["cells"], per_cell):
        cell.setdefault("precision", {})[name] = dict(entry)
    n = sum(e["n"] for e in per_cell)
    inside = sum(e["inside"] for e in per_cell)
    summary = {"value": (inside / n) if n else None, "n": int(n), **(meta or {})}
    if any("outside_invariant" in e for e in per_cell):
        summary["outside_invariant"] = int(sum(e["outside_invariant"]["n"] for e in per_cell))
    document.setdefault("precision", {})[name] = summary
    return summary


def precision_grid(document: dict[str, Any], name: str) -> list[float | None]:
    """The per-cell precision values of ``name`` (None where unknown)."""
    out = []
    for cell in document["cells"]:
        entry = cell.get("precision", {}).get(name)
        out.append(None if entry is None else entry.get("value"))
    return out

def select_rows(samples, split: str, env: str | None):
    """Rows of a split and environment: ``name=value`` filters as ``Samples.select``; any
    other text matches whole labels exactly (imported data may use free-form labels).

    Raises:
        ExplorerError: when no row is selected, naming the split's labels.
    """
    rows = samples.select(split=split)
    if env is not None:
        chosen = (rows.select(env=env) if "=" in env
                  else rows.take(np.asarray(rows.env) == env))
    else:
        chosen = rows
    if len(chosen) == 0:
        what = f"split {split}" + (f" and env {env}" if env else "")
        found = sorted(set(np.asarray(rows.env).tolist()))
        shown = ", ".join(repr(label) for label in found[:_LABELS_SHOWN])
        more = f" and {len(found) - _LABELS_SHOWN} more" if len(found) > _LABELS_SHOWN else ""
        labels = f"; its labels: {shown}{more}" if found else ""
        raise ExplorerError(f"the samples hold no rows of {what}{labels}")
    return chosen
