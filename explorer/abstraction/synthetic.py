"""Synthetic samples with a known affine perception error, for tests, benchmarks and demos.

z = A z* + b + noise with z* = m*(x) for states drawn uniformly over the system's domain
(x uniform over the system's x range). Noise is Gaussian with per-output standard
deviations. The table has the columns of ``explorer.samples`` and cell keys of the given
partition (or of the system's finest default partition).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from explorer.partition import Partition, uniform_grid
from explorer.samples import Samples
from explorer.systems import get_system


def synthetic_samples(
    system_name: str,
    n: int,
    *,
    A: npt.ArrayLike = ((1.0, 0.0), (0.0, 1.0)),
    b: npt.ArrayLike = (0.0, 0.0),
    noise: Sequence[float] = (0.01, 0.01),
    split: str = "train",
    envs: Sequence[str] = ("synthetic",),
    partition: Partition | None = None,
    seed: int = 0,
) -> Samples:
    """``n`` samples of ``z = A m*(x) + b + N(0, diag(noise)^2)``, uniform over the domain."""
    system = get_system(system_name)
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    x = rng.uniform(*system.x_range, n)
    y = rng.uniform(ylo, yhi, n)
    theta = rng.uniform(tlo, thi, n)
    states = np.stack([x, y, theta], axis=1)
    zstar = system.ground_truth(states).reshape(-1, 2)
    A = np.asarray(A, float).reshape(2, 2)
    z = zstar @ A.T + np.asarray(b, float) + rng.standard_normal((n, 2)) * np.asarray(noise)
    part = partition or uniform_grid(system.domain, system.partitions[-1])
    where = part.locate(y, theta)
    cell = np.array([part.cells[k].key for k in where])
    env = np.asarray(envs)[rng.integers(0, len(envs), n)]
    return Samples.from_columns(
        split=split, cell=cell, x=x, y=y, theta=theta, env=env,
        d_true=zstar[:, 0], psi_true=zstar[:, 1], d=z[:, 0], psi=z[:, 1],
        seed=np.arange(n, dtype=np.int64),
    )
