"""Objectives that choose among the proven certificates of a search, so that the invariant
can be chosen *with* the abstraction it makes.

* ``share`` (the default): the share of D that Inv covers (``learner.share_of_domain``);
  no samples needed.
* ``radii``: the total certified radius of the abstraction each certificate makes from
  the training samples, summed over the partition's cells. A cell outside Inv or without a
  ball adds 0, so shrinking Inv pays only where the cells it keeps gain more radius than
  the cells it drops had. (A mean over the cells that meet Inv would reward a small Inv
  around the centre with few but wide balls.) Every certified ball lies inside the percept
  domain Z, so a cell's radius is at most its domain cap (the largest radius whose ball
  stays in Z for every state of the cell); a radius "inf" (every percept of Z is safe)
  adds that cap, which the "inf" proof certifies too.
* ``precision``: the share of all training pairs that lie in Inv and inside their cell's
  certified ball, out of every training pair (not only those in Inv, for the same reason).

The candidates are every certificate the search proved (``Synthesis.proven``), and with
``levels`` > 1 each of them at lower levels, proven again (:func:`lower_levels`). Each
abstraction is computed soundly by the project's engine
(``engine.compute_abstraction`` with the certificate's sublevel form, the certified
branch-and-bound radius, no Ipopt), from the samples' fitted centres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.certify import DEFAULT_MAX_BOXES
from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.invariant_form import InvariantForm, certificate_form
from explorer.abstraction.model import CellRecord
from explorer.abstraction.problem import CellProblem
from explorer.abstraction.synthesis.checker import check_certificate
from explorer.abstraction.synthesis.learner import Synthesis, share_of_domain
from explorer.abstraction.training import training_pairs
from explorer.errors import ExplorerError
from explorer.partition import uniform_grid
from explorer.samples import read_samples
from explorer.systems import System, system_for_document

OBJECTIVES = ("share", "radii", "precision")
DEFAULT_OBJECTIVE = "share"


def check_objective(name: str) -> str:
    if name not in OBJECTIVES:
        raise ExplorerError(f"unknown objective {name!r}; choose one of {', '.join(OBJECTIVES)}")
    return name


def _check(objective: str, levels: int) -> None:
    check_objective(objective)
    if levels < 1:
        raise ExplorerError(f"--levels must be at least 1, got {levels}")


@dataclass(frozen=True)
class TrainingSet:
    """The usable training pairs of a samples folder, read for one system."""

    states: np.ndarray
    zstar: np.ndarray
    z: np.ndarray
    record: dict[str, Any]  # {"path", "hash"} of the samples, for cert.json


def read_training_set(system: System, samples: str | Path) -> TrainingSet:
    """The training pairs of ``samples``; a one-line error when its manifest records another
    system or a changed definition."""
    table, manifest = read_samples(samples)
    system_for_document(manifest, system.source or system.name, "the samples")
    states, zstar, z, _ = training_pairs(table)
    return TrainingSet(states, zstar, z, {"path": str(Path(samples).resolve()),
                                          "hash": manifest.get("content_hash")})


def certificate_sublevel_form(system: System, found: Synthesis) -> InvariantForm:
    """The sublevel form ``explorer abstract --certificate`` builds from this certificate."""
    from explorer.abstraction.synthesis.record import certificate_document

    return certificate_form(system, certificate_document(system, found, 0)["certificate"])


def total_radius(system: System, form: InvariantForm, document: dict[str, Any]) -> float:
    """Sum of the cells' certified radii (see the module docstring)."""
    total = 0.0  # a finite radius is at most the domain cap too
    for entry in document["cells"]:
        cell = CellRecord.from_json(entry)
        if not cell.has_ball:
            continue
        if np.isfinite(cell.radius):
            total += float(cell.radius)
            continue
        problem = CellProblem(system, document["invariant"], document["norm"], cell.bounds,
                              cell.A, cell.b, form=form)
        total += max(problem.domain_cap(), 0.0)
    return total


def covered_share(system: System, form: InvariantForm, document: dict[str, Any],
                  pairs: TrainingSet, partition: Any) -> float:
    """Share of the training pairs in Inv and inside their cell's certified ball."""
    where = partition.locate(pairs.states[:, 1], pairs.states[:, 2])
    inside = form.contains(system, document["invariant"], pairs.states)
    covered = 0
    for k, entry in enumerate(document["cells"]):
        mask = (where == k) & inside
        cell = CellRecord.from_json(entry)
        if mask.any() and cell.has_ball:
            covered += int(cell.contains(pairs.zstar[mask], pairs.z[mask],
                                         document["norm"]).sum())
    return covered / max(pairs.states.shape[0], 1)


def score(system: System, found: Synthesis, objective: str, pairs: TrainingSet,
          partition: Any, *, norm: str = "l2", jobs: int = 1,
          max_boxes: int = DEFAULT_MAX_BOXES) -> dict[str, Any]:
    """The objective's value for one proven certificate (its abstraction computed here),
    with the abstraction's cells with a ball and those of them with radius "inf"."""
    if objective == "share":
        return {"value": float(found.share)}
    form = certificate_sublevel_form(system, found)
    document = compute_abstraction(system, partition, pairs.zstar, pairs.z, pairs.states,
                                   invariant=system.default_invariant, norm=norm, form=form,
                                   use_ipopt=False, jobs=jobs, max_boxes=max_boxes)
    cells = [CellRecord.from_json(c) for c in document["cells"]]
    value = (total_radius(system, form, document) if objective == "radii" else
             covered_share(system, form, document, pairs, partition))
    return {"value": float(value), "cells_with_ball": sum(c.has_ball for c in cells),
            "inf_cells": sum(c.has_ball and not np.isfinite(c.radius) for c in cells)}


def lower_levels(system: System, proven: list[Synthesis], levels: int) -> list[Synthesis]:
    """The proven certificates, each followed by its V at the levels c k / ``levels``
    (k = levels - 1, ..., 1) that the checker proves too: a smaller Inv drops the states
    near its level set, whose margin is thin, so its cells may get wider balls (a smaller
    level is not proven by the larger one's proof, so each is checked)."""
    out = []
    for found in proven:
        out.append(found)
        for k in range(levels - 1, 0, -1):
            level = found.level * k / levels
            check = check_certificate(system, found.candidate, level, found.margin)
            if check.proven:
                out.append(Synthesis(found.candidate, level, found.margin,
                                     share_of_domain(system, found.candidate, level), check,
                                     0.0))
    return out


def objective_inputs(system: System, objective: str, samples: str | Path | None,
                     partition: str | None, levels: int = 1
                     ) -> tuple[TrainingSet | None, str | None]:
    """The objective's training pairs and partition, checked before any search (one-line
    errors): radii and precision need samples of ``system``; share takes neither."""
    _check(objective, levels)
    if objective == "share":
        if samples is not None or partition is not None:
            raise ExplorerError("--samples and --partition apply to --objective radii or "
                                "precision only")
        return None, None
    if samples is None:
        raise ExplorerError(f"--objective {objective} needs --samples: the training samples "
                            "whose fitted centres make each certificate's abstraction")
    spec = partition or system.partitions[0]
    uniform_grid(system.domain, spec)  # a bad spec fails here, not after the search
    return read_training_set(system, samples), spec


def choose_certificate(
    system: System,
    found: Synthesis,
    objective: str = DEFAULT_OBJECTIVE,
    *,
    samples: str | Path | TrainingSet | None = None,
    partition: str | None = None,
    norm: str = "l2",
    jobs: int = 1,
    max_boxes: int = DEFAULT_MAX_BOXES,
    levels: int = 1,
) -> Synthesis:
    """Among ``found.proven`` (every certificate the search proved), the one of the largest
    objective value (ties: the larger share of D, then the earlier found); its
    ``objective`` holds the name, the value and, for radii and precision, the partition,
    the norm, the samples and every candidate's share and value.

    ``samples``: a samples folder of ``system`` (radii, precision), or its pairs already
    read (``objective_inputs``); ``partition``: "NxM" (default: the system's coarsest);
    ``levels``: see :func:`lower_levels`.
    """
    if isinstance(samples, TrainingSet):
        _check(objective, levels)
        pairs, spec = samples, partition or system.partitions[0]
    else:
        pairs, spec = objective_inputs(system, objective, samples, partition, levels)
    if pairs is None or spec is None:
        return replace(found, objective={"name": "share", "value": float(found.share)})
    start = time.perf_counter()
    grid = uniform_grid(system.domain, spec)
    candidates = lower_levels(system, found.proven or [found], levels)
    scores = [score(system, c, objective, pairs, grid, norm=norm, jobs=jobs,
                    max_boxes=max_boxes) for c in candidates]
    best = max(range(len(candidates)),
               key=lambda k: (scores[k]["value"], candidates[k].share, -k))
    chosen = candidates[best]
    record = {
        "name": objective, "value": scores[best]["value"], "partition": spec, "norm": norm,
        "samples": pairs.record, "seconds": round(time.perf_counter() - start, 3),
        "candidates": [{"template": c.candidate.template, "parameters":
                        c.candidate.parameter_dict(), "level": float(c.level),
                        "share": float(c.share), **v}
                       for c, v in zip(candidates, scores)],
    }
    return replace(chosen, history=found.history, proven=found.proven,
                   seconds=found.seconds + time.perf_counter() - start, objective=record)
