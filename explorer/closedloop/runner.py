"""``run_loops``: every requested mode from the cells of an abstraction, written to a folder.

Outputs (``out``):

    summary.json          rates per mode: overall, per start cell, per environment (real),
                          with Wilson 95 % intervals; the real loop's unsafe trajectories and
                          what the abstraction said about them (deterministic bytes)
    trajectories.npz      every trajectory (``explorer.closedloop.trajectories``)
    timing.json           wall and CPU seconds, real-loop steps per second (not
                          deterministic, so kept out of summary.json)

Everything is seeded by ``seed``: the same abstraction, configuration and seed give the same
``summary.json`` and ``trajectories.npz`` bytes, whatever ``jobs`` or scheduler ran them.
The pictures ``summary.json`` names (``heatmap_<mode>.png``, ``trajectories.png``) are drawn
by the report layer from these files (``explorer.report.loop_figures.write_loop_figures``;
``explorer loop`` does it).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from explorer.closedloop.balls import ABSTRACT_MODES, STATUS_TEXT, Balls
from explorer.closedloop.real import HOLD_POLICY
from explorer.errors import ExplorerError

MODES = ("real", *ABSTRACT_MODES)
SCHEMA = "explorer.closedloop/1"


@dataclass(frozen=True)
class LoopConfig:
    """What decides a closed-loop study's bytes.

    Args:
        modes: any of ``real``, ``random``, ``adversarial``, ``perfect``.
        samples: initial states per cell for the abstract modes.
        real_samples: initial states per cell and environment for the real loop (the first
            ``real_samples`` of the cell's states, so the modes start from the same states).
        real_cells: run the real loop from this many cells, drawn at random (seeded) from
            the partition (None: every cell); rendering makes it the slow mode.
        steps: control periods per trajectory.
        env: environment filters of the real loop (``road=2lane``); every value the
            filtered distribution gives weight is run.
        seed: base seed of initial states, random percepts and lighting jitter.
        directions: points tried on each ball's boundary by the adversary.
        weights: CNN weights (None: the shipped ones), as ``explorer perceive --weights``.
        model, model_config: the real loop's perception model, as ``explorer perceive
            --model SPEC --model-config ...`` (None: the system's shipped CNN).
    """

    modes: tuple[str, ...] = MODES
    samples: int = 20
    real_samples: int = 1
    real_cells: int | None = None
    steps: int = 50
    env: tuple[str, ...] = ()
    seed: int = 0
    directions: int = 64
    weights: str | None = None
    model: str | None = None
    model_config: str | None = None

    def checked(self) -> LoopConfig:
        modes = parse_modes(self.modes)
        for name, value, low in (("steps", self.steps, 1), ("samples", self.samples, 1),
                                 ("real-samples", self.real_samples, 1),
                                 ("directions", self.directions, 4)):
            _whole(name, value, low)
        if self.real_cells is not None:
            _whole("real-cells", self.real_cells, 1)
        _whole("seed", self.seed, 0)
        if int(self.seed) >= 2**63:
            raise ExplorerError(f"--seed must be below 2^63, not {self.seed}")
        from explorer.scene import parse_selection

        parse_selection(list(self.env))  # syntax; names are checked against the scene later
        return LoopConfig(modes, int(self.samples), int(self.real_samples),
                          None if self.real_cells is None else int(self.real_cells),
                          int(self.steps), tuple(str(e) for e in self.env), int(self.seed),
                          int(self.directions), None if self.weights is None else str(self.weights),
                          self.model, self.model_config)


def _whole(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ExplorerError(f"--{name} must be a whole number, not {value!r}")
    if value < low:
        raise ExplorerError(f"--{name} must be at least {low}, not {value}")


def parse_modes(modes: str | Sequence[str]) -> tuple[str, ...]:
    """``"real,random"`` or ``["real", "random"]`` -> checked, in the given order."""
    items = modes.split(",") if isinstance(modes, str) else list(modes)
    names = [str(m).strip().lower() for m in items if str(m).strip()]
    unknown = [m for m in names if m not in MODES]
    if unknown:
        raise ExplorerError(f"unknown mode(s) {', '.join(unknown)}; choose from {', '.join(MODES)}")
    if not names:
        raise ExplorerError(f"no modes given; choose from {', '.join(MODES)}")
    return tuple(dict.fromkeys(names))


def _load(abstraction: str | Path | dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(document, provenance) of a path or a parsed document."""
    if isinstance(abstraction, (str, Path)):
        from explorer.abstraction.model import read_abstraction

        path = Path(abstraction)
        document = read_abstraction(path)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return document, {"path": str(path), "sha256": f"sha256:{digest}"}
    if not isinstance(abstraction, dict):
        raise ExplorerError(f"cannot read an abstraction from {type(abstraction).__name__}")
    text = json.dumps(abstraction, sort_keys=True, default=str).encode()
    return abstraction, {"path": None, "sha256": f"sha256:{hashlib.sha256(text).hexdigest()}"}


def _note_other_model(document: dict[str, Any], system: str, config: LoopConfig) -> None:
    """Say so when the real loop runs another perception model than the abstraction's."""
    from explorer.perception.models import resolve

    fitted = document.get("perception")
    if not isinstance(fitted, dict) or not fitted.get("sha256"):
        return
    running = resolve(system, config.model, weights=config.weights,
                      config=config.model_config).record()
    if running["sha256"] != fitted["sha256"]:
        chosen_by = ("--model" if config.model is not None else
                     "--weights" if config.weights is not None else
                     "the system's default: give --model or --weights to change it")
        print(f"explorer loop: note: the abstraction was fitted to percepts of the "
              f"{fitted.get('kind')} model {fitted.get('source')}; the real loop runs the "
              f"{running['kind']} model {running['source']} ({chosen_by})", file=sys.stderr)


def environments(scene: str, env: Sequence[str]) -> list[str]:
    """The environment labels of the real loop (scene ``scenes/<scene>.json``): every value
    the filter keeps."""
    from explorer.scene import load_spec

    return load_spec(scene).space.restrict(list(env)).labels()


def run_loops(
    abstraction: str | Path | dict[str, Any],
    config: LoopConfig,
    out: str | Path,
    *,
    jobs: int = 1,
    scheduler: Any = None,
    progress: bool = True,
    system: str | None = None,
) -> dict[str, Any]:
    """Run the configured modes, write the outputs into ``out``; returns the summary.

    ``system`` (``--system``) loads the system from there instead of the source the
    abstraction records; its definition must hash as recorded.
    """
    from tqdm.auto import tqdm

    from explorer.abstraction.model import radius_to_json
    from explorer.closedloop.abstract import abstract_loop
    from explorer.closedloop.real import real_loop
    from explorer.closedloop.starts import spread, starts
    from explorer.closedloop.summary import mode_summary, real_failures
    from explorer.closedloop.trajectories import write_trajectories
    from explorer.executor import get_executor
    from explorer.samples import write_json
    from explorer.systems import require_scene, system_for_document

    config = config.checked()
    document, source = _load(abstraction)
    balls = Balls.from_abstraction(document)
    a = balls.abstraction
    system = system_for_document(document, system)
    system.check_invariant(a.invariant)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ExplorerError(f"--out {out} exists and is not a folder")
    envs = (environments(require_scene(system, "explorer loop --modes real"), config.env)
            if "real" in config.modes else [])
    if "real" in config.modes:
        _note_other_model(document, system.name, config)
    x_start = float(system.initial_set.get("x", (0.0, 0.0))[0])
    positions = list(range(len(a.cells)))
    timing: dict[str, Any] = {}
    runs = {}

    abstract_modes = [m for m in config.modes if m != "real"]
    if abstract_modes:
        x0, cells = starts(a, positions, config.samples, seed=config.seed, x=x_start)
        for mode in tqdm(abstract_modes, desc="abstract loops", unit="mode",
                         disable=not progress):
            t0 = time.perf_counter()
            runs[mode] = abstract_loop(system, balls, x0, config.steps, mode, seed=config.seed,
                                       directions=config.directions, cell=cells)
            timing[mode] = {"trajectories": len(x0), "wall_seconds": time.perf_counter() - t0}
    real_positions: list[int] = []
    if "real" in config.modes:
        real_positions = spread(config.real_cells or len(positions), len(positions),
                                seed=config.seed)
        x0, cells = starts(a, real_positions, config.real_samples, seed=config.seed, x=x_start)
        with get_executor(jobs, scheduler) as executor, tqdm(
            total=len(x0) * len(envs), desc=f"real loop {system.name}", unit="traj",
            disable=not progress,
        ) as bar:
            runs["real"], timing["real"] = real_loop(
                system, balls, x0, envs, config.steps, seed=config.seed, cell=cells,
                executor=executor, weights=config.weights, progress=bar.update,
                model=config.model, model_config=config.model_config,
            )
    ordered = {m: runs[m] for m in config.modes}

    summary: dict[str, Any] = {
        "schema": SCHEMA,
        "system": system.name,
        "abstraction": {**source, "partition": a.partition_name, "invariant": a.invariant,
                        "norm": a.norm},
        "settings": {**asdict(config), "environments": envs, "x0": x_start,
                     "real_cell_keys": [a.cells[p].key for p in real_positions]},
        "conventions": {
            "step_status": STATUS_TEXT,
            "flagged_percepts": HOLD_POLICY,
            "safe": "no state of steps 0..T in the unsafe set (System.is_unsafe)",
            "in_partition": "every state of steps 0..T in the partition",
            "covered": "every step in a cell with a certified radius (finite or inf)",
            "v_kept": "V(m*(x)) did not grow at any covered step (the certificate's promise "
                      "for the abstract modes)",
            "interval": "Wilson score, 95 %",
        },
        "cells": [{"index": list(c.index), "key": c.key,
                   "radius": radius_to_json(float(balls.radius[k]))}
                  for k, c in enumerate(a.cells)],
        "modes": {
            mode: mode_summary(t, balls, real_positions if mode == "real" else positions, envs)
            for mode, t in ordered.items()
        },
        "files": {"trajectories": "trajectories.npz", "plot": "trajectories.png",
                  "heatmaps": {m: f"heatmap_{m}.png" for m in ordered}},
    }
    if "real" in ordered:
        abstract = {m: t for m, t in ordered.items() if m != "real"}
        summary["real_failures"] = real_failures(ordered["real"], balls, envs, abstract,
                                                 system)

    out.mkdir(parents=True, exist_ok=True)
    write_trajectories(out / "trajectories.npz", list(ordered.values()), system=system,
                       invariant=a.invariant, envs=envs, cell_keys=[c.key for c in a.cells])
    write_json(out / "summary.json", summary)
    write_json(out / "timing.json", timing)
    summary["timing"] = timing  # for the caller; not in summary.json
    return summary
