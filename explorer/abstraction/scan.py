"""Ray scans for unsafe percepts: cheap numpy upper bounds on r*, and the brute force the
tests compare against.

Along a ray w = r u (||u|| = 1) from the centre at a state x, the first radius at which the
invariant breaks is bracketed on a grid of radii and then bisected. The unsafe end of the
bracket is a percept evaluated unsafe, so every value returned is an *upper* bound on r*
(as far as floating-point evaluation of the margin can tell): a grid can only miss the
nearest unsafe percept, never invent a nearer one.

``ray_scan`` is the quick version used to seed Ipopt's starts; ``brute_force_radius`` is the
dense version with local refinement used by the tests as the reference minimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from explorer.abstraction.problem import CellProblem, norm_of, unit_directions


@dataclass
class ScanResult:
    """Nearest unsafe percepts found along rays.

    Attributes:
        radius: the smallest distance found (inf if no ray met an unsafe percept).
        y, theta, direction: arrays over rays that met one, sorted by distance.
        distance: (K,) the distances; percepts: (K, 2) the unsafe percepts.
    """

    radius: float
    y: np.ndarray
    theta: np.ndarray
    distance: np.ndarray
    percepts: np.ndarray


def first_unsafe_radius(
    problem: CellProblem,
    y: np.ndarray,
    theta: np.ndarray,
    directions: np.ndarray,
    r_max: float,
    *,
    coarse: int = 48,
    bisect: int = 30,
) -> np.ndarray:
    """For each ray (y[k], theta[k], directions[k]) the first unsafe radius (inf if none).

    The radius grid is geometric from ``r_max * 1e-4`` to ``r_max`` plus 0, so small radii
    near the origin of V are resolved too. The value returned is on the unsafe side.
    """
    y, theta = np.asarray(y, float), np.asarray(theta, float)
    n = y.shape[0]
    radii = np.concatenate([[0.0], r_max * np.geomspace(1e-4, 1.0, coarse)])
    ys = np.repeat(y, radii.size)
    ts = np.repeat(theta, radii.size)
    w = (directions[:, None, :] * radii[None, :, None]).reshape(-1, 2)
    unsafe = (problem.margin_w(ys, ts, w) < 0).reshape(n, radii.size)
    hit = unsafe.any(axis=1)
    first = np.argmax(unsafe, axis=1)
    out = np.full(n, np.inf)
    rows = np.flatnonzero(hit & (first > 0))
    zero = np.flatnonzero(hit & (first == 0))
    out[zero] = 0.0
    if rows.size:
        lo = radii[first[rows] - 1]
        hi = radii[first[rows]]
        for _ in range(bisect):
            mid = 0.5 * (lo + hi)
            bad = problem.margin_w(y[rows], theta[rows], directions[rows] * mid[:, None]) < 0
            hi = np.where(bad, mid, hi)
            lo = np.where(bad, lo, mid)
        out[rows] = hi
    return out


def ray_scan(
    problem: CellProblem,
    r_max: float,
    *,
    states: int = 5,
    directions: int = 24,
    coarse: int = 32,
    bisect: int = 24,
) -> ScanResult:
    """Rays from a ``states x states`` grid of the cell in ``directions`` directions."""
    ys, ts = problem.grid(states, states)
    u = unit_directions(directions, problem.norm, phase=0.5 * np.pi / directions)
    yy = np.repeat(ys, directions)
    tt = np.repeat(ts, directions)
    uu = np.tile(u, (ys.size, 1))
    r = first_unsafe_radius(problem, yy, tt, uu, r_max, coarse=coarse, bisect=bisect)
    found = np.isfinite(r)
    order = np.argsort(r[found])
    yy, tt, uu, r = yy[found][order], tt[found][order], uu[found][order], r[found][order]
    percepts = problem.centre(yy, tt) + uu * r[:, None]
    return ScanResult(float(r[0]) if r.size else np.inf, yy, tt, r, percepts)


def brute_force_radius(
    problem: CellProblem,
    r_max: float,
    *,
    states: int = 21,
    directions: int = 180,
    levels: int = 3,
    keep: int = 6,
) -> tuple[float, dict[str, float] | None]:
    """Dense-grid minimum distance to an unsafe percept, refined locally.

    A ``states x states`` grid over the cell (edges included) times ``directions`` rays;
    then, ``levels`` times, finer grids of states and directions around the ``keep`` best
    rays. Grids over-estimate the minimum (they may miss it, never undercut it); the local
    refinement brings the value down to within about the refinement's final spacing.

    Returns:
        (distance, unsafe point {"y", "theta", "d", "psi"}) or (inf, None).
    """
    (ylo, yhi), (tlo, thi) = problem.bounds["y"], problem.bounds["theta"]
    ys, ts = problem.grid(states, states)
    angles = 2.0 * np.pi * np.arange(directions) / directions
    yy = np.repeat(ys, directions)
    tt = np.repeat(ts, directions)
    aa = np.tile(angles, ys.size)
    best = _rays(problem, yy, tt, aa, r_max)
    dy, dt, da = (yhi - ylo) / (states - 1), (thi - tlo) / (states - 1), 2 * np.pi / directions
    for _ in range(levels):
        finite = np.isfinite(best[3])
        if not np.any(finite):
            break
        order = np.argsort(best[3][finite])[:keep]
        cy, ct, ca = best[0][finite][order], best[1][finite][order], best[2][finite][order]
        offsets = np.linspace(-1.0, 1.0, 7)
        oy, ot, oa = np.meshgrid(offsets, offsets, offsets, indexing="ij")
        ny = np.clip((cy[:, None] + dy * oy.ravel()[None, :]).ravel(), ylo, yhi)
        nt = np.clip((ct[:, None] + dt * ot.ravel()[None, :]).ravel(), tlo, thi)
        na = (ca[:, None] + da * oa.ravel()[None, :]).ravel()
        refined = _rays(problem, ny, nt, na, r_max)
        best = tuple(np.concatenate([b, r]) for b, r in zip(best, refined))
        dy, dt, da = dy / 4, dt / 4, da / 4
    r = best[3]
    if not np.any(np.isfinite(r)):
        return np.inf, None
    k = int(np.argmin(r))
    u = _direction(np.array([best[2][k]]), problem.norm)[0]
    z = problem.centre(best[0][k], best[1][k]) + u * r[k]
    return float(r[k]), {"y": float(best[0][k]), "theta": float(best[1][k]),
                         "d": float(z[0]), "psi": float(z[1])}


def _direction(angles: np.ndarray, norm) -> np.ndarray:
    u = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return u / norm_of(u, norm)[:, None]


def _rays(problem, y, theta, angles, r_max):
    u = _direction(angles, problem.norm)
    r = first_unsafe_radius(problem, y, theta, u, r_max, coarse=64, bisect=40)
    return y, theta, angles, r
