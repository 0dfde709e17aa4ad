"""Per-trajectory measures and the rates of ``summary.json``.

Per trajectory:

* ``safe``: no state in the unsafe set (``System.is_unsafe``), steps 0..T;
* ``in_partition``: every state in the partition;
* ``covered``: every step taken in a cell with a certified radius (finite or inf); only
  covered trajectories are ones the abstraction speaks for;
* ``v_kept``: V(m*(x)) did not grow at any covered step (tolerance ``TOL``); for the
  abstract loops a certified radius promises this, so a failure is a bug or a wrong radius;
* ``v_kept_all``: V did not grow at any step at all;
* real loop only: ``in_balls`` (every percept in its cell's safe ball) and ``flagged``.

Sublevel-form abstractions add ``invariant_set`` (``invariant_set.py``): for runs that start
in Inv_c, the share that stays in Inv_c and safe, and the runs covered end to end.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from explorer.closedloop.balls import CERTIFIED, EVERYWHERE, NO_RADIUS, OUTSIDE, Balls
from explorer.closedloop.invariant_set import invariant_set_rates
from explorer.closedloop.stats import rate
from explorer.closedloop.trajectories import Trajectories

if TYPE_CHECKING:
    from explorer.systems import System

TOL = 1e-9  # V's rounding error over one step is far below this


def measures(t: Trajectories) -> dict[str, np.ndarray]:
    """Boolean (N,) arrays per measure of the module's docstring."""
    certified = (t.status == CERTIFIED) | (t.status == EVERYWHERE)
    return {
        "safe": ~t.unsafe,
        "in_partition": t.in_partition,
        "covered": certified.all(axis=1),
        "v_kept": ((t.margin >= -TOL) | ~certified).all(axis=1),
        "v_kept_all": (t.margin >= -TOL).all(axis=1),
        "in_balls": t.in_ball.all(axis=1),
        "flagged": t.flagged.any(axis=1),
    }


def _rates(m: dict[str, np.ndarray], rows: np.ndarray, real: bool) -> dict[str, Any]:
    n = int(rows.sum())
    covered = m["covered"] & rows
    out = {
        "n": n,
        "safe": rate(int((m["safe"] & rows).sum()), n),
        "in_partition": rate(int((m["in_partition"] & rows).sum()), n),
        "covered": int(covered.sum()),
        "safe_covered": rate(int((m["safe"] & covered).sum()), int(covered.sum())),
        "v_kept": rate(int((m["v_kept"] & rows).sum()), n),
        "v_kept_all": rate(int((m["v_kept_all"] & rows).sum()), n),
    }
    if real:
        out["in_balls"] = rate(int((m["in_balls"] & rows).sum()), n)
        out["flagged"] = int((m["flagged"] & rows).sum())
    return out


def step_counts(t: Trajectories) -> dict[str, int]:
    """Steps per status, and flagged steps."""
    return {
        "steps": int(t.status.size),
        "certified": int((t.status == CERTIFIED).sum()),
        "everywhere": int((t.status == EVERYWHERE).sum()),
        "no_radius": int((t.status == NO_RADIUS).sum()),
        "outside": int((t.status == OUTSIDE).sum()),
        "percept_in_ball": int(t.in_ball.sum()),
        "flagged": int(t.flagged.sum()),
    }


def mode_summary(
    t: Trajectories, balls: Balls, positions: list[int], envs: list[str]
) -> dict[str, Any]:
    """Overall, per start cell (in ``positions``) and, for the real loop, per environment."""
    m = measures(t)
    real = t.mode == "real"
    everything = np.ones(len(t), bool)
    out: dict[str, Any] = {
        "note": t.note,
        "overall": _rates(m, everything, real),
        "steps": step_counts(t),
        "cells": [],
    }
    for p in positions:
        cell = balls.abstraction.cells[p]
        entry = {"index": list(cell.index), "key": cell.key,
                 "certified": not bool(np.isnan(balls.radius[p]))}
        entry.update(_rates(m, t.cell == p, real))
        out["cells"].append(entry)
    if real:
        out["environments"] = {env: _rates(m, t.env == k, real) for k, env in enumerate(envs)}
    sublevel = invariant_set_rates(t, balls)
    if sublevel is not None:
        out["invariant_set"] = sublevel
    return out


def real_failures(
    real: Trajectories, balls: Balls, envs: list[str], abstract: dict[str, Trajectories],
    system: System,
) -> list[dict[str, Any]]:
    """Each real trajectory that reached the unsafe set, with what the abstraction said.

    ``reason``: the first of these that happened before the first unsafe state:
    ``percept_outside_ball`` (the CNN broke the abstraction's premise), ``flagged`` (no
    percept: held), ``uncertified_cell`` (the state was in a cell without a certified radius
    or outside the partition); else ``within_abstraction`` (every percept in its ball: V
    did not grow, but V not growing does not keep this state out of the unsafe set).
    ``abstract_unsafe`` is the unsafe rate of the abstract loops from the same start cell.
    ``system``: the abstraction's system (``system_for_document``).
    """
    out = []
    for row in np.flatnonzero(real.unsafe):
        unsafe_steps = np.flatnonzero(system.is_unsafe(real.states[row]))
        first = int(unsafe_steps[0])
        before = slice(0, first)
        events = {
            "percept_outside_ball": np.flatnonzero(
                ~real.in_ball[row, before]
                & ((real.status[row, before] == CERTIFIED)
                   | (real.status[row, before] == EVERYWHERE))
                & ~real.flagged[row, before]
            ),
            "flagged": np.flatnonzero(real.flagged[row, before]),
            "uncertified_cell": np.flatnonzero(
                (real.status[row, before] == NO_RADIUS) | (real.status[row, before] == OUTSIDE)
            ),
        }
        happened = {k: int(v[0]) for k, v in events.items() if v.size}
        reason = min(happened, key=happened.get) if happened else "within_abstraction"
        p = int(real.cell[row])
        key = balls.abstraction.cells[p].key if p >= 0 else None
        out.append({
            "row": int(row),
            "env": envs[int(real.env[row])],
            "cell": key,
            "x0": [round(float(v), 6) for v in real.states[row, 0]],
            "first_unsafe_step": first,
            "first_unsafe_state": [round(float(v), 6) for v in real.states[row, first]],
            "reason": reason,
            "first_step_of": happened,
            "abstract_unsafe": {
                mode: rate(int(t.unsafe[t.cell == p].sum()), int((t.cell == p).sum()))
                for mode, t in abstract.items()
            },
        })
    return out
