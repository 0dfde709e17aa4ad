"""The training pairs of a samples table that the regression may use."""

from __future__ import annotations

from typing import Any

from explorer.errors import ExplorerError


def training_pairs(samples: Any) -> tuple[Any, Any, Any, dict[str, int]]:
    """(states, z*, z, excluded counts) of the usable training rows."""
    import numpy as np

    train = samples.select(split="train")
    z = train.percepts()
    usable = np.all(np.isfinite(z), axis=1) & (train.flag == 0)
    excluded = {"no_percept": int((~np.all(np.isfinite(z), axis=1)).sum()),
                "flagged": int((train.flag != 0).sum())}
    if not usable.any():
        if len(train) == 0:
            raise ExplorerError("the samples hold no training rows (split train)")
        raise ExplorerError("no training row has a percept: run `explorer perceive` first")
    return train.states()[usable], train.ground_truth()[usable], z[usable], excluded

