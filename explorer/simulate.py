"""``explorer simulate SYSTEM``: the closed loop with perfect perception, as a picture.

Runs f(x, g(m*(x))) from a few initial states of the system's initial set (its corners,
its centre and seeded random draws) and plots y and theta over time with the unsafe bounds.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import STATE_NAMES, System


def initial_states(system: System, count: int, seed: int) -> np.ndarray:
    """The four (y, theta) corners of the initial set, then seeded uniform draws."""
    if count < 1:
        raise ExplorerError(f"--initial must be at least 1, got {count}")
    box = system.initial_set
    corners = [
        [box["x"][0], y, theta]
        for y in (box["y"][0], box["y"][1])
        for theta in (box["theta"][0], box["theta"][1])
    ]
    rng = np.random.default_rng(seed)
    draws = np.column_stack([rng.uniform(*box[s], size=max(count - 4, 0)) for s in STATE_NAMES])
    return np.vstack([np.array(corners[:count]), draws])[:count]


def plot_trajectories(system: System, trajectories: np.ndarray, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = system.constants["dT"]
    t = np.arange(trajectories.shape[1]) * dt
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for axis, (name, column, scale, unit) in zip(
        axes, (("y", 1, 1.0, "m"), ("theta", 2, 180 / np.pi, "deg"))
    ):
        for trajectory in trajectories:
            axis.plot(t, trajectory[:, column] * scale, lw=1.2)
        for bound in system.unsafe:
            if bound.variable == name:
                for sign in (-1, 1):
                    axis.axhline(sign * bound.limit * scale, color="crimson", ls="--", lw=1.5)
                axis.axhspan(bound.limit * scale, 1.3 * bound.limit * scale, color="crimson",
                             alpha=0.12)
                axis.axhspan(-1.3 * bound.limit * scale, -bound.limit * scale, color="crimson",
                             alpha=0.12, label="unsafe")
                axis.legend(loc="upper right")
        axis.set_ylabel(f"{name} ({unit})")
        axis.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"{system.title}\nclosed loop with perfect perception", fontsize=10)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Atomic write: a reader never sees half a PNG.
    handle, tmp = tempfile.mkstemp(dir=out.parent, suffix=".png.tmp")
    os.close(handle)
    try:
        fig.savefig(tmp, dpi=120, format="png")
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; the picture is for everyone
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
