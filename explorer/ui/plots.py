"""Small static figures the notebooks show: image grids and closed-loop time series."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def image_grid(images: Mapping[str, np.ndarray], cols: int = 3, width: float = 3.4) -> Any:
    """A figure with one image per title (e.g. one per environment value)."""
    import matplotlib.pyplot as plt

    n = len(images)
    cols = max(1, min(cols, n))
    rows = math.ceil(n / cols)
    first = next(iter(images.values()))
    aspect = first.shape[0] / first.shape[1]
    with plt.ioff():
        fig = plt.figure(
            figsize=(width * cols, width * aspect * rows + 0.3 * rows), layout="constrained"
        )
    for k, (title, image) in enumerate(images.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.imshow(image)
        ax.set_title(title, fontsize=8)
        ax.set_axis_off()
    return fig


def closed_loop_figure(system: Any, trajectories: np.ndarray, title: str = "") -> Any:
    """y and theta over time of trajectories (N, T+1, 3), with the unsafe bounds."""
    import matplotlib.pyplot as plt

    dt = system.constants["dT"]
    t = np.arange(trajectories.shape[1]) * dt
    with plt.ioff():
        fig, axes = plt.subplots(1, 2, figsize=(9, 3), layout="constrained")
    for ax, (name, column, scale, unit) in zip(
        axes, (("y", 1, 1.0, "m"), ("theta", 2, 180 / math.pi, "deg"))
    ):
        for path in trajectories:
            ax.plot(t, path[:, column] * scale, lw=1)
        for bound in system.unsafe:
            if bound.variable == name:
                for sign in (-1, 1):
                    ax.axhline(sign * bound.limit * scale, color="crimson", ls="--", lw=1)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig
