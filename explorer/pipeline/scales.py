"""The scale table: the sizes of a study, for ``explorer run`` and the notebooks alike.

One table of sizes per scale (``GENERIC``), read with the system's definition: its
partitions, tracking errors and test sets, and the values it sets for itself
(``System.study_scales``). ``explorer run SYSTEM --scale S`` and
``explorer.ui.study.Study(SYSTEM, S)`` read the same entry and run the same steps, so both
give the same step hashes (``explorer.pipeline.cache``).

Scales: ``ci`` (the notebook tests: coarse partitions, a few samples per cell, seconds to
a few minutes), ``tiny`` (the end-to-end tests of ``explorer run``), ``small`` (the
default: minutes), ``medium`` (the paper's partitions with fewer samples) and ``paper``
(the paper's partitions and sample counts).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from explorer.abstraction.certify import DEFAULT_MAX_BOXES
from explorer.errors import ExplorerError

if TYPE_CHECKING:
    from explorer.systems import System


@dataclass(frozen=True)
class TestSet:
    __test__ = False  # not a pytest test class

    name: str  # the precision's name in abstraction.json
    env: tuple[str, ...] = ()  # environment filters of the data generator ("road=2lane")
    title: str = ""  # for people (a notebook's own test sets)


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


# The sizes every system's study starts from, per scale. "partitions": how many of the
# system's partitions (coarsest first; None: all), the finest of them the data partition;
# "invariants": "default" (the system's default invariant) or "all" (its tracking errors).
# A system changes any value for itself with ``System.study_scales``.
GENERIC: dict[str, dict[str, Any]] = {
    # ci: CBMC must decide its cell within the time limit (GEM's ci scale checks none)
    "ci": {"partitions": 1, "invariants": "default", "train_per_cell": 12, "test_per_cell": 4,
           "starts": 1, "max_boxes": 20_000, "cbmc_cells": 1, "cbmc_timeout": 600.0,
           "notes": "for the notebook tests: one partition, CBMC on one cell",
           "loop_seconds": 1.0, "loop_starts": 5, "loop_real_cells": 2},
    "tiny": {"partitions": 1, "invariants": "default", "train_per_cell": 10,
             "test_per_cell": 6, "starts": 1, "cbmc_cells": 1, "cbmc_timeout": 300.0,
             "notes": "for tests: a few minutes on 2 cores",
             "loop_seconds": 1.0, "loop_starts": 5, "loop_real_cells": 4},
    "small": {"partitions": 2, "invariants": "all", "train_per_cell": 12, "test_per_cell": 10,
              "starts": 2, "cbmc_cells": 2, "cbmc_timeout": 240.0},
    "medium": {"partitions": None, "invariants": "all", "train_per_cell": 15,
               "test_per_cell": 15, "starts": 3, "cbmc_cells": 4, "cbmc_timeout": 300.0,
               "notes": "the paper's partitions with fewer samples",
               "loop_real_cells": 16, "loop_env": ()},
    "paper": {"partitions": None, "invariants": "all", "train_per_cell": 300,
              "test_per_cell": 300, "starts": 4, "cbmc_cells": None, "cbmc_timeout": 300.0,
              "notes": "the paper's partitions and sample counts",
              "loop_real_cells": 16, "loop_env": ()},
}

SCALE_NAMES: tuple[str, ...] = tuple(GENERIC)


def get_scale(system: str | System, scale: str,
              overrides: dict[str, Any] | None = None) -> Scale:
    """The sizes of ``system``'s study at ``scale``: ``GENERIC`` with the system's own
    values (``System.study_scales``) and then ``overrides`` (field -> value) over them.

    ``system``: a System or a ``--system`` spec. The test sets are the system's
    (``System.test_sets``)."""
    from explorer.systems import get_system

    system = get_system(system)
    if scale not in GENERIC:
        raise ExplorerError(f"unknown scale {scale!r}; choose one of {', '.join(GENERIC)}")
    sizes = dict(GENERIC[scale])
    count, invariants = sizes.pop("partitions"), sizes.pop("invariants")
    partitions = tuple(system.partitions[:count] if count else system.partitions)
    values: dict[str, Any] = {
        "data_partition": partitions[-1],
        "partitions": partitions,
        "invariants": ((system.default_invariant,) if invariants == "default"
                       else tuple(system.tracking_errors)),
        "test_sets": tuple(TestSet(name, () if env is None else (env,))
                           for name, env in system.test_sets.items()),
        **sizes,
    }
    for what, changes in (("System.study_scales", system.study_scales.get(scale, {})),
                          ("scale setting(s)", overrides or {})):
        unknown = sorted(set(changes) - set(Scale.__dataclass_fields__))
        if unknown:
            raise ExplorerError(f"unknown {what} {', '.join(unknown)}")
        values.update(changes)
    return Scale(**values)
