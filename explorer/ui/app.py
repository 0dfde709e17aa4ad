"""The cell explorer that ``explorer view`` serves, built from an abstraction file."""

from __future__ import annotations

from pathlib import Path


def build_explorer(abstraction_path: Path, tests: list[tuple[str, Path]], images: str = "scene",
                   system: str | None = None):
    """The CellExplorer ``explorer view`` serves (also used by tests).

    The system is the one the abstraction records (``system``, a ``--system`` spec, loads
    it from elsewhere); a system without a scene shows no camera images.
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
    return CellExplorer(
        abstraction, test_sets, train=train, system=resolved, images=source,
        trajectory_mode="background",
    )

