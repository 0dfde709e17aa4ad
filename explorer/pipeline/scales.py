"""The scale table: the sizes of a study, for ``explorer run`` and the notebooks alike.

One table (``SCALES``), one entry per system and scale. ``explorer run SYSTEM --scale S``
and ``explorer.ui.study.Study(SYSTEM, S)`` read the same entry and run the same steps, so
both give the same step hashes (``explorer.pipeline.cache``).

Scales: ``ci`` (the notebook tests: coarse partitions, a few samples per cell, seconds to
a few minutes), ``tiny`` (the end-to-end tests of ``explorer run``), ``small`` (the
default: minutes), ``medium`` (the paper's partitions with fewer samples) and ``paper``
(the paper's partitions and sample counts).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from explorer.abstraction.certify import DEFAULT_MAX_BOXES
from explorer.errors import ExplorerError


@dataclass(frozen=True)
class TestSet:
    __test__ = False  # not a pytest test class

    name: str  # the precision's name in abstraction.json
    env: tuple[str, ...] = ()  # environment filters of the data generator ("road=2lane")
    title: str = ""


@dataclass(frozen=True)
class Scale:
    """Sizes of one study. Data are drawn on ``data_partition`` (the finest grid), so every
    coarser partition's cells hold at least as many samples."""

    data_partition: str
    partitions: tuple[str, ...]
    invariants: tuple[str, ...]
    train_per_cell: int
    test_per_cell: int
    test_sets: tuple[TestSet, ...]
    starts: int = 3
    max_boxes: int = DEFAULT_MAX_BOXES  # certificate box budget per cell
    cbmc_cells: int | None = 0  # cells checked per V1 abstraction (None: all)
    cbmc_timeout: float = 120.0
    image_size: str | None = None  # the data generator's image size "WxH" (None: camera's)
    seed: int = 0
    notes: str = ""
    # closed-loop step (``explorer loop``) on the V1 abstraction of ``data_partition``
    loop_seconds: float = 3.0  # horizon of each trajectory
    loop_starts: int = 20  # initial states per cell, abstract modes
    loop_real_cells: int | None = 12  # cells the real (render + CNN) loop starts from
    loop_env: tuple[str, ...] | None = None  # real-loop env filters; (): all; None: the first

    def test_set(self, name: str) -> TestSet:
        for test in self.test_sets:
            if test.name == name:
                return test
        raise ExplorerError(f"no test set {name!r}; this scale has "
                            f"{', '.join(t.name for t in self.test_sets)}")


GEM_TESTS = (
    TestSet("all_roads", (), "test set (i): all road types and lighting"),
    TestSet("two_lane", ("road=2lane",), "test set (ii): two-lane road only"),
)
AGBOT_TESTS = (TestSet("all_fields", (), "all five fields"),)

SCALES: dict[str, dict[str, Scale]] = {
    "gem": {
        # one partition and no CBMC: a GEM cell takes CBMC 30-40 CPU s (coarser cells
        # longer); the tiny scale checks one, AgBot's ci scale one of its own
        "ci": Scale("8x5", ("8x5",), ("V1",), 12, 4, GEM_TESTS, starts=1,
                    max_boxes=20_000, cbmc_cells=0,
                    notes="for the notebook tests: one partition, no CBMC",
                    loop_seconds=1.0, loop_starts=5, loop_real_cells=2),
        "tiny": Scale("8x5", ("8x5",), ("V1",), 10, 6, GEM_TESTS, starts=1, cbmc_cells=1,
                      cbmc_timeout=300.0, notes="for tests: a few minutes on 2 cores",
                      loop_seconds=1.0, loop_starts=5, loop_real_cells=4),
        "small": Scale("8x10", ("8x5", "8x10"), ("V1", "V2", "V3"), 12, 10, GEM_TESTS,
                       starts=2, cbmc_cells=2, cbmc_timeout=240.0),
        "medium": Scale("8x20", ("8x5", "8x10", "8x20"), ("V1", "V2", "V3"), 25, 25,
                        GEM_TESTS, starts=3, cbmc_cells=4, cbmc_timeout=300.0,
                        notes="the paper's partitions with a twelfth of its samples",
                        loop_real_cells=16, loop_env=()),
        "paper": Scale("8x20", ("8x5", "8x10", "8x20"), ("V1", "V2", "V3"), 300, 300,
                       GEM_TESTS, starts=4, cbmc_cells=None, cbmc_timeout=300.0,
                       notes="the paper's partitions and sample counts",
                       loop_real_cells=16, loop_env=()),
    },
    "agbot": {
        "ci": Scale("3x3", ("2x2", "3x3"), ("V1",), 12, 5, AGBOT_TESTS, starts=1,
                    max_boxes=20_000, cbmc_cells=1, cbmc_timeout=300.0,
                    notes="for the notebook tests: coarse partitions, minutes on 2 cores",
                    loop_seconds=1.0, loop_starts=5, loop_real_cells=2),
        "tiny": Scale("5x5", ("5x5",), ("V1",), 10, 6, AGBOT_TESTS, starts=1, cbmc_cells=1,
                      cbmc_timeout=300.0, notes="for tests: a few minutes on 2 cores",
                      loop_seconds=1.0, loop_starts=5, loop_real_cells=4),
        "small": Scale("10x10", ("5x5", "10x10"), ("V1", "V2", "V3"), 12, 10, AGBOT_TESTS,
                       starts=2, cbmc_cells=2, cbmc_timeout=240.0),
        "medium": Scale("20x20", ("5x5", "10x10", "20x20"), ("V1", "V2", "V3"), 15, 15,
                        AGBOT_TESTS, starts=3, cbmc_cells=4, cbmc_timeout=300.0,
                        notes="the paper's partitions with a twentieth of its samples",
                        loop_real_cells=16, loop_env=()),
        "paper": Scale("20x20", ("5x5", "10x10", "20x20"), ("V1", "V2", "V3"), 300, 300,
                       AGBOT_TESTS, starts=4, cbmc_cells=None, cbmc_timeout=300.0,
                       notes="the paper's partitions and sample counts",
                       loop_real_cells=16, loop_env=()),
    },
}

SCALE_NAMES: tuple[str, ...] = tuple(SCALES["gem"])


def get_scale(system: str, scale: str, overrides: dict[str, Any] | None = None) -> Scale:
    """The table's entry, with ``overrides`` (field -> value) replacing its values."""
    if system not in SCALES:
        raise ExplorerError(f"unknown system {system!r}; known systems: {', '.join(SCALES)}")
    try:
        settings = SCALES[system][scale]
    except KeyError:
        raise ExplorerError(
            f"unknown scale {scale!r}; choose one of {', '.join(SCALES[system])}"
        ) from None
    if overrides:
        unknown = sorted(set(overrides) - set(Scale.__dataclass_fields__))
        if unknown:
            raise ExplorerError(f"unknown scale setting(s) {', '.join(unknown)}")
        settings = replace(settings, **overrides)
    return settings
