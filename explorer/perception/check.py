"""A model's first test before a long run: a handful of rendered images, outputs validated.

``check_model`` renders ``count`` camera images at states spread over the system's domain
(its centre and towards its corners, in the first environment, fixed seeds), calls the
model once on them, and raises one clear ``ExplorerError`` when

* it raises, or needs another image size (its own error, named);
* its output is not (N, 2) float (``models.as_percepts``);
* every percept is NaN ("no percept" on every image);
* its percepts are in other units: |psi| beyond pi/2 (degrees?) or |d| beyond
  ``D_FACTOR`` times the largest |d*| of the domain (centimetres? millimetres?).

Ground-truth percepts of the check states are m*(x) (``System.ground_truth``), so the
report also says how far the model is from them; that is information, not a failure.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from explorer.errors import ExplorerError

D_FACTOR = 10.0  # |d| beyond this many times the domain's largest |d*| is other units
PSI_LIMIT = math.pi / 2  # a heading percept beyond 90 degrees is not radians of this task


def check_states(system: Any, count: int) -> np.ndarray:
    """``count`` states (x, y, theta): the domain's centre, then towards its corners."""
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    x = 0.5 * (system.x_range[0] + system.x_range[1])
    corners = [(0.0, 0.0), (0.8, 0.8), (-0.8, -0.8), (0.8, -0.8), (-0.8, 0.8),
               (0.4, 0.0), (0.0, 0.4), (-0.4, 0.0)]
    yc, tc = 0.5 * (ylo + yhi), 0.5 * (tlo + thi)
    rows = [(x, yc + a * 0.5 * (yhi - ylo), tc + b * 0.5 * (thi - tlo))
            for a, b in (corners * (count // len(corners) + 1))[:count]]
    return np.asarray(rows, dtype=float)


def check_model(model: Any, system_name: str, *, image_size: tuple[int, int] | None = None,
                count: int = 6) -> dict[str, Any]:
    """Run ``model`` (``models.PerceptionModel``) on ``count`` images of the system's scene
    (``system_name``: a ``--system`` spec); raise on a broken model, else return what was
    seen (percepts, ground truth, flagged count)."""
    from explorer.perception.models import as_percepts
    from explorer.scene import load_scene
    from explorer.systems import get_system

    system = get_system(system_name)
    scene = load_scene(system.scene, image_size)
    env = scene.space.labels()[0]  # one world: building each would cost seconds
    states = check_states(system, count)
    images = np.stack([scene.render(tuple(s), env, 7 + k) for k, s in enumerate(states)])
    shape = getattr(model, "image_shape", None)
    if shape is not None and tuple(shape) != images.shape[1:]:
        raise ExplorerError(
            f"{model.name} takes {shape[1]}x{shape[0]} images but the scene renders "
            f"{images.shape[2]}x{images.shape[1]} (--image-size of the data)"
        )
    z, flags = as_percepts(model.perceive(images), count, model.name)
    ok = np.isfinite(z).all(axis=1)
    where = f"{model.name} on {count} check images of {system_name}"
    if not ok.any():
        raise ExplorerError(f"{where}: every percept is NaN (no percept on any image): "
                            "wrong input size, normalisation or layout, or a CNN trained "
                            "too briefly?")
    truth = system.ground_truth(states)
    (ylo, yhi), (tlo, thi) = system.domain["y"], system.domain["theta"]
    x = 0.5 * (system.x_range[0] + system.x_range[1])
    corners = np.array([(x, y, t) for y in (ylo, yhi) for t in (tlo, thi)])
    d_limit = D_FACTOR * float(np.abs(system.ground_truth(corners)[:, 0]).max())
    d_max, psi_max = np.abs(z[ok, 0]).max(), np.abs(z[ok, 1]).max()
    if psi_max > PSI_LIMIT:
        raise ExplorerError(f"{where}: |psi| reaches {psi_max:.3g}, beyond pi/2: psi must be "
                            "in radians (degrees?)")
    if d_max > d_limit:
        raise ExplorerError(f"{where}: |d| reaches {d_max:.3g}, beyond {d_limit:.3g} m "
                            f"({D_FACTOR:g}x the domain's largest |d*|): d must be in metres")
    error = np.abs(z[ok] - truth[ok]).mean(axis=0)
    return {"n": count, "flagged": int((~ok).sum()), "percepts": z, "ground_truth": truth,
            "flags": flags, "mean_abs_error": {"d": float(error[0]), "psi": float(error[1])}}
