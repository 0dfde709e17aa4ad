"""Content-addressed, resumable pipeline steps.

A step's output folder is named by a hash of everything that determines it: the step's
name, its configuration and the hashes of the steps it reads. The step writes into that
folder, and its completion record ``step.json`` is written (atomically) only when it
finished, so

* a re-run with nothing changed finds the record and does nothing (a cache hit);
* a killed run leaves a folder without a record, which the next run hands back to the
  same step: steps that write per-cell files atomically (data generation, perception)
  continue where they stopped;
* a changed configuration gets a new folder; old results are never overwritten.

The folder never moves, so paths that a step records (an abstraction's samples folder, a
heatmap's file) stay valid.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

COMPLETE = "step.json"


@dataclass(frozen=True)
class StepResult:
    name: str
    key: str  # content hash of the step's inputs
    folder: Path
    cached: bool  # True when the folder existed already
    seconds: float

    def path(self, *parts: str) -> Path:
        return self.folder.joinpath(*parts)


def step_key(name: str, config: Mapping[str, Any], upstream: list[StepResult]) -> str:
    """Hash of the step name, its JSON-able configuration and the upstream keys."""
    payload = json.dumps(
        {"step": name, "config": config, "upstream": sorted(u.key for u in upstream)},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def run_step(
    root: Path,
    name: str,
    config: Mapping[str, Any],
    upstream: list[StepResult],
    build: Callable[[Path], None],
) -> StepResult:
    """Run ``build(folder)`` unless the step's output already exists.

    ``build`` writes its outputs into the folder it is given (possibly holding what an
    earlier run of the step wrote before it was interrupted).
    """
    key = step_key(name, config, upstream)
    folder = Path(root).resolve() / f"{name}-{key}"
    if (folder / COMPLETE).is_file():
        return StepResult(name, key, folder, cached=True, seconds=0.0)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    build(folder)
    seconds = time.perf_counter() - start
    record = {
        "step": name,
        "key": key,
        "config": config,
        "upstream": {u.name: u.key for u in upstream},
        "seconds": seconds,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    _write_json_atomic(folder / COMPLETE, record)
    return StepResult(name, key, folder, cached=False, seconds=seconds)


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
    os.replace(tmp, path)
