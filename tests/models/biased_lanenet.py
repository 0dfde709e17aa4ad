"""A deliberately biased perception adapter (``--model tests/models/biased_lanenet.py:make``):
the shipped CNN's percepts with a gain error and an offset, as a miscalibrated network would
report them."""

from __future__ import annotations

import numpy as np

GAIN = np.array([1.2, 0.8])  # on d and psi
BIAS = np.array([0.15, 0.03])  # d (m), psi (rad)


def make(system: str):
    from explorer.perception.models import load_model

    shipped = load_model(system)

    def perceive(images: np.ndarray):
        z, flags = shipped.perceive(images)
        return z * GAIN + BIAS, flags

    return perceive
