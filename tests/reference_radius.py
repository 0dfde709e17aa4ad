"""An independent brute-force radius of a cell, for the tests: the paper's equations by hand.

Nothing here comes from ``explorer.abstraction`` or ``explorer.systems``: the controller,
dynamics, ground truth and tracking errors are the longhand equations of
``tests/test_systems.py`` (``GEM``, ``AG``, ``gem_by_hand``, ``agbot_by_hand``), written once
more over numpy arrays, and the percept domain is the paper's box |d| <= 5, |psi| <= pi/2.

``reference_radius`` searches a dense grid: states on a grid over the cell, offsets from the
centre A m*(x) + b along many directions of the norm's unit sphere, and, along each ray, the
first radius where the one-step invariant V(m*(next)) <= V(m*(now)) breaks (found on a radial
grid, then bisected). Every radius it returns is the distance of a percept that really
breaks the invariant (or the distance to the percept domain's edge), so it is an upper bound
on the true radius r*; a certified radius must never lie above it.
"""

from __future__ import annotations

import math

import numpy as np
from test_systems import AG, GEM

PERCEPT_BOX = ((-5.0, 5.0), (-math.pi / 2, math.pi / 2))
"""The paper's percept domain Z (d, psi), written out again."""


def ground_truth(y, theta):
    """m*(x) on a straight lane or row: d = -y, psi = -theta."""
    return -np.asarray(y), -np.asarray(theta)


def tracking_error(system: str, invariant: str, d, psi):
    """V1 = |psi + atan(K d / v)|, V2 = |d|, V3 = ||(d, psi)||_2 (paper Table 1)."""
    k = GEM if system == "gem" else AG
    if invariant == "V1":
        return np.abs(psi + np.arctan(k["K"] * d / k["v"]))
    if invariant == "V2":
        return np.abs(d)
    if invariant == "V3":
        return np.hypot(d, psi)
    raise ValueError(invariant)


def step(system: str, y, theta, d, psi):
    """(y, theta) after one step with percept (d, psi): gem_by_hand / agbot_by_hand, vectorised."""
    if system == "gem":
        raw = psi + np.arctan(GEM["K"] * d / GEM["v"])
        delta = np.clip(raw, -GEM["dmax"], GEM["dmax"])
        return (y + GEM["v"] * np.sin(theta + delta) * GEM["dT"],
                theta + GEM["v"] * np.sin(delta) / GEM["L"] * GEM["dT"])
    raw = psi + np.arctan(AG["K"] * d / AG["v"])
    limit = AG["wmax"] * AG["dT"]
    omega = np.where(raw >= limit, AG["wmax"], np.where(raw <= -limit, -AG["wmax"], raw / AG["dT"]))
    return y + AG["v"] * np.sin(theta) * AG["dT"], theta + omega * AG["dT"]


def margin(system: str, invariant: str, y, theta, d, psi):
    """V(m*(now)) - V(m*(next)): negative where the invariant breaks."""
    ny, nt = step(system, y, theta, d, psi)
    return (tracking_error(system, invariant, *ground_truth(y, theta))
            - tracking_error(system, invariant, *ground_truth(ny, nt)))


def unit_directions(norm: str, count: int) -> np.ndarray:
    """``count`` directions (count, 2) of norm 1 in l1, l2 or linf."""
    angle = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    u = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    length = {"l2": np.hypot(u[:, 0], u[:, 1]), "l1": np.abs(u).sum(axis=1),
              "linf": np.abs(u).max(axis=1)}[norm]
    return u / length[:, None]


def centres(bounds, A, b, y, theta):
    d, psi = ground_truth(y, theta)
    A, b = np.asarray(A, float), np.asarray(b, float)
    return A[0, 0] * d + A[0, 1] * psi + b[0], A[1, 0] * d + A[1, 1] * psi + b[1]


def domain_cap(bounds, A, b) -> float:
    """Distance from the centre to the edge of Z, smallest over the cell (its corners: the
    centre is affine in the state), the same in every norm (faces are axis-aligned)."""
    y = np.array([bounds["y"][0], bounds["y"][0], bounds["y"][1], bounds["y"][1]])
    theta = np.array([bounds["theta"][0], bounds["theta"][1]] * 2)
    cd, cp = centres(bounds, A, b, y, theta)
    (dlo, dhi), (plo, phi) = PERCEPT_BOX
    return float(min((cd - dlo).min(), (dhi - cd).min(), (cp - plo).min(), (phi - cp).min()))


def reference_radius(system: str, invariant: str, norm: str, bounds, A, b, *,
                     states: int = 25, directions: int = 120, steps: int = 80) -> float:
    """The smallest distance from the centre, over a dense grid, of a percept that breaks the
    invariant at a state of the cell (capped at the distance to the edge of Z)."""
    cap = domain_cap(bounds, A, b)
    ys, ts = np.meshgrid(np.linspace(*bounds["y"], states), np.linspace(*bounds["theta"], states),
                         indexing="ij")
    y, theta = ys.reshape(-1, 1), ts.reshape(-1, 1)
    cd, cp = centres(bounds, A, b, y, theta)
    u = unit_directions(norm, directions)
    radii = np.linspace(0.0, cap, steps + 1)[1:]
    # first radial grid point where the invariant breaks, per (state, direction)
    high = np.full((y.shape[0], directions), np.inf)
    for r in radii:
        m = margin(system, invariant, y, theta, cd + r * u[:, 0], cp + r * u[:, 1])
        high[(m < 0) & np.isinf(high)] = r
    found = np.isfinite(high)
    if not found.any():
        return cap
    # bisect every ray whose bracket (one radial step below its first break) may hold the least
    low = high - (radii[1] - radii[0])
    i, j = np.nonzero(found & (low < high[found].min()))
    lo, hi = low[i, j], high[i, j]
    yy, tt, dd, pp = y[i, 0], theta[i, 0], cd[i, 0], cp[i, 0]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        bad = margin(system, invariant, yy, tt, dd + mid * u[j, 0], pp + mid * u[j, 1]) < 0
        hi = np.where(bad, mid, hi)
        lo = np.where(bad, lo, mid)
    return float(min(cap, hi.min()))
