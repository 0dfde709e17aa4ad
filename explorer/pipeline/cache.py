"""Content-addressed, resumable pipeline steps.

A step's output folder is named by a hash of everything that determines it: the step's
name, its configuration and the hashes of the steps it reads. The folder is built under a
``.partial`` name and renamed into place only when the step finished, so

* a re-run with nothing changed finds the folder and does nothing (a cache hit);
* a killed run leaves only the ``.partial`` folder, which the next run hands back to the
  same step: steps that write per-cell files atomically (data generation, perception)
  continue where they stopped;
* a changed configuration gets a new folder; old results are never overwritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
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
    interrupted earlier attempt wrote).
    """
    key = step_key(name, config, upstream)
    final = Path(root) / f"{name}-{key}"
    if (final / COMPLETE).is_file():
        return StepResult(name, key, final, cached=True, seconds=0.0)
    partial = Path(root) / f".{name}-{key}.partial"
    partial.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    build(partial)
    seconds = time.perf_counter() - start
    record = {
        "step": name,
        "key": key,
        "config": config,
        "upstream": {u.name: u.key for u in upstream},
        "seconds": seconds,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    _write_json_atomic(partial / COMPLETE, record)
    if final.exists():  # a folder without its completion record: an aborted rename
        shutil.rmtree(final)
    os.replace(partial, final)
    return StepResult(name, key, final, cached=False, seconds=seconds)


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
    os.replace(tmp, path)
