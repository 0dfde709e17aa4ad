"""``explorer run --adaptive``: each test set rendered where the operating envelope is undecided.

Instead of ``test_per_cell`` images per cell of the data partition, drawn once, a test set
is the images the envelope (``explorer.envelope``, the rule of ``explorer envelope``) asks
for on the finest abstraction of the run's first invariant (V1 for the built-ins): per
(cell, environment) pair of the test set's environments, rounds of images rendered and
perceived only where the pair is still undecided, none in a cell without a certified
ball, until e-BH decides "precise" or "imprecise" or the pair has ``test_per_cell``
images. The finest abstraction decides where to render because the images of one of its
cells serve every coarser cell that contains it (the partitions refine one another, as
the fixed design's data partition does); an envelope per abstraction would render each
cell's images again for every partition.

The images become the test set's samples folder (as the fixed design's, with the same
columns, so precision, heatmaps, the report and the notebooks read them), beside the
envelope's records. Precision computed on them is no uniform estimate of a cell's share:
the images went where the envelope was undecided, and a coarser cell's fine cells hold
different numbers of them. The statement these images support is the envelope's
decision; the precision entries and ``run.json`` say so (:data:`PRECISION_NOTE`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from explorer.envelope.sequential import Rule
from explorer.envelope.study import EnvelopeConfig, file_hash

STEP = "adaptive-test"
DESIGN = "adaptive"
PRECISION_NOTE = ("adaptive test set: the images were rendered where the envelope was "
                  "undecided, so this share is no uniform estimate of the cell's precision; "
                  "the envelope's decision (envelope.csv) is the valid statement")


@dataclass(frozen=True)
class AdaptiveDesign:
    """The envelope settings of ``explorer run --adaptive`` (the budget per pair is the
    scale's ``test_per_cell``, the seed the scale's)."""

    tau: float = 0.9
    alpha: float = 0.05
    batch: int = 100
    rule: Rule = "ebh"

    def envelope_config(self, budget: int, seed: int) -> EnvelopeConfig:
        """The envelope's settings, checked (a bad tau or alpha is a one-line error)."""
        return EnvelopeConfig(tau=self.tau, alpha=self.alpha, budget=budget, rule=self.rule,
                              seed=seed, batch=self.batch).checked()

    def step_config(self, envelope: EnvelopeConfig, abstraction: Path,
                    env: tuple[str, ...]) -> dict[str, Any]:
        """The adaptive test step's key (beside its upstream abstract step and weights):
        the envelope's settings, the content of the abstraction it decides on, the test
        set's environment filters."""
        return {"design": DESIGN, "tau": envelope.tau, "alpha": envelope.alpha,
                "rule": envelope.rule, "budget": envelope.budget, "batch": envelope.batch,
                "seed": envelope.seed, "env": list(env),
                "abstraction": file_hash(abstraction)}


def samples_manifest(envelope: EnvelopeConfig, env: tuple[str, ...]) -> dict[str, Any]:
    """What the adaptive samples folder's manifest says of its design (``test_design``,
    copied into each precision entry computed on it by ``explorer.pipeline.steps``)."""
    return {"env_filter": ",".join(env) or None,
            "test_design": {"design": DESIGN, "tau": envelope.tau, "alpha": envelope.alpha,
                            "rule": envelope.rule, "budget": envelope.budget,
                            "envelope": "envelope.json", "note": PRECISION_NOTE}}


def fixed_images(test_per_cell: int, data_partition: str) -> int:
    """The fixed design's images of one test set: ``test_per_cell`` per data-partition cell."""
    from explorer.partition import parse_shape

    rows, columns = parse_shape(data_partition)
    return test_per_cell * rows * columns


def design_record(test_steps: dict[str, Any], settings: Any,
                  design: AdaptiveDesign | None, abstraction: Path | None) -> dict[str, Any]:
    """``run.json``'s ``test_design``: how the test sets were drawn and how many images
    each holds, against the fixed design's count (for an adaptive run, with its
    decisions and where its envelope records are)."""
    fixed = fixed_images(settings.test_per_cell, settings.data_partition)
    if design is None:
        return {"design": "fixed", "per_cell": settings.test_per_cell,
                "partition": settings.data_partition,
                "sets": {name: {"images": fixed} for name in test_steps},
                "precision": "a uniform estimate: test_per_cell images per cell of the data "
                             "partition, drawn before any was seen"}
    sets = {}
    for name, step in test_steps.items():
        document = json.loads(step.path("envelope.json").read_text(encoding="utf-8"))
        totals = document["totals"]
        manifest = json.loads((step.path("samples") / "manifest.json").read_text(
            encoding="utf-8"))
        reused = int((manifest.get("reused") or {}).get("rows", 0))
        sets[name] = {"images": totals["images"], "reused": reused,
                      "rendered": totals["images"] - reused, "fixed_images": fixed,
                      "decisions": {k: totals[k] for k in
                                    ("precise", "imprecise", "undecided", "no ball")},
                      "pairs": totals["pairs"], "environments": document["environments"],
                      "envelope": str(step.path("envelope.json")),
                      "table": str(step.path("envelope.csv")),
                      "guarantee": document["guarantee"]}
    return {"design": DESIGN, "tau": design.tau, "alpha": design.alpha, "rule": design.rule,
            "batch": design.batch, "budget_per_pair": settings.test_per_cell,
            "abstraction": str(abstraction), "sets": sets,
            # rendered and perceived: an image two test sets share is counted once
            "images": sum(s["rendered"] for s in sets.values()),
            "fixed_images": fixed * len(sets), "precision": PRECISION_NOTE}


def design_lines(record: dict[str, Any]) -> list[str]:
    """An adaptive run's test sets in plain words (for the report): the design, then one
    line per test set."""
    lines = [(f"Test sets: adaptive design (explorer run --adaptive): tau {record['tau']:g}, "
              f"alpha {record['alpha']:g}, {record['rule']}, at most "
              f"{record['budget_per_pair']} images per (cell, environment); "
              f"{record['images']} images rendered against the fixed design's "
              f"{record['fixed_images']}. Precision on these sets is no uniform estimate "
              "(the images went where the envelope was undecided); the envelope's decisions "
              "are the valid statement.")]
    for name, entry in record["sets"].items():
        d = entry["decisions"]
        shared = (f", {entry['reused']} of them from an earlier test set"
                  if entry.get("reused") else "")
        lines.append(f"{name}: {entry['images']} images{shared} (fixed design "
                     f"{entry['fixed_images']}); "
                     f"{d['precise']} precise, {d['imprecise']} imprecise, "
                     f"{d['undecided']} undecided, {d['no ball']} without a ball of "
                     f"{entry['pairs']} (cell, environment) pairs.")
    return lines
