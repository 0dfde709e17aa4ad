"""The cell explorer that ``explorer view`` serves, built from an abstraction file."""

from __future__ import annotations

from pathlib import Path


def build_explorer(abstraction_path: Path, tests: list[tuple[str, Path]], images: str = "scene"):
    """The CellExplorer ``explorer view`` serves (also used by tests)."""
    from explorer.abstraction.model import Abstraction
    from explorer.ui.images import default_images
    from explorer.ui.model import recorded_samples
    from explorer.ui.panel import CellExplorer

    abstraction = Abstraction.load(abstraction_path)
    train, recorded = recorded_samples(abstraction)
    test_sets = {name: path for name, path in tests} if tests else recorded
    if images == "none":
        source = False
    else:
        source = default_images(abstraction.system, prefer=images)
    return CellExplorer(
        abstraction, test_sets, train=train, images=source, trajectory_mode="background"
    )

