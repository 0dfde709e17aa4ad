"""Training targets computed from a sample's record and the scene's geometry.

* Lane-marking masks (GEM): the road's painted lines (positions from the scene's lane
  layout, 0.2 m wide, solid edges, dashed separators) are projected into the sample's
  camera and rasterised (``lane_geometry.marking_mask``). This uses the scene
  *specification* (where the paint is), not the renderer: the CNN still has to find the
  markings in the rendered RGB.
* Regression targets (AgBot): the ground truth m*(x) = (d*, psi*) of the sample's state.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from explorer.perception.lane_geometry import MarkingLine, marking_mask


def road_markings(world: Mapping[str, Any]) -> list[MarkingLine]:
    """The painted lines of a road world configuration (``SceneSpec.world_config(env)``)."""
    from explorer.scene import lane_boundaries, marking_kinds

    mark = world["marking"]
    extent = (float(world["length"][0]), float(world["length"][1]))
    lines = []
    for y, kind in zip(lane_boundaries(world), marking_kinds(world)):
        if kind == "dashed":
            lines.append(
                MarkingLine(
                    float(y),
                    float(mark["width"]),
                    float(mark["dash"]),
                    float(mark["gap"]),
                    float(mark.get("phase", 0.0)),
                    extent,
                )
            )
        else:
            lines.append(MarkingLine(float(y), float(mark["width"]), x_extent=extent))
    return lines


def lane_masks(
    scene: Any,
    states: np.ndarray,
    envs: np.ndarray,
    shape: tuple[int, int],
    *,
    top: int = 0,
    far: float = 60.0,
    supersample: int = 4,
) -> np.ndarray:
    """``(N, h, w)`` uint8 marking masks at the network's input ``shape = (h, w)`` (camera
    rows ``top`` and below, resized).

    Args:
        scene: an ``explorer.scene.Scene`` of the GEM (its camera and world configurations).
        states: ``(N, 3)`` [x, y, theta]; envs: ``(N,)`` environment labels.
    """
    out = np.zeros((len(states),) + tuple(shape), dtype=np.uint8)
    cache: dict[str, list[MarkingLine]] = {}
    for k, (state, env) in enumerate(zip(np.asarray(states, float), np.asarray(envs).tolist())):
        lines = cache.get(env)
        if lines is None:
            lines = cache[env] = road_markings(scene.spec.world_config(env))
        camera = scene.camera(scene.render_state(state), env)
        out[k] = marking_mask(camera, lines, far=far, shape=shape, top=top, supersample=supersample)
    return out
