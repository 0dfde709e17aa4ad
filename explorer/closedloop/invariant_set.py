"""Closed-loop rates for the sublevel invariant form: what the invariant set promises.

For an abstraction of the sublevel form, a run that starts in Inv_c and, at every step,
sees a percept inside its cell's certified ball stays in Inv_c, hence inside D and safe, for
ever (one step per cell is what the radius and CBMC prove). These rates check that promise
on the simulated runs, and say which runs the abstraction covers end to end:

* ``start_in_invariant``: runs whose first state lies in Inv_c (the others are not asked
  about);
* ``stay_safe``: of those, the share that stays in Inv_c and out of the unsafe set;
* ``in_balls``: of those, the share where every percept lay in its cell's ball;
* ``covered``: of those, the runs the abstraction speaks for end to end: every step in a cell
  with a certified radius and every percept in its ball (``rows``: their row numbers);
* ``covered_stay_safe``: of the covered runs, the share that stays in Inv_c and safe; the
  abstraction proves this is 1, so anything less is a bug or a wrong radius.

``rates_against`` judges the runs of an ``explorer loop`` folder by another abstraction
(a certificate's runs against V1's Inv_c = D, say) without running them again.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import form_from_json
from explorer.closedloop.balls import CERTIFIED, EVERYWHERE, Balls
from explorer.closedloop.stats import rate
from explorer.closedloop.trajectories import Trajectories

ROWS_SHOWN = 100


def invariant_set_rates(t: Trajectories, balls: Balls) -> dict[str, Any] | None:
    """The rates of the module docstring (None for the paper's form)."""
    from explorer.systems import get_system

    document = balls.abstraction.data
    form = form_from_json(document)
    if not form.sublevel:
        return None
    system = get_system(document["system"])
    n, steps1, _ = t.states.shape
    inside = form.contains(system, document["invariant"], t.states.reshape(-1, 3))
    inside = inside.reshape(n, steps1)
    starts = inside[:, 0]
    stay_safe = inside.all(axis=1) & ~t.unsafe
    in_balls = t.in_ball.all(axis=1)
    certified = ((t.status == CERTIFIED) | (t.status == EVERYWHERE)).all(axis=1)
    covered = starts & certified & in_balls
    rows = np.flatnonzero(covered)
    return {
        "level": form.level,
        "start_in_invariant": int(starts.sum()),
        "stay_safe": rate(int((stay_safe & starts).sum()), int(starts.sum())),
        "in_balls": rate(int((in_balls & starts).sum()), int(starts.sum())),
        "covered": rate(int(covered.sum()), int(starts.sum())),
        "covered_stay_safe": rate(int((stay_safe & covered).sum()), int(covered.sum())),
        "rows": [int(r) for r in rows[:ROWS_SHOWN]],
        "rows_left_off": max(0, int(rows.size) - ROWS_SHOWN),
    }


def rescore(t: Trajectories, balls: Balls, system) -> Trajectories:
    """The same runs judged by another abstraction: each step's cell status and whether its
    percept lay in that abstraction's ball (the states and percepts stay as they were, so a
    real loop need not be rendered again to be measured against a second form)."""
    from dataclasses import replace

    n, steps = t.percepts.shape[:2]
    states = t.states[:, :steps].reshape(-1, 3)
    percepts = t.percepts.reshape(-1, 2)
    status = balls.status(balls.locate(states)).reshape(n, steps)
    in_ball = balls.contains(system, states, percepts).reshape(n, steps)
    return replace(t, status=status, in_ball=in_ball)


def rates_against(loop: str | os.PathLike, document: Mapping[str, Any],
                  mode: str = "real") -> dict[str, Any] | None:
    """The rates of the module docstring for the runs of ``mode`` in the ``explorer loop``
    folder ``loop``, judged by the sublevel-form abstraction ``document`` (``rescore``),
    with ``runs``, their number; None where the folder has no such runs or ``document`` is
    of the paper's form."""
    from explorer.closedloop.trajectories import read_trajectories
    from explorer.systems import get_system

    runs = read_trajectories(Path(loop) / "trajectories.npz").get(mode)
    if runs is None:
        return None
    balls = Balls.from_abstraction(document)
    rates = invariant_set_rates(rescore(runs, balls, get_system(document["system"])), balls)
    return None if rates is None else {"runs": len(runs), **rates}
