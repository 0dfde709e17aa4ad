"""A synthetic study: samples from a made-up perception and an abstraction built from them.

For tests, demos and the notebooks' fast path when no rendered dataset exists. Nothing
here is rigorous and the abstraction says so (``certificate.method = "synthetic"``):

* the "perception" is ``z = m*(x) + bias(x) + noise(env)`` with a smooth state-dependent
  bias and a noise level that grows with the environment's difficulty (more lanes, dawn);
* ``A_i, b_i`` are least squares of z on [z*, 1] over the cell's training samples;
* ``radius_estimate`` is the smallest distance from the ball's centre to a percept that
  breaks the one-step invariant, found by scanning rays from centres over a grid of states
  in the cell; ``radius`` is 90 % of it.

The document follows ``explorer.abstraction/1`` so every part of the UI can be exercised.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from explorer.abstraction.model import SCHEMA, NormName, in_balls, parse_norm, parse_radius
from explorer.abstraction.problem import PERCEPT_DOMAIN, unit_directions
from explorer.systems import get_system
from explorer.ui.model import SampleTable

NO_SCENE_ENV = "default"  # the one environment label of a system without a scene
_NOISE = {  # (sigma_d, sigma_psi) as fractions of the domain half-widths
    "2lane": 0.06,
    "4lane": 0.11,
    "6lane": 0.15,
    "baby": 0.06,
    "small": 0.08,
    "adult": 0.12,
    "early": 0.09,
    "late": 0.13,
}


def environments(system: str) -> list[str]:
    """Every environment label of ``system``'s scene (``scenes/<scene>.json``)."""
    scene = get_system(system).scene
    if scene is None:
        return [NO_SCENE_ENV]
    from explorer.scene import load_spec

    return load_spec(scene).space.labels()


def _noise_scale(env: str) -> float:
    values = dict(p.split("=", 1) for p in env.split(",") if "=" in p)
    scale = _NOISE.get(values.get("road", values.get("field", "")), 0.1)
    if values.get("light") == "dawn":
        scale *= 1.3
    return scale


def synthetic_perception(
    system: str, states: np.ndarray, envs: Sequence[str], rng: np.random.Generator
) -> np.ndarray:
    """Percepts (N, 2) of a made-up CNN at ``states`` (N, 3) in environments ``envs``."""
    sys_ = get_system(system)
    truth = sys_.ground_truth(states)
    (ylo, yhi), (tlo, thi) = sys_.domain["y"], sys_.domain["theta"]
    hy, ht = (yhi - ylo) / 2.0, (thi - tlo) / 2.0
    y, theta = states[:, 1] / hy, states[:, 2] / ht
    bias = np.column_stack(
        [
            hy * (0.10 * np.sin(2.0 * y) + 0.06 * theta - 0.03),
            ht * (0.12 * np.sin(1.5 * theta + 0.5 * y) + 0.02),
        ]
    )
    scale = np.array([_noise_scale(e) for e in envs])[:, None]
    noise = rng.standard_normal(states.shape[0:1] + (2,)) * scale * np.array([hy, ht])
    return truth + bias + noise


def synthetic_samples(
    system: str,
    shape: tuple[int, int],
    per_cell: int,
    *,
    split: str,
    envs: Sequence[str] | None = None,
    seed: int = 0,
) -> SampleTable:
    """``per_cell`` samples in every cell of a uniform ``shape`` grid over the domain."""
    sys_ = get_system(system)
    rng = np.random.default_rng(seed)
    envs = list(envs or environments(system))
    (ylo, yhi), (tlo, thi) = sys_.domain["y"], sys_.domain["theta"]
    ny, nt = shape
    i, j = np.meshgrid(np.arange(ny), np.arange(nt), indexing="ij")
    i, j = np.repeat(i.ravel(), per_cell), np.repeat(j.ravel(), per_cell)
    n = i.size
    y = ylo + (i + rng.uniform(size=n)) * (yhi - ylo) / ny
    theta = tlo + (j + rng.uniform(size=n)) * (thi - tlo) / nt
    x = rng.uniform(*sys_.x_range, size=n)
    env = np.array(envs)[rng.integers(len(envs), size=n)]
    states = np.column_stack([x, y, theta])
    z = synthetic_perception(system, states, env, rng)
    truth = sys_.ground_truth(states)
    return SampleTable(
        {
            "split": np.full(n, split),
            "cell": np.array([f"{a}_{b}" for a, b in zip(i, j)]),
            "x": x,
            "y": y,
            "theta": theta,
            "env": env.astype(str),
            "d_true": truth[:, 0],
            "psi_true": truth[:, 1],
            "d": z[:, 0],
            "psi": z[:, 1],
            "seed": np.arange(n, dtype=np.int64) + 1_000_000 * seed,
            "flag": np.zeros(n, dtype=np.int32),
        }
    )


def scan_radius(
    system: str,
    invariant: str,
    bounds: Mapping[str, Sequence[float]],
    A: np.ndarray,
    b: np.ndarray,
    norm: NormName = "l2",
    *,
    grid: int = 5,
    directions: int = 32,
    radii: np.ndarray | None = None,
) -> float:
    """Smallest distance from the ball centre to a percept breaking the invariant (scan).

    Returns ``inf`` when no scanned percept breaks it. Not rigorous: a grid of states, a
    finite set of directions and radii.
    """
    sys_ = get_system(system)
    ys = np.linspace(*bounds["y"], grid)
    ts = np.linspace(*bounds["theta"], grid)
    yy, tt = np.meshgrid(ys, ts, indexing="ij")
    states = np.column_stack([np.zeros(yy.size), yy.ravel(), tt.ravel()])
    centres = sys_.ground_truth(states) @ A.T + b
    radii = np.geomspace(1e-4, 1.0, 48) if radii is None else radii
    u = unit_directions(directions, norm)
    # (states, directions, radii)
    z = centres[:, None, None, :] + radii[None, None, :, None] * u[None, :, None, :]
    s = np.broadcast_to(states[:, None, None, :], z.shape[:3] + (3,))
    margin = sys_.invariant_margin(invariant, s.reshape(-1, 3), z.reshape(-1, 2))
    broken = (margin < 0).reshape(z.shape[:3])
    # An in-cell state whose centre percept itself breaks the invariant: radius 0.
    if (sys_.invariant_margin(invariant, states, centres) < 0).any():
        return 0.0
    hit = broken.any(axis=(0, 1))
    if not hit.any():
        return math.inf
    return float(radii[np.argmax(hit)])


def synthetic_abstraction(
    system: str,
    shape: tuple[int, int],
    train: SampleTable,
    test_sets: Mapping[str, SampleTable],
    *,
    invariant: str | None = None,
    norm: str = "l2",
) -> dict[str, Any]:
    """An ``explorer.abstraction/1`` document built from synthetic samples."""
    sys_ = get_system(system)
    invariant = invariant or sys_.default_invariant
    norm = parse_norm(norm)
    (ylo, yhi), (tlo, thi) = sys_.domain["y"], sys_.domain["theta"]
    ny, nt = shape
    y_edges = np.linspace(ylo, yhi, ny + 1)
    t_edges = np.linspace(tlo, thi, nt + 1)

    def cell_rows(table: SampleTable, i: int, j: int) -> np.ndarray:
        y, t = table["y"], table["theta"]
        iy = np.clip(np.searchsorted(y_edges, y, side="right") - 1, 0, ny - 1)
        it = np.clip(np.searchsorted(t_edges, t, side="right") - 1, 0, nt - 1)
        return np.flatnonzero((iy == i) & (it == j))

    cells = []
    for i in range(ny):
        for j in range(nt):
            bounds = {
                "y": [float(y_edges[i]), float(y_edges[i + 1])],
                "theta": [float(t_edges[j]), float(t_edges[j + 1])],
            }
            rows = cell_rows(train, i, j)
            truth, z = train.truths(rows, sys_), train.percepts(rows)
            design = np.column_stack([truth, np.ones(len(rows))])
            coef, *_ = np.linalg.lstsq(design, z, rcond=None)
            A, b = coef[:2].T, coef[2]
            fitted = design @ coef
            ss_res = ((z - fitted) ** 2).sum(axis=0)
            ss_tot = ((z - z.mean(axis=0)) ** 2).sum(axis=0)
            r2 = [float(1 - r / t) if t > 0 else None for r, t in zip(ss_res, ss_tot)]
            estimate = scan_radius(system, invariant, bounds, A, b, norm)
            radius: float | str | None
            if estimate == math.inf:
                radius = "inf"
            elif estimate <= 0:
                radius = None
            else:
                radius = 0.9 * estimate
            precision = {}
            for name, table in test_sets.items():
                trows = cell_rows(table, i, j)
                r = parse_radius(radius)
                centre = table.truths(trows, sys_) @ A.T + b
                inside = in_balls(centre, table.percepts(trows), np.nan if r is None else r,
                                  norm, PERCEPT_DOMAIN)
                precision[name] = {
                    "value": float(inside.mean()) if len(trows) else None,
                    "n": len(trows),
                }
            cells.append(
                {
                    "index": [i, j],
                    "bounds": bounds,
                    "A": A.tolist(),
                    "b": b.tolist(),
                    "n_train": len(rows),
                    "r2": r2,
                    "radius": radius,
                    "radius_estimate": "inf" if estimate == math.inf else float(estimate),
                    "branches": {br: {"status": "synthetic scan"} for br in sys_.branches},
                    "certificate": {
                        "method": "synthetic",
                        "rigorous": False,
                        "note": "90 % of a sampled radius; not a proof",
                    },
                    "precision": precision,
                    "cbmc": {"result": "not run", "seconds": None, "counterexample": None},
                }
            )
    return {
        "schema": SCHEMA,
        "system": system,
        "constants": dict(sys_.constants),
        "invariant": invariant,
        "norm": norm,
        "partition": {
            "axes": ["y", "theta"],
            "domain": {k: list(v) for k, v in sys_.domain.items()},
            "shape": [ny, nt],
            "name": f"{ny}x{nt}",
        },
        "cells": cells,
        "synthetic": True,
    }


def synthetic_study(
    system: str = "gem",
    shape: tuple[int, int] | str = (8, 5),
    *,
    per_cell_train: int = 60,
    per_cell_test: int = 40,
    invariant: str | None = None,
    norm: str = "l2",
    seed: int = 0,
) -> tuple[dict[str, Any], SampleTable, dict[str, SampleTable]]:
    """(abstraction document, training samples, test sets by name) for ``system``.

    The test sets are the system's (``System.test_sets``): GEM has two like the paper,
    ``all_roads`` (the training distribution) and ``two_lane``; AgBot has ``all_fields``.
    """
    if isinstance(shape, str):
        from explorer.partition import parse_shape

        shape = parse_shape(shape)
    train = synthetic_samples(system, shape, per_cell_train, split="train", seed=seed)
    tests = {}
    for k, (name, restriction) in enumerate(get_system(system).test_sets.items()):
        envs = [e for e in environments(system) if restriction is None or restriction in e]
        tests[name] = synthetic_samples(
            system, shape, per_cell_test, split="test", envs=envs, seed=seed + 1 + k
        )
    doc = synthetic_abstraction(system, shape, train, tests, invariant=invariant, norm=norm)
    return doc, train, tests
