"""The counterexample-guided search for a certificate (V, c), as in Fossil: a learner proposes
parameters from sampled states, the checker proves them or returns counterexamples, which
join the samples for the next round.

Learner, for a template linear in its parameters (the polynomials, the polytope): the linear
program of ``lp_learner``. Otherwise ``scipy.optimize.differential_evolution`` (seeded, so
the search is deterministic) maximises the share of the sampled states of D inside the sample-valid sublevel set: for
parameters p, V is evaluated at the samples and at their next states under perfect
perception; a level c is sample-valid when every sample with V <= c has its next state in D
and either V decreases there, V(x') <= (1 - margin) V(x), or V(x') <= (1 - margin)(1 - band) c
(``LEARNER_BAND``). The largest such c is found exactly by sorting the samples by V
(the membership changes only at their values).

Checker: ``checker.check_certificate``. When it refutes the proposed level, the
counterexamples join the samples and the level is stepped down from the proposal until one is
proven, then bisected between the two; the largest proven level stands for that round. The best proven certificate
over the templates and rounds (by its share of D, on a regular grid) is the result, and every
proven one is kept beside it (``Synthesis.proven``) for the other objectives of
``objective``; if none is proven, the error names the best candidate and its counterexample.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution

from explorer.abstraction.synthesis.checker import (
    DEFAULT_MARGIN,
    CheckResult,
    check_certificate,
    closed_loop,
)
from explorer.abstraction.synthesis.lp_learner import features, leaves_within, propose_linear
from explorer.abstraction.synthesis.templates import (
    DEFAULT_TEMPLATES,
    TEMPLATES,
    Candidate,
    Template,
    builtin_template,
)
from explorer.errors import ExplorerError
from explorer.systems import System, numpy_backend

DEFAULT_SEED = 0
SAMPLE_GRID = 61
"""States per axis of D the learner samples (plus the counterexamples found)."""
SHARE_GRID = 201
"""States per axis of the regular grid on which the share of D in Inv is estimated."""
DEFAULT_ROUNDS = 3
DEFAULT_GENERATIONS = 60
SCAN_STEPS = 20
BISECTIONS = 8
LEARNER_BAND = 0.1
"""A sample where V does not decrease bars the levels up to V(x') / (1 - margin) / (1 - band):
the states that leak lie in a thin shell below the level, which a grid of samples would
miss; the band makes the learner ask for decrease within 10 % of the level instead."""


@dataclass
class Synthesis:
    """A proven certificate and how it was found.

    Attributes:
        candidate: V; level: c; margin: relative to c.
        share: share of D's share grid in Inv.
        check: the checker's proof (boxes, seconds).
        history: one entry per template and round (proposal, verdict, proven level).
        proven: every certificate the search proved (one per round that proved one, in
            search order, this one among them), for ``objective.choose_certificate``.
        objective: what chose this one: {"name", "value", ...} (``objective``).
    """

    candidate: Candidate
    level: float
    margin: float
    share: float
    check: CheckResult
    seconds: float
    history: list[dict[str, Any]] = field(default_factory=list)
    proven: list[Synthesis] = field(default_factory=list)
    objective: dict[str, Any] = field(default_factory=dict)


class _Samples:
    """States of D, their next states under perfect perception, and which stay in D."""

    def __init__(self, system: System, axes: tuple[str, ...], states: np.ndarray) -> None:
        self.axes = axes
        self.step = closed_loop(system)
        self.lo = np.array([system.domain[a][0] for a in axes])
        self.hi = np.array([system.domain[a][1] for a in axes])
        self.states = np.empty((0, len(axes)))
        self.next = np.empty((0, len(axes)))
        self.add(states)

    def advance(self, states: np.ndarray) -> np.ndarray:
        """One step of the closed loop under perfect perception, (N, axes) -> (N, axes)."""
        env = {a: states[:, i] for i, a in enumerate(self.axes)}
        return np.stack([np.broadcast_to(numpy_backend.evaluate(self.step[a], env),
                                         (states.shape[0],)) for a in self.axes], axis=-1)

    def add(self, states: np.ndarray) -> None:
        states = np.asarray(states, float).reshape(-1, len(self.axes))
        nxt = self.advance(states)
        self.states = np.concatenate([self.states, states])
        self.next = np.concatenate([self.next, nxt])
        self.stays = np.all((self.next >= self.lo) & (self.next <= self.hi), axis=1)


def _template_values(template: Template, params: np.ndarray, states: np.ndarray,
                     axes: tuple[str, ...]) -> np.ndarray:
    """V at the states for each parameter vector: params (P, S) -> values (S, N)."""
    env: dict[str, np.ndarray] = {a: states[None, :, i] for i, a in enumerate(axes)}
    env.update({p: params[k][:, None] for k, p in enumerate(template.parameters)})
    shape = (params.shape[1], states.shape[0])
    with np.errstate(all="ignore"):
        parts = [np.broadcast_to(numpy_backend.evaluate(t, env), shape) for t in template.terms]
    return np.max(np.stack(parts), axis=0)


def sample_levels(v_now: np.ndarray, v_next: np.ndarray, stays: np.ndarray, weight: np.ndarray,
                  margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row (one parameter vector each): the largest sample-valid level and its share.

    Rows with no valid level get level 0 and share 0. ``weight`` (N,) says which samples
    count towards the share (the grid, not the counterexamples).
    """
    order = np.argsort(v_now, axis=1, kind="stable")
    vs = np.take_along_axis(v_now, order, axis=1)
    # a sample where V decreases by the margin constrains no level; one where it does not
    # needs the level above V(x') / (1 - margin) by a band (see LEARNER_BAND)
    decreases = v_next <= (1 - margin) * v_now
    needs = np.where(decreases, 0.0, v_next / ((1 - margin) * (1 - LEARNER_BAND)))
    needed = np.maximum.accumulate(np.take_along_axis(needs, order, axis=1), axis=1)
    ok = np.logical_and.accumulate(stays[order], axis=1)
    level = np.maximum(vs, needed)
    following = np.concatenate([vs[:, 1:], np.full((vs.shape[0], 1), np.inf)], axis=1)
    valid = ok & (level < following) & np.isfinite(level) & (level > 0)
    covered = np.cumsum(weight[order], axis=1) / max(float(weight.sum()), 1.0)
    score = np.where(valid, covered, -1.0)
    best = np.argmax(score, axis=1)
    rows = np.arange(v_now.shape[0])
    found = valid[rows, best]
    return np.where(found, level[rows, best], 0.0), np.where(found, covered[rows, best], 0.0)


def share_of_domain(system: System, candidate: Candidate, level: float,
                    grid: int = SHARE_GRID) -> float:
    """Share of a regular grid of D (``grid`` points per axis) with V <= c."""
    axes = tuple(system.domain)
    mesh = np.meshgrid(*[np.linspace(*system.domain[a], grid) for a in axes], indexing="ij")
    return float(np.mean(candidate.values(dict(zip(axes, mesh))) <= level))


def synthesize(
    system: System,
    templates: list[Template | str] | None = None,
    *,
    margin: float = DEFAULT_MARGIN,
    seed: int = DEFAULT_SEED,
    rounds: int = DEFAULT_ROUNDS,
    generations: int = DEFAULT_GENERATIONS,
    sample_grid: int = SAMPLE_GRID,
    max_boxes: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> Synthesis:
    """The best proven certificate over the templates (see the module docstring).

    ``progress`` is called with each round's history entry.
    Raises ExplorerError naming the best candidate and its counterexample when none is
    proven.
    """
    start = time.perf_counter()
    if not 0 <= margin < 1:
        raise ExplorerError(f"the margin must be in [0, 1), got {margin!r}")
    for name, value in (("rounds", rounds), ("generations", generations),
                        ("sample_grid", sample_grid)):
        if value < 1:
            raise ExplorerError(f"{name} must be at least 1, got {value}")
    if seed < 0:
        raise ExplorerError(f"the seed must be 0 or more, got {seed}")
    axes = tuple(system.domain)
    chosen = [builtin_template(t, system) if isinstance(t, str) else t
              for t in (templates or DEFAULT_TEMPLATES)]
    budget = {} if max_boxes is None else {"max_boxes": max_boxes}
    best: Synthesis | None = None
    # the refuted proposal of the largest sample share, for the error if nothing is proven
    refuted: tuple[float, Candidate, float, dict[str, Any]] | None = None
    history: list[dict[str, Any]] = []
    proven: list[Synthesis] = []
    for template in chosen:
        extra = template.state_names() - set(axes)
        if extra:
            raise ExplorerError(f"template {template.name!r} uses {sorted(extra)}, which are "
                                f"not axes of the domain {list(axes)}")
        mesh = np.meshgrid(*[np.linspace(*system.domain[a], sample_grid) for a in axes],
                           indexing="ij")
        samples = _Samples(system, axes, np.stack([m.ravel() for m in mesh], axis=-1))
        grid_count = samples.states.shape[0]
        for round_ in range(rounds):
            weight = np.arange(samples.states.shape[0]) < grid_count
            params, level, sample_share = _propose(template, samples, weight, margin, seed + round_,
                                     generations)
            candidate = template.instantiate(params.tolist())
            entry: dict[str, Any] = {"template": template.name, "round": round_,
                                     "parameters": candidate.parameter_dict(),
                                     "proposed_level": level}
            history.append(entry)
            if level <= 0:
                entry["verdict"] = "no sample-valid level"
                if progress is not None:
                    progress(entry)
                continue
            result = check_certificate(system, candidate, level, margin, **budget)
            entry["verdict"] = result.status
            proven_level, proof = (level, result) if result.proven else (0.0, None)
            if not result.proven:
                if result.counterexamples:
                    samples.add(np.array([[cx["state"][a] for a in axes]
                                          for cx in result.counterexamples]))
                    if refuted is None or sample_share > refuted[0]:
                        refuted = (sample_share, candidate, level, result.counterexamples[0])
                proven_level, proof = _bisect(system, candidate, level, margin, budget)
            entry["proven_level"] = proven_level
            if progress is not None:
                progress(entry)
            if proof is None:
                continue
            share = share_of_domain(system, candidate, proven_level)
            entry["share"] = share
            proven.append(Synthesis(candidate, proven_level, margin, share, proof, 0.0,
                                    objective={"name": "share", "value": share}))
            if best is None or share > best.share:
                best = proven[-1]
            if result.proven:
                break
    if best is None:
        if refuted is None:
            raise ExplorerError(f"{system.name}: no certificate found: no template "
                                f"({', '.join(t.name for t in chosen)}) has a level at which "
                                "the sampled states stay in their sublevel set")
        _, candidate, level, cx = refuted
        raise ExplorerError(
            f"{system.name}: no certificate proven; the best candidate, {candidate.label()} "
            f"at level {level:.6g}, fails at state "
            f"{ {k: round(v, 6) for k, v in cx['state'].items()} } ({cx['reason']})"
            f"{_other_templates(chosen)}")
    return replace(best, seconds=time.perf_counter() - start, history=history, proven=proven)


def _other_templates(tried: Sequence[Template]) -> str:
    """The failure's hint: the built-in templates the search did not try."""
    untried = [name for name in TEMPLATES if name not in {t.name for t in tried}]
    return f"; other templates: --template {','.join(untried)}" if untried else ""


def _propose(template: Template, samples: _Samples, weight: np.ndarray, margin: float,
             seed: int, generations: int) -> tuple[np.ndarray, float, float]:
    """The learner: parameters of the largest sample-valid share, that level and share."""
    axes = samples.axes
    now_features = features(template, samples.states, axes) \
        if template.learner == "auto" else None
    if now_features is not None:
        params = _propose_linear(template, samples, weight, margin, now_features)
    else:
        params = _evolve(template, samples, weight, margin, seed, generations)
    now = _template_values(template, params[:, None], samples.states, axes)
    nxt = _template_values(template, params[:, None], samples.next, axes)
    level, share = sample_levels(now, nxt, samples.stays, weight, margin)
    return params, float(level[0]), float(share[0])


def _propose_linear(template: Template, samples: _Samples, weight: np.ndarray, margin: float,
                    now_features: np.ndarray) -> np.ndarray:
    """``lp_learner.propose_linear`` on the samples."""
    after = features(template, samples.next, samples.axes)
    assert after is not None  # linear at the states, so at their successors
    leaves = leaves_within(samples.advance, samples.states, samples.lo, samples.hi)

    def score(params: np.ndarray) -> float:
        now = _template_values(template, params[:, None], samples.states, samples.axes)
        nxt = _template_values(template, params[:, None], samples.next, samples.axes)
        return float(sample_levels(now, nxt, samples.stays, weight, margin)[1][0])

    return propose_linear(template, now_features, after, leaves, weight, margin, score)


def _evolve(template: Template, samples: _Samples, weight: np.ndarray, margin: float,
            seed: int, generations: int) -> np.ndarray:
    """Differential evolution over the template's bounds (the sample-valid share)."""
    axes = samples.axes

    def objective(params: np.ndarray) -> np.ndarray:
        params = params.reshape(len(template.parameters), -1)
        now = _template_values(template, params, samples.states, axes)
        nxt = _template_values(template, params, samples.next, axes)
        return -sample_levels(now, nxt, samples.stays, weight, margin)[1]

    found = differential_evolution(
        objective, template.bounds, seed=seed, maxiter=generations, popsize=16, tol=1e-8,
        polish=False, vectorized=True, updating="deferred",
    )
    return np.asarray(found.x, float)


def _bisect(system: System, candidate: Candidate, refuted_level: float, margin: float,
            budget: dict[str, int]) -> tuple[float, CheckResult | None]:
    """The largest proven level below a refuted one: levels stepped down from it until one
    is proven (small levels may fail where larger ones hold, so no plain bisection from 0),
    then bisected between that one and the refuted one above it, and re-checked in full."""
    lo = hi = 0.0
    for k in range(1, SCAN_STEPS + 1):
        level = refuted_level * (1.0 - k / (SCAN_STEPS + 1))
        if check_certificate(system, candidate, level, margin, max_counterexamples=1,
                             **budget).proven:
            lo, hi = level, refuted_level * (1.0 - (k - 1) / (SCAN_STEPS + 1))
            break
    if lo == 0.0:
        return 0.0, None
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        result = check_certificate(system, candidate, mid, margin, max_counterexamples=1,
                                   **budget)
        if result.proven:
            lo = mid
        else:
            hi = mid
    proof = check_certificate(system, candidate, lo, margin, **budget)
    return (lo, proof) if proof.proven else (0.0, None)
