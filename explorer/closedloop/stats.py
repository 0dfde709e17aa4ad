"""Monte Carlo rates with Wilson score intervals."""

from __future__ import annotations

from typing import Any

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % by default).

    Chosen over the normal approximation because it stays inside [0, 1] and is not
    degenerate at k = 0 or k = n, which is where safety rates usually are.
    """
    if n <= 0:
        raise ValueError("an interval needs at least one trial")
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} is not between 0 and n = {n}")
    lo, hi = wilson_interval(np.asarray(k), np.asarray(n), z)
    return float(lo), float(hi)


def wilson_interval(k: np.ndarray, n: np.ndarray, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """:func:`wilson` for arrays of counts k <= n (n >= 1), element by element."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # clamp the rounding at the ends (the interval always contains p)
    return (np.maximum(0.0, np.minimum(p, centre - half)),
            np.minimum(1.0, np.maximum(p, centre + half)))


def rate(k: int, n: int) -> dict[str, Any]:
    """``{"k", "n", "rate", "ci95"}`` (rate and interval null when n = 0), rounded to 6
    digits for the JSON."""
    k, n = int(k), int(n)
    if n == 0:
        return {"k": 0, "n": 0, "rate": None, "ci95": None}
    lo, hi = wilson(k, n)
    return {"k": k, "n": n, "rate": round(k / n, 6), "ci95": [round(lo, 6), round(hi, 6)]}
