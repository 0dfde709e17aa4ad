"""The learner for templates linear in their parameters: a linear program (HiGHS).

V = max_k V_k with V_k(x; p) = sum_j p_j f_kj(x) (the polynomials, the polytope, a user's
template of that shape). The level is fixed to 1 (the scale of p is free), and the
samples of D are split by simulating the closed loop under perfect perception for
``HORIZON`` steps: those that leave D within it must lie outside Inv, the others may lie
inside. With each sample x assigned the piece k(x) that is largest there under the previous
round's parameters, the program asks (every row softened by a slack, so it is always
feasible):

* a sample that stays: V_j(x) <= 1 for every j (slack weighted by the sample's share of
  the grid: the objective is the share of D outside Inv, relaxed to its hinge), and
  V_j(x') <= (1 - m) V_k(x)(x) for every j, so V decreases by a factor 1 - m along the
  closed loop and every sublevel set is inductive on the samples (slack weighted by
  ``VIOLATION_WEIGHT``);
* a sample that leaves: V_k(x)(x) >= 1 + ``OUTSIDE_GAP`` (weighted the same).

m is the certificate's margin plus ``EXTRA_MARGIN``, room for the checker's boxes between
the samples. The pieces are re-assigned and the program solved again ``ROUNDS`` times;
the parameters with the largest sample-valid share win (``learner.sample_levels``).
Why a linear program and not differential evolution: the 5 to 36 coefficients of these
templates are too many for DE to search in seconds, while the program solves the sampled
claim exactly in about a second.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csr_matrix, hstack, identity, vstack

from explorer.abstraction.synthesis.templates import Template
from explorer.errors import ExplorerError
from explorer.systems import numpy_backend

HORIZON = 400
"""Steps of the perfect-perception closed loop that split the samples (leave D or not)."""
EXTRA_MARGIN = 0.001
OUTSIDE_GAP = 0.02
VIOLATION_WEIGHT = 100.0
ROUNDS = 4
INNER = 0.5
INNER_BOUND = 0.85
"""After the first round, a sample the previous round put deep inside (V < ``INNER``) is
asked only for V(x') <= ``INNER_BOUND`` instead of a decrease: the level set, not every
sublevel set, must be inductive, and near the rest point a decrease by 1 - m is more than
a polytope can give (the AgBot's lateral error shrinks about 0.5 % per step)."""
_LINEAR_RTOL = 1e-9


def features(template: Template, states: np.ndarray, axes: tuple[str, ...]) -> np.ndarray | None:
    """f_kj at the states, (pieces, states, parameters), or None when a term is not linear
    in the parameters (a part without a parameter, or a product of two), checked at the
    states and at one random parameter vector."""
    env: dict[str, np.ndarray] = {a: states[:, i] for i, a in enumerate(axes)}
    n, size = states.shape[0], len(template.parameters)
    rng = np.random.default_rng(0)
    probe = rng.uniform(-1.0, 1.0, size)
    out = np.empty((len(template.terms), n, size))
    with np.errstate(all="ignore"):
        for k, term in enumerate(template.terms):
            def at(values: np.ndarray, term=term) -> np.ndarray:
                point = {**env, **{p: float(v) for p, v in zip(template.parameters, values)}}
                return np.broadcast_to(numpy_backend.evaluate(term, point), (n,))

            base = at(np.zeros(size))
            for j in range(size):
                out[k, :, j] = at(np.eye(size)[j])
            scale = max(float(np.max(np.abs(out[k]), initial=0.0)), 1.0)
            if not np.all(np.isfinite(out[k])) or np.max(np.abs(base)) > _LINEAR_RTOL * scale \
                    or not np.allclose(at(probe), out[k] @ probe, rtol=1e-7,
                                       atol=_LINEAR_RTOL * scale):
                return None
    return out


def leaves_within(step: Callable[[np.ndarray], np.ndarray], states: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, horizon: int = HORIZON) -> np.ndarray:
    """Which states leave the box [lo, hi] within ``horizon`` steps of ``step``."""
    current, left = states, np.zeros(states.shape[0], bool)
    for _ in range(horizon):
        current = step(current)
        left |= ~np.all((current >= lo) & (current <= hi), axis=1)
    return left


def propose_linear(template: Template, now: np.ndarray, after: np.ndarray, leaves: np.ndarray,
                   weight: np.ndarray, margin: float,
                   score: Callable[[np.ndarray], float]) -> np.ndarray:
    """Parameters of the best round (by ``score``, the sample-valid share); ``now``,
    ``after``: ``features`` at the samples and at their next states."""
    n, size = now.shape[1:]
    decrease = 1.0 - (margin + EXTRA_MARGIN)
    if decrease <= 0:
        raise ExplorerError(f"the margin {margin} leaves the linear program no decrease")
    stay, out = np.flatnonzero(~leaves), np.flatnonzero(leaves)
    total = max(float(weight.sum()), 1.0)
    params = np.zeros(size)  # the first round assigns every sample the first piece
    best, best_score = params, -np.inf
    inner = np.zeros(n, bool)  # the first round asks every staying sample for decrease
    for _ in range(ROUNDS):
        values = np.einsum("kns,s->kn", now, params)
        assigned = np.argmax(values, axis=0)
        found = _solve(template, now, after, stay, out, assigned, weight / total, decrease,
                       inner)
        if found is None:
            break
        value = score(found)
        if value > best_score:
            best, best_score = found, value
        if np.allclose(found, params, rtol=1e-9, atol=1e-12):
            break
        params = found
        inner = np.max(np.einsum("kns,s->kn", now, params), axis=0) < INNER
    return best


def _solve(template: Template, now: np.ndarray, after: np.ndarray, stay: np.ndarray,
           out: np.ndarray, assigned: np.ndarray, share: np.ndarray,
           decrease: float, inner: np.ndarray) -> np.ndarray | None:
    pieces, _, size = now.shape
    ns, no = stay.size, out.size
    own_now = now[assigned, np.arange(now.shape[1])]  # (n, size): the assigned piece at x
    blocks, rhs = [], []

    def rows(coef: np.ndarray, slack_block: int, bound: float | np.ndarray) -> None:
        """coef @ p - slack <= bound, one row per sample of that block."""
        count = coef.shape[0]
        slack = [csr_matrix((count, m)) for m in (ns, ns, no)]
        slack[slack_block] = -identity(count, format="csr")
        blocks.append(hstack([csr_matrix(coef), *slack]))
        rhs.append(np.broadcast_to(bound, (count,)))

    deep, edge = stay[inner[stay]], stay[~inner[stay]]
    ns = deep.size + edge.size
    for j in range(pieces):
        rows(now[j, stay], 0, 1.0)
    for j in range(pieces):
        rows(np.concatenate([after[j, edge] - decrease * own_now[edge], after[j, deep]]), 1,
             np.concatenate([np.zeros(edge.size), np.full(deep.size, INNER_BOUND)]))
    rows(-own_now[out], 2, -(1.0 + OUTSIDE_GAP))
    # a violation costs the same at every sample, counterexamples (no share) included
    violation = VIOLATION_WEIGHT / now.shape[1]
    cost = np.concatenate([np.zeros(size), share[stay], np.full(ns, violation),
                           np.full(no, violation)])
    bounds = [*template.bounds, *([(0.0, None)] * (2 * ns + no))]
    result = linprog(cost, A_ub=vstack(blocks).tocsr(), b_ub=np.concatenate(rhs),
                     bounds=bounds, method="highs")
    return np.asarray(result.x[:size], float) if result.status == 0 else None
