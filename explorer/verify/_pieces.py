"""A cell's check in pieces: the same claim proved as a conjunction of smaller CBMC runs.

A piece restricts one quantity of the current state, a state coordinate (``y``, ``theta``)
or the invariant's value V(m*(now)) (its name, e.g. ``V1``), to an interval by an
``__CPROVER_assume`` placed right after the state is chosen; everything else in the harness
is unchanged. The pieces of a cell are consecutive intervals whose first is open below and
whose last is open above, so their union is the whole real line and every state of the cell
lies in one of them: the cell is VERIFIED exactly when every piece is (``check_cover``
checks that before a piece is run), and a counterexample of a piece is one of the cell.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from explorer.errors import ExplorerError
from explorer.partition import AXES as STATE_QUANTITIES  # the state axes a cell bounds
from explorer.systems import System, interval


@dataclass(frozen=True)
class Piece:
    """``lo <= quantity <= hi`` (None: no bound on that side)."""

    quantity: str
    lo: float | None
    hi: float | None
    index: int
    count: int

    @property
    def label(self) -> str:
        return f"{self.quantity}{self.index}of{self.count}"


def quantity_range(system: System, quantity: str, invariant: str,
                   bounds: dict) -> tuple[float, float]:
    """The range of ``quantity`` over the cell: its bounds, or an enclosure of V(m*(now))."""
    (y0, y1), (t0, t1) = (tuple(float(v) for v in bounds[a]) for a in STATE_QUANTITIES)
    if quantity == "y":
        return y0, y1
    if quantity == "theta":
        return t0, t1
    if quantity != invariant:
        raise ExplorerError(
            f"pieces by {quantity!r}: choose y, theta or the invariant {invariant!r}")
    truth = system.ground_truth_exprs
    state = {"x": (np.array(float(system.x_range[0])), np.array(float(system.x_range[1]))),
             "y": (np.array(y0), np.array(y1)), "theta": (np.array(t0), np.array(t1))}
    percept = {name: interval.enclose(truth[name], state) for name in ("d", "psi")}
    lo, hi = interval.enclose(system.tracking_errors[invariant].expression, percept)
    return float(np.min(lo)), float(np.max(hi))


def split_pieces(system: System, quantity: str, invariant: str, bounds: dict,
                 count: int) -> list[Piece]:
    """``count`` pieces with equally spaced cuts over the quantity's range in the cell."""
    if count < 1:
        raise ExplorerError(f"pieces: need a count >= 1, got {count}")
    lo, hi = quantity_range(system, quantity, invariant, bounds)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ExplorerError(f"pieces by {quantity}: unbounded range over the cell")
    cuts = [lo + (hi - lo) * k / count for k in range(1, count)]
    ends = [None, *cuts, None]
    pieces = [Piece(quantity, ends[k], ends[k + 1], k, count) for k in range(count)]
    check_cover(pieces)
    return pieces


def check_cover(pieces: list[Piece]) -> None:
    """Raise unless the pieces' intervals cover the real line (so every state of the cell)."""
    if not pieces:
        raise ExplorerError("pieces: none given")
    if pieces[0].lo is not None or pieces[-1].hi is not None:
        raise ExplorerError("pieces: the first must be open below and the last open above")
    if len({p.quantity for p in pieces}) != 1:
        raise ExplorerError("pieces: all must restrict the same quantity")
    for before, after in itertools.pairwise(pieces):
        if before.hi is None or after.lo is None or not after.lo <= before.hi:
            raise ExplorerError(f"pieces: a gap between {before.label} and {after.label}")


def assumption_c(piece: Piece, value_c: str, literal) -> str:
    """The C line that restricts the harness to the piece; ``value_c`` is the quantity in
    C, ``literal`` writes a bound (rounded outward: the piece keeps every state it names)."""
    terms = []
    if piece.lo is not None:
        terms.append(f"{value_c} >= {literal(piece.lo, 'down')}")
    if piece.hi is not None:
        terms.append(f"{value_c} <= {literal(piece.hi, 'up')}")
    condition = " && ".join(terms) or "1"
    return (f"    /* piece {piece.index + 1} of {piece.count} by {piece.quantity} "
            f"(the pieces cover the cell) */\n    __CPROVER_assume({condition});\n")
