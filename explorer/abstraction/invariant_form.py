"""Invariant forms: what "a percept keeps the cell safe" means.

Two forms, both answered by the same radius, certificate, CBMC, precision and closed-loop
code (they differ only in the terms below):

* ``decrease`` (the paper's, the default): one-step non-increase of the tracking error,
  unsafe iff ``V(m*(x'))**2 - V(m*(x))**2 > 0``, for every state of the cell.
* ``sublevel``: the invariant *set* ``Inv_c = {x in D : V(m*(x)) <= c}``, D the partition
  domain. Only states of the cell inside Inv_c are asked about (the state term
  ``V(m*(x))**2 - c**2 <= 0``); a percept is unsafe there iff the next state leaves Inv_c:
  it leaves D (one term per face of D: ``y' - y_hi > 0``, ``y_lo - y' > 0``, ...) or
  ``V(m*(x'))**2 - c**2 > 0``. D must lie inside the safe set (checked from the system's
  unsafe set, :func:`check_domain_safe`), so "x' stays in D" implies "x' is not unsafe";
  a cell whose every percept keeps Inv_c invariant therefore proves safety for every run
  that starts in Inv_c, for as long as each percept stays in its cell's ball.

A sublevel form may take its V from a synthesized certificate (``explorer certificate``,
cert.json) instead of a tracking error: V = max_k V_k(x), expressions in the state
(:func:`certificate_form`). Its terms are then ``V_k(x) - c <= 0`` (state) and
``V_k(x') - c > 0`` (unsafe, one per k), beside the faces of D.

Every term is an expression in x, y, theta, d, psi; a percept is unsafe iff *some* unsafe
term is > 0 at a state where *every* state term is <= 0. Squares keep the terms smooth
(V >= 0 and c > 0, so ``V > c`` iff ``V**2 > c**2``).

``--level auto`` (:func:`auto_level`): among 64 levels c_j = j/64 max_D V, the one with the
largest share of D (a 161 x 161 grid, the training distribution is uniform over D for both
case studies) of states that lie in Inv_c and whose next state under *perfect* perception
stays in Inv_c with a margin (1 % of D's width on each face, 1 % of max_D V below c). Only
there can a cell have a ball at all (a state whose centre percept already leaves Inv_c gets
none), so this is the level that leaves the most of D coverable; ties go to the larger c.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import STATE_NAMES, System, interval, numpy_backend
from explorer.systems import expr as E
from explorer.systems.python_backend import from_python

FormName = Literal["decrease", "sublevel"]
FORMS: tuple[FormName, ...] = ("decrease", "sublevel")
DEFAULT_FORM: FormName = "decrease"

AUTO_CANDIDATES = 64
AUTO_GRID = 161
AUTO_MARGIN = 0.01
"""Margin of the auto rule, as a share of D's width per face and of max_D V for the level."""


def check_form(form: str) -> FormName:
    if form not in FORMS:
        raise ExplorerError(f"unknown invariant form {form!r}; choose one of {', '.join(FORMS)}")
    return form  # type: ignore[return-value]


def check_domain_safe(system: System, domain: dict[str, tuple[float, float]]) -> None:
    """Raise unless every state of the domain D is safe (D inside the safe set)."""
    for bound in system.unsafe:
        if bound.variable not in domain:
            raise ExplorerError(
                f"{system.name}: the domain does not bound {bound.variable}, so it is not "
                f"inside the safe set |{bound.variable}| <= {bound.limit!r}; the sublevel form "
                "needs a domain inside the safe set"
            )
        lo, hi = domain[bound.variable]
        if lo < -bound.limit or hi > bound.limit:
            raise ExplorerError(
                f"{system.name}: the domain {bound.variable} in [{lo!r}, {hi!r}] is not inside "
                f"the safe set |{bound.variable}| <= {bound.limit!r}; the sublevel form needs a "
                "domain inside the safe set"
            )


def max_level(system: System, invariant: str, domain: dict[str, tuple[float, float]]) -> float:
    """An upper bound of V(m*(x)) over D (interval enclosure; exact up to rounding for V1-V3,
    where y and theta occur once each)."""
    now, _ = system.invariant_expressions(invariant)
    boxes = {k: (np.array(float(lo)), np.array(float(hi))) for k, (lo, hi) in domain.items()}
    boxes.setdefault("x", (np.array(0.0), np.array(0.0)))
    _, hi = interval.enclose(now, boxes)
    return float(np.max(hi))


@dataclass(frozen=True)
class InvariantForm:
    """One invariant form (see the module docstring).

    Attributes:
        name: "decrease" or "sublevel".
        level: c (sublevel only).
        domain: D over y, theta (sublevel only).
        rule: how the level was chosen ("given" or the auto rule), for the record.
        terms: a synthesized V = max of these expressions in the state (sublevel only;
            empty: V(m*(x)) of the tracking error).
        certificate: the cert.json ``certificate`` entry behind ``terms``, as JSON text.
    """

    name: FormName = DEFAULT_FORM
    level: float | None = None
    domain: tuple[tuple[str, float, float], ...] = ()
    rule: str | None = None
    terms: tuple[E.Expr, ...] = field(default=(), compare=False)  # ``certificate`` decides them
    certificate: str | None = None

    @property
    def sublevel(self) -> bool:
        return self.name == "sublevel"

    def domain_dict(self) -> dict[str, tuple[float, float]]:
        return {k: (lo, hi) for k, lo, hi in self.domain}

    # ------------------------------------------------------------ terms
    def unsafe_terms(self, system: System, invariant: str) -> list[tuple[str, E.Expr]]:
        """(kind, expression): a percept is unsafe iff some expression is > 0.

        Kinds: "invariant" (the tracking-error term) and "domain" (a face of D).
        """
        now, nxt = system.invariant_expressions(invariant)
        if not self.sublevel:
            return [("invariant", E.squared(nxt) - E.squared(now))]
        nxt_state = system.next_state_expressions()
        if self.terms:
            terms = [("invariant", E.substitute(t, nxt_state) - self.level) for t in self.terms]
        else:
            terms = [("invariant", E.squared(nxt) - self.level**2)]
        for axis, lo, hi in self.domain:
            terms.append(("domain", nxt_state[axis] - hi))
            terms.append(("domain", lo - nxt_state[axis]))
        return terms

    def state_terms(self, system: System, invariant: str) -> list[E.Expr]:
        """Expressions in the state: a state is asked about iff every one is <= 0."""
        if not self.sublevel:
            return []
        if self.terms:
            return [t - self.level for t in self.terms]
        now, _ = system.invariant_expressions(invariant)
        return [E.squared(now) - self.level**2]

    def values(self, system: System, invariant: str, states: np.ndarray) -> np.ndarray:
        """V at states (N, 3): the certificate's V, or the tracking error's V(m*(x))."""
        states = np.asarray(states, float).reshape(-1, 3)
        if not self.terms:
            return np.asarray(system.tracking_error(invariant, system.ground_truth(states)))
        env = {k: states[:, i] for i, k in enumerate(STATE_NAMES)}
        n = states.shape[0]
        return np.max([np.broadcast_to(numpy_backend.evaluate(t, env), (n,))
                       for t in self.terms], axis=0)

    # ------------------------------------------------------------ numpy
    def contains(self, system: System, invariant: str, states: np.ndarray) -> np.ndarray:
        """Whether each state (N, 3) lies in the form's state set (Inv_c; everything for
        the paper's form)."""
        states = np.asarray(states, float).reshape(-1, 3)
        if not self.sublevel:
            return np.ones(states.shape[0], bool)
        inside = self.values(system, invariant, states) <= self.level
        for axis, lo, hi in self.domain:
            column = states[:, STATE_NAMES.index(axis)]
            inside &= (column >= lo) & (column <= hi)
        return inside

    def margin(
        self, system: System, invariant: str, states: np.ndarray, percepts: np.ndarray
    ) -> np.ndarray:
        """>= 0 where the pair is safe; +inf at states the form does not ask about.

        Sublevel: minus the largest unsafe term (V terms in V**2 units, faces in state
        units); only its sign is meant to be compared.
        """
        states = np.asarray(states, float).reshape(-1, 3)
        percepts = np.asarray(percepts, float).reshape(-1, 2)
        if not self.sublevel:
            return system.invariant_margin(invariant, states, percepts)
        n = max(states.shape[0], percepts.shape[0])
        env = {k: np.broadcast_to(states[:, i], (n,)) for i, k in enumerate(STATE_NAMES)}
        env.update(d=np.broadcast_to(percepts[:, 0], (n,)),
                   psi=np.broadcast_to(percepts[:, 1], (n,)))
        with np.errstate(all="ignore"):
            worst = np.full(n, -np.inf)
            for _, term in self.unsafe_terms(system, invariant):
                worst = np.maximum(worst, np.broadcast_to(numpy_backend.evaluate(term, env), (n,)))
            out = -worst
            for term in self.state_terms(system, invariant):
                out = np.where(np.broadcast_to(numpy_backend.evaluate(term, env), (n,)) > 0,
                               np.inf, out)
        return out

    def label(self) -> str:
        """How reports name the form: "sublevel, c = 0.4523" or "decrease"."""
        if self.terms:
            return f"certificate {json.loads(self.certificate)['template']}, c = {self.level:.4g}"
        return f"sublevel, c = {self.level:.4g}" if self.sublevel else "decrease"

    def to_json(self) -> dict[str, Any]:
        """The ``invariant_form`` entry of abstraction.json."""
        out: dict[str, Any] = {"form": self.name}
        if self.sublevel:
            out.update(level=float(self.level), level_rule=self.rule,
                       domain={k: [lo, hi] for k, lo, hi in self.domain})
        if self.certificate is not None:
            out["certificate"] = json.loads(self.certificate)
        return out


DECREASE = InvariantForm()


def make_form(
    system: System,
    invariant: str,
    form: str = DEFAULT_FORM,
    level: float | str | None = None,
    domain: dict[str, tuple[float, float]] | None = None,
    certificate: Mapping[str, Any] | None = None,
) -> InvariantForm:
    """The form a command asked for, with its input checked (clear one-line errors).

    Args:
        form: "decrease" or "sublevel".
        level: c (a number > 0 and <= max_D V), "auto", or None (sublevel: auto).
        domain: D (default: the system's partition domain).
        certificate: a cert.json ``certificate`` entry, already checked against the
            system's hash: the sublevel form with its V and level (form and level unset).
    """
    form = check_form(form)
    system.check_invariant(invariant)
    if certificate is not None:
        if level is not None or domain is not None:
            raise ExplorerError("a certificate brings its own level and domain: give no "
                                "--level with --certificate")
        return certificate_form(system, certificate)
    if form == "decrease":
        if level is not None:
            raise ExplorerError("--level applies to --form sublevel only")
        return DECREASE
    dom = {k: (float(v[0]), float(v[1])) for k, v in (domain or system.domain).items()}
    check_domain_safe(system, dom)
    top = max_level(system, invariant, dom)
    base = InvariantForm("sublevel", None, tuple((k, lo, hi) for k, (lo, hi) in dom.items()))
    if level is None or level == "auto":
        c, share = auto_level(system, invariant, base, top)
        rule = (f"auto: the largest share of D ({share:.4f}) in Inv_c whose next state under "
                f"perfect perception stays in Inv_c with a {AUTO_MARGIN:.0%} margin, among "
                f"{AUTO_CANDIDATES} levels up to max_D V = {top:.6g}")
        return InvariantForm("sublevel", c, base.domain, rule)
    try:
        c = float(level)
    except (TypeError, ValueError):
        raise ExplorerError(f"--level must be a number or auto, got {level!r}") from None
    if not math.isfinite(c) or c <= 0:
        raise ExplorerError(f"--level must be a positive number, got {level!r}")
    if c > top:
        raise ExplorerError(
            f"--level {c!r} is above the maximum of {invariant} over the domain D "
            f"({top:.6g}): Inv_c would be all of D; choose a level in (0, {top:.6g}]"
        )
    return InvariantForm("sublevel", c, base.domain, "given")


def certificate_form(system: System, certificate: Mapping[str, Any]) -> InvariantForm:
    """The sublevel form of a certificate entry (V, level, domain) for ``system``."""
    try:
        level = float(certificate["level"])
        recorded = {k: (float(v[0]), float(v[1])) for k, v in certificate["domain"].items()}
        terms = tuple(from_python(str(certificate["expression"])))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
        raise ExplorerError(f"malformed certificate entry ({error!r})") from None
    dom = {k: (float(lo), float(hi)) for k, (lo, hi) in system.domain.items()}
    if recorded != dom:
        raise ExplorerError(f"the certificate's domain {recorded} is not the system's "
                            f"partition domain {dom}")
    check_domain_safe(system, dom)
    extra = set().union(*(E.free_variables(t) for t in terms)) - set(dom)
    if extra or not (math.isfinite(level) and level > 0):
        raise ExplorerError(f"the certificate's V uses {sorted(extra)} beyond the domain's "
                            f"axes, or its level {level!r} is not positive")
    return InvariantForm("sublevel", level, tuple((k, lo, hi) for k, (lo, hi) in dom.items()),
                         "certificate", terms, json.dumps(dict(certificate), sort_keys=True))


def form_from_json(document: dict[str, Any]) -> InvariantForm:
    """The form of an abstraction document (old files without one: the paper's form)."""
    entry = document.get("invariant_form") or {"form": DEFAULT_FORM}
    if check_form(entry["form"]) == "decrease":
        return DECREASE
    if "certificate" in entry:
        cert = entry["certificate"]
        domain = tuple((k, float(v[0]), float(v[1])) for k, v in entry["domain"].items())
        return InvariantForm("sublevel", float(entry["level"]), domain, entry.get("level_rule"),
                             tuple(from_python(str(cert["expression"]))),
                             json.dumps(cert, sort_keys=True))
    domain = tuple((k, float(v[0]), float(v[1])) for k, v in entry["domain"].items())
    return InvariantForm("sublevel", float(entry["level"]), domain, entry.get("level_rule"))


def auto_level(
    system: System, invariant: str, base: InvariantForm, top: float
) -> tuple[float, float]:
    """(c, share of D) by the rule of the module docstring."""
    dom = base.domain_dict()
    (ylo, yhi), (tlo, thi) = dom["y"], dom["theta"]
    ys, ts = np.meshgrid(np.linspace(ylo, yhi, AUTO_GRID), np.linspace(tlo, thi, AUTO_GRID))
    states = np.stack([np.zeros(ys.size), ys.ravel(), ts.ravel()], axis=-1)
    truth = system.ground_truth(states)
    v_now = system.tracking_error(invariant, truth)
    nxt = system.step(states, truth)
    v_next = system.tracking_error(invariant, system.ground_truth(nxt))
    stays = np.ones(states.shape[0], bool)
    for axis, (lo, hi) in dom.items():
        slack = AUTO_MARGIN * (hi - lo)
        column = nxt[:, STATE_NAMES.index(axis)]
        stays &= (column >= lo + slack) & (column <= hi - slack)
    best_c, best_share = top, -1.0
    for j in range(1, AUTO_CANDIDATES + 1):
        c = top * j / AUTO_CANDIDATES
        good = (v_now <= c) & stays & (v_next <= c - AUTO_MARGIN * top)
        share = float(np.mean(good))
        if share >= best_share:
            best_c, best_share = c, share
    return float(best_c), best_share
