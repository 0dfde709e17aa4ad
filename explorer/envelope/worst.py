"""The worst environment of each cell: where the CNN's percept leaves the safe ball most.

From an envelope's pairs (``explorer.envelope.study``): per cell the environment whose
decision is worst, "imprecise" before "undecided" before "precise", and among equal
decisions the lowest share of images inside the ball (then the label, so ties are
deterministic); a pair that drew no image measured nothing and is left out. envelope.json
keeps the result as its ``cells`` block, envelope.csv as its ``worst`` column.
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
    return DECISION_RANK[row["decision"]], share(row), row["environment"]


def worst_by_cell(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cell (in the rows' order): its worst environment, that pair's
    decision, share inside and interval, and the environments decided "imprecise". Pairs
    without images measured nothing and are left out: a cell without a ball has no worst
    environment (``environment`` None, ``decision`` "no ball"), nor has a cell with a ball
    whose pairs drew no image (``decision`` "undecided")."""
    cells: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        cells.setdefault(row["cell"], []).append(row)
    out = []
    for cell, group in cells.items():
        ranked = [r for r in group if r["decision"] in DECISION_RANK and r["images"]]
        if not ranked:
            ball = any(r["decision"] in DECISION_RANK for r in group)
            out.append({"cell": cell, "environment": None,
                        "decision": "undecided" if ball else "no ball", "share": None,
                        "images": 0, "lower": None, "upper": None, "imprecise": []})
            continue
        worst = min(ranked, key=worst_key)
        out.append({"cell": cell, "environment": worst["environment"],
                    "decision": worst["decision"], "share": round(share(worst), 6),
                    "images": worst["images"], "lower": worst["lower"],
                    "upper": worst["upper"],
                    "imprecise": sorted(r["environment"] for r in group
                                        if r["decision"] == "imprecise")})
    return out


def worst_cells(document: Mapping[str, Any]) -> list[dict[str, Any]]:
    """An envelope.json document's worst environment per cell (computed from its pairs for
    a document written before it kept them)."""
    return [dict(c) for c in document.get("cells") or worst_by_cell(document["pairs"])]
