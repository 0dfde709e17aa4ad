"""The operating envelope: anytime-valid decisions per (cell, environment), the map's error
rule, ``explorer envelope --pool`` on samples of known precision, resuming, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from explorer.envelope.sequential import (
    confidence_sequence,
    log_e_imprecise,
    log_e_precise,
    rejections,
    wilson_decisions,
)

TAU, ALPHA = 0.9, 0.05


# ------------------------------------------------------------------ the statistics
def streams(p: float, runs: int, length: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(inside so far, images so far) after every image of ``runs`` Bernoulli(p) streams."""
    inside = np.cumsum(np.random.default_rng(seed).random((runs, length)) < p, axis=1)
    return inside, np.broadcast_to(np.arange(1, length + 1), inside.shape)


@pytest.mark.parametrize("p", [TAU, TAU - 0.03])
def test_checked_after_every_image_the_e_processes_keep_their_level(p):
    """At precision tau (and just below it), checked after each of 300 images, the
    e-process decides "precise" wrongly in at most alpha of 1000 streams; a Wilson
    interval re-checked the same way decides wrongly far more often."""
    s, n = streams(p, 1000, 300, seed=1)
    wrong_precise = (log_e_precise(s, n, TAU).max(axis=1) >= np.log(1 / ALPHA)).mean()
    assert wrong_precise <= ALPHA
    wilson_precise, wilson_imprecise = wilson_decisions(s, n, TAU, ALPHA)
    if p == TAU:  # both answers are wrong at tau itself
        wrong_imprecise = (log_e_imprecise(s, n, TAU).max(axis=1) >= np.log(1 / ALPHA)).mean()
        assert wrong_imprecise <= ALPHA
        assert (wilson_precise | wilson_imprecise).any(axis=1).mean() > 5 * ALPHA
    else:
        assert wilson_precise.any(axis=1).mean() > 2 * wrong_precise


def test_the_confidence_sequence_covers_at_every_image_and_decides_clear_streams():
    s, n = streams(TAU, 500, 300, seed=2)
    lower, upper = confidence_sequence(s, n, ALPHA)
    assert ((lower > TAU) | (upper < TAU)).any(axis=1).mean() <= ALPHA
    assert np.all(lower <= s / n) and np.all(s / n <= upper)
    lower, upper = confidence_sequence(np.array([0, 100]), np.array([0, 100]), ALPHA)
    assert (lower[0], upper[0]) == (0.0, 1.0) and upper[1] == 1.0 and 0.9 < lower[1] < 0.95
    # all 100 images inside: strong evidence for "precise", none for "imprecise"
    assert log_e_precise(100, 100, TAU) > np.log(1000) and log_e_imprecise(100, 100, TAU) < 0
    assert log_e_precise(0, 0, TAU) == pytest.approx(0.0)


def test_the_map_rules_reject_as_stated():
    """e-BH: the largest k with e_(k) >= K / (alpha k); Holm: step down on 1/e;
    Bonferroni: e >= K / alpha."""
    e = np.log([400.0, 150.0, 40.0, 30.0, 1.0])
    assert rejections(e, ALPHA, "ebh").tolist() == [True, True, True, True, False]
    assert rejections(e, ALPHA, "holm").tolist() == [True, True, False, False, False]
    assert rejections(e, ALPHA, "bonferroni").tolist() == [True, True, False, False, False]
    e = np.log([400.0, 90.0, 1.0, 1.0, 1.0])
    assert rejections(e, ALPHA, "holm").sum() == 2 and rejections(e, ALPHA, "bonferroni").sum() == 1
