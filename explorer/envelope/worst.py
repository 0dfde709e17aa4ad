"""The worst environment of each cell: where the CNN's percept leaves the safe ball most.

From an envelope's pairs (``explorer.envelope.study``): per cell the environment whose
decision is worst, "imprecise" before "undecided" before "precise", and among equal
decisions the lowest share of images inside the ball (then the label, so ties are
deterministic). envelope.json keeps the result as its ``cells`` block, envelope.csv as
its ``worst`` column.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

DECISION_RANK = {"imprecise": 0, "undecided": 1, "precise": 2}
"""Worse first: a decision with a ball; "no ball" ranks nowhere (nothing is promised)."""


def share(row: Mapping[str, Any]) -> float | None:
    """The pair's share of images inside the ball (None without images)."""
    return row["inside"] / row["images"] if row.get("images") else None


def worst_key(row: Mapping[str, Any]) -> tuple:
    value = share(row)
    return (DECISION_RANK[row["decision"]], value is None, value or 0.0, row["environment"])


def worst_by_cell(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cell (in the rows' order): its worst environment, that pair's
    decision, share inside and interval, and the environments decided "imprecise"; a cell
    without a ball has no worst environment (``environment`` None, ``decision`` "no ball")."""
    cells: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        cells.setdefault(row["cell"], []).append(row)
    out = []
    for cell, group in cells.items():
        ranked = [r for r in group if r["decision"] in DECISION_RANK]
        if not ranked:
            out.append({"cell": cell, "environment": None, "decision": "no ball",
                        "share": None, "images": 0, "lower": None, "upper": None,
                        "imprecise": []})
            continue
        worst = min(ranked, key=worst_key)
        value = share(worst)
        out.append({"cell": cell, "environment": worst["environment"],
                    "decision": worst["decision"],
                    "share": None if value is None else round(value, 6),
                    "images": worst["images"], "lower": worst["lower"],
                    "upper": worst["upper"],
                    "imprecise": sorted(r["environment"] for r in group
                                        if r["decision"] == "imprecise")})
    return out

