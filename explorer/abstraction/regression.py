"""Algorithm 1's LinearRegression: the affine centre z ~ A z* + b of one cell.

Ordinary least squares of the percepts z = (d, psi) on the ground truths z* = (d*, psi*) with an
intercept (one regression per output, sharing the design matrix [d*, psi*, 1]). Diagnostics:
the number of samples, R^2 per output and the residual standard deviation per output
(``sqrt(SS_res / (n - 3))``, three parameters per output).

A cell with fewer than ``MIN_SAMPLES`` usable pairs, or whose ground truths do not span two
dimensions (all samples on one line: A is not identifiable), gets no abstraction; the result
says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

MIN_SAMPLES = 10
"""Fewest (z*, z) pairs a cell needs for a regression (3 parameters per output, plus slack
for a usable residual estimate). The paper collected at least 300 per cell; ``--min-samples``
raises this floor."""


@dataclass
class Regression:
    """The fitted centre of one cell, or why there is none.

    Attributes:
        n: usable pairs. A: (2, 2) or None; b: (2,) or None.
        r2: [R^2 of d, R^2 of psi] (an entry is None where the output does not vary).
        residual_std: [std of d residuals, std of psi residuals].
        reason: None when fitted, else a sentence for the user.
    """

    n: int
    A: np.ndarray | None
    b: np.ndarray | None
    r2: list[float | None] | None
    residual_std: list[float] | None
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.reason is None

    def to_json(self) -> dict[str, Any]:
        return {
            "n_train": int(self.n),
            "A": None if self.A is None else self.A.tolist(),
            "b": None if self.b is None else self.b.tolist(),
            "r2": self.r2,
            "residual_std": self.residual_std,
        }


def _sum(values: np.ndarray) -> float:
    """Correctly rounded sum (``math.fsum``): independent of the order, the SIMD path and
    the memory alignment that numpy and BLAS reductions depend on."""
    return math.fsum(values.tolist())


def _centred_least_squares(
    zstar: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares A (2, 2) and b (2,) of z ~ A z* + b, and the mean of z (2,) it
    centred with; bit-reproducible.

    LAPACK's lstsq gives last-bit differences between processes (BLAS kernels pick their path
    by memory alignment and thread count: a Dask worker and a local worker disagreed), and
    the certified radius inherits them. Centring the data makes the intercept separate and
    the 2 x 2 normal equations well conditioned; every sum is ``math.fsum`` and the 2 x 2
    system is solved in closed form, so the result depends only on the data.
    """
    n = len(zstar)
    mean_star = np.array([_sum(zstar[:, k]) / n for k in range(2)])
    mean_z = np.array([_sum(z[:, k]) / n for k in range(2)])
    x, y = zstar - mean_star, z - mean_z
    gxx, gxy, gyy = _sum(x[:, 0] * x[:, 0]), _sum(x[:, 0] * x[:, 1]), _sum(x[:, 1] * x[:, 1])
    det = gxx * gyy - gxy * gxy
    A = np.empty((2, 2))
    for k in range(2):  # output k: d, then psi
        c0, c1 = _sum(x[:, 0] * y[:, k]), _sum(x[:, 1] * y[:, k])
        A[k] = ((gyy * c0 - gxy * c1) / det, (gxx * c1 - gxy * c0) / det)
    b = mean_z - (A[:, 0] * mean_star[0] + A[:, 1] * mean_star[1])
    return A, b, mean_z


def fit_affine(
    zstar: npt.ArrayLike, z: npt.ArrayLike, *, min_samples: int = MIN_SAMPLES
) -> Regression:
    """Least squares z = A z* + b over pairs (rows with NaN or inf are left out).

    Args:
        zstar: (n, 2) ground-truth percepts. z: (n, 2) perceived percepts.
        min_samples: fewest usable pairs (at least 3).
    """
    zstar = np.asarray(zstar, float).reshape(-1, 2)
    z = np.asarray(z, float).reshape(-1, 2)
    if zstar.shape != z.shape:
        raise ValueError(f"z* and z differ in shape: {zstar.shape} vs {z.shape}")
    usable = np.all(np.isfinite(zstar), axis=1) & np.all(np.isfinite(z), axis=1)
    zstar, z = zstar[usable], z[usable]
    n = int(zstar.shape[0])
    floor = max(3, int(min_samples))
    if n < floor:
        return Regression(n, None, None, None, None,
                          f"too few samples: {n} usable (z*, z) pairs, at least {floor} needed")
    design = np.column_stack([zstar, np.ones(n)])
    # Rank on a scaled copy, so metres and radians weigh alike.
    scale = np.maximum(np.abs(design).max(axis=0), 1e-300)
    rank = np.linalg.matrix_rank(design / scale, tol=1e-10)
    if rank < 3:
        return Regression(n, None, None, None, None,
                          "ground truths of the cell do not span two dimensions "
                          f"(rank {rank} < 3): A and b cannot be identified")
    A, b, z_mean = _centred_least_squares(zstar, z)
    # Residuals elementwise and sums correctly rounded: the same bits in any process.
    residual = z - (zstar[:, 0:1] * A[:, 0] + zstar[:, 1:2] * A[:, 1] + b)
    ss_res = [_sum(residual[:, k] ** 2) for k in range(2)]
    ss_tot = [_sum((z[:, k] - z_mean[k]) ** 2) for k in range(2)]
    r2: list[float | None] = [
        (float(1.0 - ss_res[k] / ss_tot[k]) if ss_tot[k] > 0 else None) for k in range(2)
    ]
    dof = max(n - 3, 1)
    std = [float(math.sqrt(ss_res[k] / dof)) for k in range(2)]
    return Regression(n, A, b, r2, std)
