"""Anytime-valid tests of "precision >= tau" on a Bernoulli stream, and the map's error rule.

The stream is X_1, X_2, ... in {0, 1}: "the percept of image t lies inside its cell's safe
ball", i.i.d. with unknown precision p. After n images of which s are inside:

* :func:`log_e_precise` is the log of a Beta-mixture likelihood ratio against H0: p <= tau,
  the mixing density Beta(a, b) restricted to (tau, 1). For every p0 <= tau it is a
  non-negative supermartingale with initial value 1 (each factor of the likelihood ratio
  against tau has mean <= 1 under p0), so by Ville's inequality it exceeds 1/alpha at some
  n with probability at most alpha, however the stream is stopped: an e-process.
  A large value is evidence for "precise" (p > tau).
* :func:`log_e_imprecise` is the mirror image (H0: p >= tau, mixing over (0, tau)): a large
  value is evidence for "imprecise" (p < tau).
* :func:`confidence_sequence` is the Beta(1, 1)-mixture confidence sequence of p: the p0
  whose two-sided mixture likelihood ratio stays below 1/alpha. It covers p at every n at
  once with probability >= 1 - alpha (Howard et al., "Time-uniform, nonparametric,
  nonasymptotic confidence sequences").

Many (cell, environment) pairs make one map; the e-values of all pairs' two hypotheses go
through one rule (:data:`RULES`): ``ebh`` (Wang & Ramdas, "False discovery rate control with
e-values": the expected share of wrong decisions among the map's decisions is <= alpha,
under any dependence between the pairs), ``holm`` (Holm's step-down on p = 1/e) or
``bonferroni`` (e >= K/alpha): the probability of any wrong decision is <= alpha.

Everything is vectorised over arrays of counts; numpy and scipy only.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
from scipy.special import betainc, betaincc, betaln, ndtri

from explorer.errors import ExplorerError

Rule = Literal["ebh", "holm", "bonferroni"]
RULES: tuple[Rule, ...] = get_args(Rule)
PRIOR = (1.0, 1.0)
"""Beta(a, b) mixing density of the e-processes (restricted to one side of tau)."""

_LOG_MAX = 709.0  # exp() of more overflows a float


def check_level(name: str, value: float) -> float:
    """``value`` as a float strictly inside (0, 1), else a one-line error naming ``name``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ExplorerError(f"bad {name} {value!r}: expected a number in (0, 1)") from None
    if not 0.0 < number < 1.0:
        raise ExplorerError(f"bad {name} {value!r}: expected a number in (0, 1)")
    return number


def check_rule(rule: str) -> Rule:
    if rule not in RULES:
        raise ExplorerError(f"unknown error rule {rule!r}; known: {', '.join(RULES)}")
    return rule  # type: ignore[return-value]


def _log_mixture(s: np.ndarray, n: np.ndarray, tau: float, upper: bool,
                 prior: tuple[float, float]) -> np.ndarray:
    """log of the mixture over the side of tau (``upper``: (tau, 1)) of L(p) / L(tau)."""
    a, b = prior
    s, n = np.asarray(s, float), np.asarray(n, float)
    f = n - s
    tail = betaincc if upper else betainc  # the prior's mass on that side, before and after
    with np.errstate(divide="ignore"):
        posterior = betaln(a + s, b + f) + np.log(tail(a + s, b + f, tau))
        start = betaln(a, b) + np.log(tail(a, b, tau))
    return posterior - start - s * np.log(tau) - f * np.log1p(-tau)


def log_e_precise(s: np.ndarray, n: np.ndarray, tau: float,
                  prior: tuple[float, float] = PRIOR) -> np.ndarray:
    """log e-value against H0: p <= tau after ``n`` images, ``s`` inside (0 at n = 0)."""
    return _log_mixture(s, n, tau, True, prior)


def log_e_imprecise(s: np.ndarray, n: np.ndarray, tau: float,
                    prior: tuple[float, float] = PRIOR) -> np.ndarray:
    """log e-value against H0: p >= tau after ``n`` images, ``s`` inside (0 at n = 0)."""
    return _log_mixture(s, n, tau, False, prior)


def e_value(log_e: np.ndarray) -> np.ndarray:
    """exp of a log e-value, capped below float overflow (for files)."""
    return np.exp(np.minimum(np.asarray(log_e, float), _LOG_MAX))


def confidence_sequence(s: np.ndarray, n: np.ndarray, alpha: float,
                        iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the Beta(1, 1)-mixture confidence sequence at level 1 - alpha.

    The set {p0 : B(1 + s, 1 + f) / (p0^s (1 - p0)^f) < 1/alpha} is an interval around s/n
    (the log of the ratio is convex in p0); its ends are found by bisection. n = 0: [0, 1].
    """
    s, n = np.asarray(s, float), np.asarray(n, float)
    f = n - s
    bound = betaln(1 + s, 1 + f) + np.log(alpha)  # inside: s log p + f log(1 - p) > bound
    centre = np.divide(s, n, out=np.full(s.shape, 0.5), where=n > 0)

    def inside(p: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            value = np.where(s > 0, s * np.log(p), 0.0) + np.where(f > 0, f * np.log1p(-p), 0.0)
        return value > bound

    ends = []
    for edge in (0.0, 1.0):
        out, into = np.full(s.shape, edge), centre.copy()  # outside / inside the set
        reach = inside(out)  # the set reaches this end of [0, 1]
        for _ in range(iterations):
            middle = 0.5 * (out + into)
            keep = inside(middle)
            into = np.where(keep, middle, into)
            out = np.where(keep, out, middle)
        ends.append(np.where(reach | (n == 0), edge, into))
    return ends[0], ends[1]


def rejections(log_e: np.ndarray, alpha: float, rule: Rule = "ebh") -> np.ndarray:
    """Which of K hypotheses ``rule`` rejects at level ``alpha`` from their log e-values."""
    log_e = np.asarray(log_e, float).reshape(-1)
    count = log_e.size
    out = np.zeros(count, bool)
    if count == 0:
        return out
    log_k = np.log(count / alpha)
    if rule == "bonferroni":
        return log_e >= log_k
    order = np.argsort(-log_e, kind="stable")
    ranked = log_e[order]
    ranks = np.arange(1, count + 1)
    if rule == "ebh":  # the largest k with e_(k) >= K / (alpha k); reject the k largest
        passing = np.flatnonzero(ranked >= log_k - np.log(ranks))
        taken = passing[-1] + 1 if passing.size else 0
    elif rule == "holm":  # step down: p_(i) = 1/e_(i) <= alpha / (K - i + 1) while it holds
        passing = ranked >= np.log((count - ranks + 1) / alpha)
        taken = int(np.argmin(passing)) if not passing.all() else count
    else:
        raise ExplorerError(f"unknown error rule {rule!r}; known: {', '.join(RULES)}")
    out[order[:taken]] = True
    return out


def next_threshold(count: int, rejected: int, alpha: float, rule: Rule = "ebh") -> float:
    """log of the e-value a further hypothesis needs to be rejected, ``rejected`` of
    ``count`` being rejected already (for ranking which pair to sample next)."""
    if rule == "bonferroni":
        return float(np.log(count / alpha))
    if rule == "holm":
        return float(np.log(max(count - rejected, 1) / alpha))
    return float(np.log(count / (alpha * (rejected + 1))))


def lowest_threshold(alpha: float, rule: Rule, hypotheses: int) -> float:
    """The least e-value that can reject a hypothesis under ``rule`` over ``hypotheses``
    (two per pair, of which at most one is rejected): e-BH's K / (alpha k) at k = K / 2,
    Holm's last step (K / 2 + 1) / alpha, Bonferroni's K / alpha."""
    count = max(int(hypotheses), 2)
    return {"ebh": 2.0, "holm": count / 2 + 1.0, "bonferroni": float(count)}[rule] / alpha


FEWEST_LIMIT = 100_000
"""The most images :func:`fewest_images_precise` looks through for this map's count."""


def fewest_images_precise(tau: float, alpha: float, rule: Rule = "ebh",
                          hypotheses: int = 2, limit: int = FEWEST_LIMIT
                          ) -> dict[str, int | None]:
    """The fewest images, every one inside the ball, after which a pair can be precise.

    ``any_test``: for any level-``alpha`` test of one pair, sequential or not: under
    p = tau, n images all inside have probability tau^n, so a test that rejects p <= tau
    on them needs tau^n <= alpha. ``any_e_process``: for any e-process at ``rule``'s
    lowest threshold t (:func:`lowest_threshold`): its mean under p = tau is at most 1, so
    on those images it is at most tau^-n, and t needs tau^-n >= t. ``this_map``: for this
    module's e-process at that threshold (None when ``limit`` images do not reach it).
    Below these counts a budget allows only imprecise decisions.
    """
    threshold = lowest_threshold(alpha, rule, hypotheses)
    n = np.arange(1, limit + 1, dtype=float)
    passing = np.flatnonzero(log_e_precise(n, n, tau) >= np.log(threshold))
    return {"any_test": int(np.ceil(np.log(alpha) / np.log(tau) - 1e-9)),
            "any_e_process": int(np.ceil(np.log(1 / threshold) / np.log(tau) - 1e-9)),
            "this_map": int(passing[0]) + 1 if passing.size else None}


def wilson_decisions(s: np.ndarray, n: np.ndarray, tau: float,
                     alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """The fixed design's decisions from a two-sided Wilson interval at 1 - alpha, computed
    once: (precise: lower > tau, imprecise: upper < tau); n = 0 decides nothing. Valid only
    when n is fixed in advance, not when the interval is re-checked as images arrive."""
    from explorer.closedloop.stats import wilson_interval

    s, n = np.asarray(s, float), np.asarray(n, float)
    some = n > 0
    lo, hi = wilson_interval(s, np.where(some, n, 1.0), float(ndtri(1 - alpha / 2)))
    return some & (lo > tau), some & (hi < tau)


def budget_note(config_budget: int, tau: float, alpha: float, rule: Rule,
                hypotheses: int) -> str | None:
    """One line when ``config_budget`` images per pair cannot reach a precise decision."""
    fewest = fewest_images_precise(tau, alpha, rule, hypotheses)
    needed = fewest["this_map"]
    if needed is not None and config_budget >= needed:
        return None
    return (f"note: a budget of {config_budget} images per pair allows only imprecise "
            f"decisions: at tau {tau:g} and alpha {alpha:g} a pair is decided precise after "
            f"{needed if needed is not None else f'more than {FEWEST_LIMIT}'} images at the least "
            f"({rule}; {fewest['any_test']} for any valid test of one pair)")


def guarantee(rule: Rule, tau: float, alpha: float, hypotheses: int) -> str:
    """The map's guarantee in one sentence."""
    what = (f"in expectation at most {100 * alpha:g} % of the map's precise and imprecise "
            "decisions are wrong (e-BH, false discovery rate)" if rule == "ebh" else
            f"with probability at least {100 * (1 - alpha):g} % no precise or imprecise "
            f"decision of the map is wrong ({'Holm' if rule == 'holm' else 'Bonferroni'}, "
            "family-wise)")
    return (f"Precise: the CNN's percept lies in the cell's safe ball more than {100 * tau:g} % "
            f"of the time in that environment; imprecise: less. Over all {hypotheses} "
            f"hypotheses (two per cell and environment), {what}, whenever sampling stopped.")
