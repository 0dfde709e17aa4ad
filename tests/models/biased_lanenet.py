"""A deliberately biased perception adapter (``--model tests/models/biased_lanenet.py:make``):
the shipped CNN's percepts plus a fixed offset, as a drifting network would report them."""

from __future__ import annotations

import numpy as np

BIAS = np.array([0.15, 0.03])  # d (m), psi (rad)


def make(system: str):
    from explorer.perception.models import load_model

    shipped = load_model(system)

    def perceive(images: np.ndarray):
        z, flags = shipped.perceive(images)
        return z + BIAS, flags

    return perceive
