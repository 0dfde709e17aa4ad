"""The abstractions of an ``explorer run`` folder, for ``explorer view RUN_DIR``.

A run folder holds ``run.json`` (the paper's decrease form) and, where those were run,
``run-sublevel.json``, ``run-certificate.json`` and, with adaptive test sets, the same
names ending in ``-adaptive`` (``run-adaptive.json`` for the decrease form); each lists
its abstractions (partition, invariant, the evaluated ``abstraction.json``).
:func:`run_choices` lists them all, the default first choice being the finest V1
abstraction of ``run.json`` (most cells).
Paths in the summaries are as the run wrote them; a moved run folder is found through
its own ``steps/`` folder.

    >>> choices = run_choices("runs/gem-small")
    >>> choose(choices, None).path          # the finest V1
    >>> choose(choices, "2").path           # the second of the printed list
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from explorer.errors import ExplorerError

RUN_FILES = {"run.json": "decrease", "run-sublevel.json": "sublevel",
             "run-certificate.json": "certificate", "run-adaptive.json": "decrease",
             "run-sublevel-adaptive.json": "sublevel",
             "run-certificate-adaptive.json": "certificate"}
"""The summaries a run folder may hold, and the invariant form of each (``-adaptive``: the
same form, the test sets of ``explorer run --adaptive``)."""


@dataclass(frozen=True)
class RunChoice:
    """One abstraction of a run."""

    partition: str
    invariant: str
    form: str
    path: Path
    adaptive: bool = False  # its precision is of adaptive test sets (run-adaptive.json)

    @property
    def cells(self) -> int:
        """Cells of an "NxM" partition (0 for another name: never the default)."""
        from explorer.partition import parse_shape

        try:
            n, m = parse_shape(self.partition)
        except ExplorerError:
            return 0
        return n * m

    @property
    def label(self) -> str:
        tests = ", adaptive test sets" if self.adaptive else ""
        return f"{self.partition} {self.invariant} ({self.form} form{tests})"


def is_run_folder(path: str | os.PathLike) -> bool:
    path = Path(path)
    return path.is_dir() and any((path / name).is_file() for name in RUN_FILES)


def _located(path: str, folder: Path) -> Path:
    """The abstraction's path, or the same file under ``folder/steps`` if the run moved."""
    recorded = Path(path)
    if recorded.is_file():
        return recorded
    parts = recorded.parts
    if "steps" in parts:
        moved = folder.joinpath(*parts[len(parts) - parts[::-1].index("steps") - 1:])
        if moved.is_file():
            return moved
    raise ExplorerError(f"{folder}: the run lists {path}, which is not there (run "
                        "`explorer run` again to rebuild it)")


def run_choices(folder: str | os.PathLike) -> list[RunChoice]:
    """Every abstraction of the run in ``folder``, the default (the finest V1 of the decrease
    form's ``run.json``; else the finest of the first summary) first."""
    folder = Path(folder)
    if not is_run_folder(folder):
        raise ExplorerError(f"{folder} is not a run folder: no {', '.join(RUN_FILES)} in it")
    choices = []
    for name, form in RUN_FILES.items():
        summary_path = folder / name
        if not summary_path.is_file():
            continue
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
            entries = summary["abstractions"]
        except (ValueError, KeyError, TypeError):
            raise ExplorerError(f"{summary_path} is not an explorer run summary") from None
        for entry in entries:
            choices.append(RunChoice(str(entry["partition"]), str(entry["invariant"]), form,
                                     _located(entry["abstraction"], folder),
                                     name.endswith("-adaptive.json")))
    if not choices:
        raise ExplorerError(f"{folder}: the run lists no abstractions")
    first = choices[0].form
    default = max(choices, key=lambda c: (c.form == first, c.invariant == "V1", c.cells))
    return [default] + [c for c in choices if c is not default]


def choose(choices: list[RunChoice], pick: str | None) -> RunChoice:
    """The choice ``pick`` names: its number in the list (from 1) or its label's start
    ("8x20 V2", "8x20 V1 (sublevel"); None: the default (the first)."""
    if pick is None:
        return choices[0]
    text = pick.strip()
    if text.isdigit():
        k = int(text)
        if 1 <= k <= len(choices):
            return choices[k - 1]
    else:
        found = [c for c in choices if c.label.lower().startswith(text.lower())]
        if found:
            return found[0]
    listed = "; ".join(f"{k} {c.label}" for k, c in enumerate(choices, start=1))
    raise ExplorerError(f"--pick {pick!r} names none of the run's abstractions: {listed}")
