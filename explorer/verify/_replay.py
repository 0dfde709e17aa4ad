"""Replaying a CBMC counterexample through the mathematics, to tell real failures from artefacts.

A counterexample is a state x and a percept z that CBMC found. It is replayed twice:

* exactly: the system's expressions evaluated with mpmath at 60 significant digits (the
  mathematics, up to that precision). If the failed property fails there too, the
  counterexample is **real**: the radius was wrong, whatever the C code does.
* in double: the system's numpy functions (IEEE double, numpy's libm). If the mathematics
  holds but this fails, the failure is an artefact of floating point (``cause``
  ``"floating-point"``); if both hold, it is an artefact of the encoding's
  over-approximation of sin/cos/atan2 (``cause`` ``"encoding"``; for the fixed-point program
  ``"fixed-point-or-encoding"``: its rounding or the over-approximation).

A real unsafe-set failure whose state is unsafe in one step even with the centre percept has
``cause`` ``"dynamics"``: the cell, not the radius, is at fault (the radius certificate is
about the invariant only).

A percept outside the exact ball (only possible within the ball's rounding slack) is an
artefact too (``cause`` ``"ball"``), whatever the mathematics says there.

A failed argument-range assertion of an encoding, or a failure of any property that is not
the invariant or the unsafe-set assertion, is an artefact of the encoding (``cause``
``"encoding-range"`` or ``"harness"``).
"""

from __future__ import annotations

import math
from typing import Any

import mpmath
import numpy as np

from explorer.abstraction.invariant_form import DECREASE, InvariantForm
from explorer.systems import STATE_NAMES, System, mpmath_backend

DIGITS = mpmath_backend.DIGITS


def exact_step(system: System, invariant: str, state, percept) -> dict[str, Any]:
    """Exact next state, V(now), V(next) and safety of one (state, percept) pair."""
    env = {"x": state[0], "y": state[1], "theta": state[2], "d": percept[0], "psi": percept[1]}
    exact = mpmath_backend.evaluate
    next_state = {k: exact(e, env) for k, e in system.next_state_expressions().items()}
    now_e, next_e = system.invariant_expressions(invariant)
    v_now, v_next = exact(now_e, env), exact(next_e, env)
    unsafe = any(abs(next_state[b.variable]) > b.limit for b in system.unsafe)
    return {
        "state_exact": [mpmath.mpf(v) for v in state],
        "next_state": [float(next_state[k]) for k in ("x", "y", "theta")],
        "next_state_exact": [next_state[k] for k in ("x", "y", "theta")],
        "v_now": v_now,
        "v_next": v_next,
        "margin": float(v_now - v_next),
        "unsafe": bool(unsafe),
    }


def sublevel_properties(
    system: System, invariant: str, form: InvariantForm, state, percept, exact: dict[str, Any]
) -> dict[str, dict[str, bool]]:
    """The sublevel form's properties at a pair, exactly and in double: the state in Inv_c
    (the assumption), V(next) <= c ("invariant"), the next state in D ("domain")."""
    c = form.level
    x, z = np.asarray(state, float), np.asarray(percept, float)
    nxt = system.step(x, z)
    if form.terms:  # a certificate's V of the state, exactly and in double
        exact = {**exact, "v_now": _certificate_exact(form, exact["state_exact"]),
                 "v_next": _certificate_exact(form, exact["next_state_exact"])}
        v_now = float(form.values(system, invariant, x[None, :])[0])
        v_next = float(form.values(system, invariant, nxt[None, :])[0])
    else:
        v_now = float(system.tracking_error(invariant, system.ground_truth(x)))
        v_next = float(system.tracking_error(invariant, system.ground_truth(nxt)))

    def in_domain(values) -> bool:
        return all(lo <= values[STATE_NAMES.index(a)] <= hi for a, lo, hi in form.domain)

    return {
        "in_invariant_set": {"exact": bool(exact["v_now"] <= c), "double": v_now <= c},
        "invariant": {"exact": bool(exact["v_next"] <= c), "double": v_next <= c},
        "domain": {"exact": in_domain(exact["next_state_exact"]), "double": in_domain(nxt)},
    }


def _certificate_exact(form: InvariantForm, state) -> mpmath.mpf:
    """max_k V_k(state) at 60 digits (``state``: mpmath or float values of x, y, theta)."""
    with mpmath.workdps(DIGITS):
        env = dict(zip(STATE_NAMES, state))
        return max(mpmath_backend.evaluate(t, env) for t in form.terms)


def percept_distance(norm: str, centre, percept) -> float:
    """||percept - centre|| in the abstraction's norm (exact to double rounding)."""
    e = [mpmath.mpf(percept[k]) - mpmath.mpf(centre[k]) for k in range(2)]
    with mpmath.workdps(DIGITS):
        if norm == "l2":
            return float(mpmath.sqrt(e[0] ** 2 + e[1] ** 2))
        if norm == "l1":
            return float(abs(e[0]) + abs(e[1]))
        return float(max(abs(e[0]), abs(e[1])))


def classify(
    system: System,
    *,
    invariant: str,
    norm: str,
    A,
    b,
    radius: float,
    kind: str,
    values: dict[str, float],
    arithmetic: str = "double",
    form: InvariantForm = DECREASE,
    perfect: bool = False,
) -> dict[str, Any]:
    """The counterexample record for abstraction.json (state, percept, replay, cause...).

    ``kind`` is the failed property's kind: "invariant" (V(next) <= V(now)), "unsafe" (the
    next state is not unsafe), "encoding-range" or "harness". Both system properties are
    replayed whatever failed (``properties``: does each hold exactly and in double), and the
    verdict ``replay`` is about the one that failed. ``perfect`` (the harness of perfect
    perception, ``_harness.inductive_harness``): the state is replayed with its exact percept
    m*(x), the percept of the mathematics that the program's rounded one stands for.
    """
    missing = [k for k in ("y", "theta", "d", "psi") if k not in values]
    state = [values.get("x", 0.0), values.get("y", math.nan), values.get("theta", math.nan)]
    percept = [values.get("d", math.nan), values.get("psi", math.nan)]
    record: dict[str, Any] = {"state": state, "percept": percept, "property": kind}
    if missing:
        record.update(replay="artefact", cause="no-values",
                      detail=f"the trace gave no value for {', '.join(missing)}")
        return record
    A = np.asarray(A, dtype=float).reshape(2, 2)
    b = np.asarray(b, dtype=float).reshape(2)
    if perfect:
        env = dict(zip(STATE_NAMES, state))
        percept = [float(mpmath_backend.evaluate(system.ground_truth_exprs[p], env))
                   for p in ("d", "psi")]
        record.update(percept=percept, percept_program=[values["d"], values["psi"]])
    truth = system.ground_truth(np.asarray(state))
    centre = A @ truth + b
    distance = percept_distance(norm, centre, percept)
    exact = exact_step(system, invariant, state, percept)
    x, z = np.asarray(state), np.asarray(percept)
    double_margin = float(system.invariant_margin(invariant, x, z))
    double_unsafe = bool(system.is_unsafe(system.step(np.asarray(state), np.asarray(percept))))
    record.update(
        distance=distance,
        radius=radius if math.isfinite(radius) else "inf",
        next_state=exact["next_state"],
        margin=exact["margin"],
        margin_double=double_margin,
        unsafe=exact["unsafe"],
        # each property at this state and percept (the replay verdict is the failed one's)
        properties={
            "invariant": {"exact": exact["margin"] >= 0, "double": double_margin >= 0},
            "unsafe": {"exact": not exact["unsafe"], "double": not double_unsafe},
        },
    )
    if form.sublevel:
        sub = sublevel_properties(system, invariant, form, state, percept, exact)
        record["properties"].update(sub)
        if not sub["in_invariant_set"]["exact"]:
            record.update(replay="artefact", cause="state-outside-invariant",
                          detail="the state lies outside Inv_c in exact arithmetic (the "
                                 "harness's assumption V(now) <= c was rounded to admit it)")
            return record
    if form.sublevel and kind in ("invariant", "domain"):
        math_fails = not sub[kind]["exact"]
        double_fails = not sub[kind]["double"]
    elif kind == "invariant":
        math_fails, double_fails = exact["margin"] < 0, double_margin < 0
    elif kind == "unsafe":
        math_fails, double_fails = exact["unsafe"], double_unsafe
    else:
        record.update(replay="artefact", cause=kind,
                      detail="an encoding or harness assertion failed, not the system's")
        return record
    outside = math.isfinite(radius) and distance > radius * (1 + 1e-9) + 1e-12
    if outside:
        record.update(replay="artefact", cause="ball",
                      detail=f"the percept lies outside the ball (distance {distance:.6g} > "
                             f"radius {radius:.6g}): the ball's rounding slack")
        return record
    if math_fails and kind == "unsafe":
        at_centre = exact_step(system, invariant, state, list(centre))
        record["unsafe_at_centre"] = at_centre["unsafe"]
        if at_centre["unsafe"]:
            record.update(replay="real", cause="dynamics",
                          detail="the next state is unsafe in exact arithmetic even with the "
                                 "centre percept: this state leaves the safe set in one step "
                                 "whatever the perception (the cell, not the radius, is at fault)")
            return record
    if math_fails:
        record.update(replay="real", cause="mathematics",
                      detail=f"the {kind} property fails in exact arithmetic at this state and "
                             f"percept (distance {distance:.6g} from the centre, "
                             f"radius {radius:.6g}): the radius is not safe")
        if not math.isfinite(radius):
            record["detail"] = f"the {kind} property fails in exact arithmetic at this state "\
                               "and percept of the percept domain: the radius inf is not safe"
    elif double_fails:
        record.update(replay="artefact", cause="floating-point",
                      detail=f"the {kind} property holds exactly but fails in IEEE double")
    elif arithmetic == "fixed":
        record.update(replay="artefact", cause="fixed-point-or-encoding",
                      detail=f"the {kind} property holds exactly and in double: the fixed-point "
                             "rounding or the sin/cos/atan2 over-approximation breaks it")
    else:
        record.update(replay="artefact", cause="encoding",
                      detail=f"the {kind} property holds exactly and in double: CBMC used a "
                             "value the sin/cos/atan2 over-approximation allows")
    return record
