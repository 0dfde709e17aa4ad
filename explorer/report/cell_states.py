"""What a cell means, in one vocabulary for the heatmaps, the panel, the captions, the viewer
and the reports.

Every cell of an abstraction is in one of four states:

* ``"precise"``: a certified ball; its number is the share of test percepts inside it
  (coloured on the maps);
* ``"no_ball"``: no certified ball. Nothing is promised there, so there is no precision to
  show (grey, never "0 %"): it says nothing about the perception. The reason, in plain
  words, comes from the cell's record (:func:`no_ball_reason`), with what would fix it;
* ``"outside_invariant"``: (sublevel form, certificate) no state of the cell lies in the
  invariant set Inv_c, so the abstraction is not asked about it;
* ``"no_data"``: a certified ball but no test percepts of the test set in the cell.

The white band of the paper's decrease form: where V(m*(x)) = 0 inside a cell, V cannot
decrease there, so every percept off the ideal one breaks the one-step condition and no ball
is certified, however good the perception (:func:`zero_band` finds these cells).

    >>> meanings = cell_meanings(abstraction, values)   # one per cell, in cell order
    >>> meanings[k].label, meanings[k].reason, meanings[k].fix
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from explorer.abstraction.model import Abstraction, CellRecord

CellKind = Literal["precise", "no_ball", "outside_invariant", "no_data"]

LABELS: dict[CellKind, str] = {
    "precise": "precise",
    "no_ball": "no certified ball",
    "outside_invariant": "outside the invariant",
    "no_data": "no data",
}
"""The words every view uses for a state."""

PAINT_STATE = {"precise": "value", "no_ball": "no_ball",
               "outside_invariant": "outside_invariant", "no_data": "no_data"}
"""The heatmap painter's state (``explorer.report.heatmap.CellState``) of each kind."""

ZERO_BAND = ("V = 0 inside this cell: the decrease form cannot certify it; the sublevel "
             "form or a certificate can")
ZERO_BAND_FIX = ("the sublevel form (explorer abstract --form sublevel) or a certificate "
                 "(explorer certificate, then explorer abstract --certificate CERT.json)")
NOT_PERCEPTION = "not a perception score: the abstraction promises nothing in this cell"


@dataclass(frozen=True)
class CellMeaning:
    """One cell's state, why it is in it and what would change it (plain words)."""

    kind: CellKind
    reason: str = ""
    fix: str = ""
    cause: str = ""  # no ball: a key of CAUSES

    @property
    def label(self) -> str:
        return LABELS[self.kind]

    def sentence(self) -> str:
        """"no certified ball: REASON. Fix: FIX." (just the label for a precise cell)."""
        text = self.label + (f": {self.reason}" if self.reason else "")
        return text + (f". Fix: {self.fix}." if self.fix else "")


def cell_kind(cell: CellRecord, value: float | None) -> CellKind:
    """The state of a cell whose number (its precision on a test set) is ``value``."""
    if (cell.raw.get("invariant_set") or {}).get("status") == "outside":
        return "outside_invariant"
    if not cell.has_ball:
        return "no_ball"
    return "no_data" if value is None or not math.isfinite(value) else "precise"


def _at_state(state: Any) -> str:
    """" (at y +0.300 m, theta -3.00 deg)" of a counterexample record, "" without one."""
    from explorer.report.units import degrees, metres

    if not isinstance(state, Mapping):
        return ""
    parts = []
    if isinstance(state.get("y"), (int, float)):
        parts.append(f"y {metres(float(state['y']))}")
    if isinstance(state.get("theta"), (int, float)):
        parts.append(f"theta {degrees(float(state['theta']))}")
    return f" (at {', '.join(parts)})" if parts else ""


CAUSES = {
    "no_fit": "too few training samples to fit the centre map",
    "zero_band": "V = 0 inside the cell (the decrease form cannot certify it)",
    "centre_unsafe": "the fitted centre percept already breaks the invariant",
    "outside_domain": "the centre leaves the percept domain",
    "radius_zero": "certified radius 0",
    "other": "no radius for another reason (see the cell)",
}
"""Why a cell has no ball, in a few words each (the reports count cells by these)."""


def no_ball_reason(cell: CellRecord, in_zero_band: bool = False) -> tuple[str, str, str]:
    """(cause, reason, fix) of a cell without a certified ball, from its record; ``cause``
    is a key of :data:`CAUSES`."""
    if not cell.fitted:
        reason = cell.reason or "too few training samples in the cell to fit its centre map"
        return ("no_fit", f"no fit: {reason}",
                "more training samples in the cell (a larger dataset or a coarser partition)")
    if in_zero_band:
        return "zero_band", ZERO_BAND, ZERO_BAND_FIX
    cert = cell.certificate if isinstance(cell.certificate, Mapping) else {}
    status = cert.get("status")
    finer = "a finer partition, so each cell's centre map follows the percepts more closely"
    if status == "centre_unsafe":
        reason = ("the ball's centre, the fitted percept A z* + b, already breaks the "
                  f"invariant at a state of the cell{_at_state(cert.get('counterexample'))}")
        return "centre_unsafe", reason, finer
    if status == "outside_domain":
        return ("outside_domain",
                "the ball's centre leaves the percept domain at a state of the cell",
                finer + ", or a wider percept domain")
    if cell.radius == 0:
        return ("radius_zero",
                "the nearest unsafe percept is at the ball's centre: the certified radius is 0",
                finer + ", or the sublevel form")
    if status:
        return "other", f"the certificate gave no radius (status {status})", finer
    return "other", cell.reason or "the abstraction gives this cell no radius", finer


def zero_band(abstraction: Abstraction) -> np.ndarray:
    """(cells,) bool: decrease-form cells whose box holds a state with V(m*(x)) = 0, by a
    rigorous interval enclosure of V over the cell (all False for other forms, or when the
    system cannot be loaded)."""
    from explorer.abstraction.invariant_form import form_from_json
    from explorer.systems import interval

    cells = abstraction.cells
    out = np.zeros(len(cells), bool)
    if form_from_json(abstraction.data).sublevel:
        return out
    try:
        system = abstraction.definition()
        now, _ = system.invariant_expressions(abstraction.invariant)
    except Exception:  # noqa: BLE001 - an unknown system only loses the finer reason
        return out
    y = np.array([c.bounds["y"] for c in cells], float)
    theta = np.array([c.bounds["theta"] for c in cells], float)
    x = float(system.initial_set.get("x", (0.0, 0.0))[0])
    lo, _hi = interval.enclose(now, {"x": x, "y": (y[:, 0], y[:, 1]),
                                     "theta": (theta[:, 0], theta[:, 1]), "d": 0.0, "psi": 0.0})
    return np.broadcast_to(np.asarray(lo, float) <= 0.0, out.shape).copy()


def cell_meaning(cell: CellRecord, value: float | None, *, in_zero_band: bool = False,
                 test_set: str | None = None) -> CellMeaning:
    """The meaning of one cell whose number on ``test_set`` is ``value``."""
    kind = cell_kind(cell, value)
    if kind == "no_ball":
        cause, reason, fix = no_ball_reason(cell, in_zero_band)
        return CellMeaning(kind, reason, fix, cause)
    if kind == "outside_invariant":
        return CellMeaning(kind, "no state of the cell lies in the invariant set Inv_c, so "
                                 "nothing is claimed here (not a failure)")
    if kind == "no_data":
        where = f" of {test_set}" if test_set else ""
        return CellMeaning(kind, f"no test percepts{where} in the cell",
                           "more test samples in the cell")
    return CellMeaning(kind)


def cell_meanings(abstraction: Abstraction, values: Sequence[float | None] | None = None,
                  test_set: str | None = None,
                  band: np.ndarray | None = None) -> list[CellMeaning]:
    """One meaning per cell (cell order); ``values``: each cell's number (default none, so
    a ball reads "no data"); ``band``: :func:`zero_band` if already known."""
    band = zero_band(abstraction) if band is None else band
    values = values if values is not None else [None] * len(abstraction.cells)
    return [cell_meaning(cell, value, in_zero_band=bool(inside), test_set=test_set)
            for cell, value, inside in zip(abstraction.cells, values, band)]


def legend_lines(kinds: Sequence[CellKind]) -> list[str]:
    """What each state of ``kinds`` means, a line each, for a report's legend."""
    words = {
        "precise": "coloured: the share of test percepts inside the cell's certified ball",
        "no_ball": f"grey, hatched: no certified ball ({NOT_PERCEPTION}); with the decrease "
                   "form the band where V = 0 is always here",
        "outside_invariant": "pale blue: outside the invariant set Inv_c (sublevel form or "
                             "certificate): nothing is claimed there",
        "no_data": "light grey dots: no test percepts in the cell",
    }
    return [f"{LABELS[k]}: {words[k]}" for k in kinds if k in words]


def cbmc_verdict(record: Mapping[str, Any] | None) -> str:
    """A cell's CBMC record in words: "CBMC VERIFIED", "CBMC not run", or "CBMC FAILED:
    property decrease; the counterexample replays real (dynamics): ..."."""
    if not record:
        return "CBMC not run"
    result = str(record.get("result") or "not run")
    if result != "FAILED":
        reason = record.get("reason")
        return f"CBMC {result}" + (f" ({reason})" if result == "SKIPPED" and reason else "")
    text = "CBMC FAILED: property " + str(record.get("property") or "unknown")
    cex = record.get("counterexample")
    if isinstance(cex, Mapping) and cex.get("replay"):
        how = ("real: the system itself fails there" if cex["replay"] == "real"
               else "an artefact of the encoding, not of the system")
        text += f"; the counterexample replays {how} ({cex.get('cause', '')})"
        if cex.get("detail"):
            text += f": {cex['detail']}"
    elif cex:
        text += "; counterexample not replayed"
    return text
