"""Closed-loop simulation: the real loop and the abstraction's loops, Monte Carlo rates.

    >>> from explorer.closedloop import LoopConfig, run_loops
    >>> summary = run_loops("abstraction.json", LoopConfig(steps=30), "loop/")

Parts (one job each):
    ``balls``         the abstraction's ball per state; percepts of the abstract modes
    ``abstract``      the abstract loop (perfect, random, adversarial)
    ``real``          the real loop: render -> CNN -> controller -> dynamics, batched jobs
    ``starts``        seeded initial states per cell
    ``stats``         Wilson intervals
    ``summary``       per-trajectory measures, rates per cell and environment
    ``trajectories``  the ``Trajectories`` record and ``trajectories.npz``
    ``runner``        ``run_loops``: all of it into a folder; ``cli``: ``explorer loop``

Its pictures (safety heatmaps, trajectory plots) are ``explorer.report.loop_figures``.

Importing this package imports neither torch nor pybullet; the real loop does.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Balls": "explorer.closedloop.balls",
    "abstract_loop": "explorer.closedloop.abstract",
    "real_loop": "explorer.closedloop.real",
    "Trajectories": "explorer.closedloop.trajectories",
    "read_trajectories": "explorer.closedloop.trajectories",
    "write_trajectories": "explorer.closedloop.trajectories",
    "wilson": "explorer.closedloop.stats",
    "LoopConfig": "explorer.closedloop.runner",
    "run_loops": "explorer.closedloop.runner",
    "MODES": "explorer.closedloop.runner",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'explorer.closedloop' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
