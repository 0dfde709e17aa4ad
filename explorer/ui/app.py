"""The cell explorer that ``explorer view`` serves, built from an abstraction file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# Cells whose images are rendered ahead after a click ("Next cell", "Previous cell" and the
# heatmap neighbours): a first visit there costs no rendering.
PREFETCH_CELLS = 4


def build_explorer(abstraction_path: Path, tests: list[tuple[str, Path]], images: str = "scene",
                   system: str | None = None, *, envelope: Path | None = None,
                   corners: Path | None = None):
    """The CellExplorer ``explorer view`` serves (also used by tests).

    The system is the one the abstraction records (``system``, a ``--system`` spec, loads
    it from elsewhere); a system without a scene shows no camera images. ``envelope``,
    ``corners``: the folders of ``explorer envelope`` / ``explorer corners`` to show.
    """
    from explorer.abstraction.model import Abstraction
    from explorer.systems import system_for_document
    from explorer.ui.images import default_images
    from explorer.ui.model import recorded_samples
    from explorer.ui.panel import CellExplorer

    abstraction = Abstraction.load(abstraction_path)
    resolved = system_for_document(abstraction.data, system)
    train, recorded = recorded_samples(abstraction)
    test_sets = {name: path for name, path in tests} if tests else recorded
    if images == "none" or resolved.scene is None:
        source = False
    else:
        source = default_images(resolved.scene, prefer=images)
    perceive, label = None, "CNN in the loop"
    if resolved.scene is not None and resolved.perception is not None:
        perceive, label = perceive_in_loop(resolved.name, scene=resolved.scene)
    return CellExplorer(
        abstraction, test_sets, train=train, system=resolved, images=source,
        trajectory_mode="background", perceive=perceive, perceive_label=label,
        prefetch=PREFETCH_CELLS, envelope=envelope, corners=corners,
    )


def perceive_in_loop(
    system: str, *, scene: str | None = None, env: str | None = None,
    model: Callable[[], Any] | str | None = None, model_config: Any = None,
) -> tuple[Callable[[np.ndarray], np.ndarray], str]:
    """(``states -> percepts``: render each state, then the perception model; its label).

    ``model``: a loaded model's factory, or a SPEC of ``explorer.perception.models``
    (None: the system's shipped CNN). The model loads on the first call, so offering the
    run costs nothing until someone asks for it.
    """
    from explorer.scene import load_scene

    world = load_scene(scene or system)
    env = env or world.space.labels()[0]
    loaded: list[Any] = []

    def load() -> Any:
        if callable(model):
            return model()
        from explorer.perception.models import load_model

        return load_model(system, model, config=model_config)

    def perceive(states: np.ndarray) -> np.ndarray:
        if not loaded:
            loaded.append(load())
        images = np.stack([world.render(s, env, 0) for s in states])
        z, _ = loaded[0].perceive(images)
        return z

    return perceive, f"CNN in the loop ({env})"

