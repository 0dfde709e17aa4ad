"""The study's steps as typed Python functions (no argv, no parser).

The command modules in ``explorer.cli`` parse their arguments and call these; the cached
pipeline (``explorer.pipeline.run``), behind ``explorer run`` and the notebooks' ``Study``,
calls the same ones. Steps that already have a typed home are called there directly
(``explorer.data.generate``, ``explorer.perception.infer.perceive_dataset``,
``explorer.verify.verify_abstraction``, ``explorer.closedloop.runner.run_loops``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from explorer.abstraction.certify import DEFAULT_ATOL, DEFAULT_MAX_BOXES, DEFAULT_RTOL
from explorer.abstraction.engine import DEFAULT_SEED, DEFAULT_STARTS
from explorer.abstraction.refine import DEFAULT_FRACTION
from explorer.abstraction.regression import MIN_SAMPLES
from explorer.errors import ExplorerError

if TYPE_CHECKING:
    from explorer.systems import System

# Fields of AbstractSettings that every abstract step's cache key holds; the others enter
# the key only when they differ from their default, so a new setting with a default keeps
# the keys of the runs made before it.
_KEYED_ALWAYS = ("partition", "invariant", "norm", "starts", "seed")


@dataclass(frozen=True)
class AbstractSettings:
    """Everything that decides an abstraction besides its samples and system.

    ``partition`` / ``invariant`` None: the system's finest partition / default invariant
    (``resolved``).
    """

    partition: str | None = None
    invariant: str | None = None
    norm: str = "l2"
    starts: int = DEFAULT_STARTS
    seed: int = DEFAULT_SEED
    min_samples: int = MIN_SAMPLES
    refine: int = 0  # adaptive refinement rounds
    refine_fraction: float = DEFAULT_FRACTION
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    max_boxes: int = DEFAULT_MAX_BOXES
    form: str = "decrease"  # invariant form: decrease (the paper's) or sublevel
    level: str | float | None = None  # sublevel only: c, or "auto" (None: auto)
    # a cert.json document as sorted JSON text (its content, not its path, keys the cache):
    # the sublevel form with the certificate's V and level
    certificate: str | None = None

    def resolved(self, system: System) -> AbstractSettings:
        """A copy with the defaults filled in and every value checked."""
        from explorer.abstraction.problem import check_norm

        invariant = self.invariant or system.default_invariant
        system.check_invariant(invariant)
        return replace(self, partition=self.partition or system.partitions[-1],
                       invariant=invariant, norm=check_norm(self.norm))

    def cache_config(self) -> dict[str, Any]:
        """The abstract step's configuration for its cache key (see ``_KEYED_ALWAYS``)."""
        default = AbstractSettings()
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name in _KEYED_ALWAYS or getattr(self, f.name) != getattr(default, f.name)}


def abstract(samples: str | Path, out: str | Path, settings: AbstractSettings, *,
             system: str | None = None, jobs: int = 2, scheduler: str | None = None,
             progress: bool = True) -> dict[str, Any]:
    """``explorer abstract``: regression, Ipopt radius and certificate per cell of the
    samples' training pairs; writes ``out`` (validated, atomic) and returns the document.

    ``system``: a ``--system`` spec, checked against the samples' manifest (default: the
    system the manifest records).
    """
    from explorer.abstraction.engine import compute_abstraction
    from explorer.abstraction.model import write_abstraction
    from explorer.abstraction.refine import refine
    from explorer.abstraction.training import training_pairs
    from explorer.partition import uniform_grid
    from explorer.samples import read_samples

    samples_table, manifest = read_samples(samples)
    resolved = resolve_system(system, manifest)
    settings = settings.resolved(resolved)
    if jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, got {jobs}")
    partition = uniform_grid(resolved.domain, settings.partition)
    states, zstar, z, excluded = training_pairs(samples_table)
    form = _form(resolved, settings)
    engine = {"invariant": settings.invariant, "norm": settings.norm, "form": form,
              "starts": settings.starts, "seed": settings.seed,
              "min_samples": settings.min_samples, "rtol": settings.rtol, "atol": settings.atol,
              "max_boxes": settings.max_boxes, "jobs": jobs, "scheduler": scheduler}
    bar = _Bar(len(partition.cells), progress)
    try:
        document = compute_abstraction(resolved, partition, zstar, z, states,
                                       progress=bar.update_to, **engine)
        if settings.refine:
            document, partition = refine(
                document, partition, zstar, z, states, rounds=settings.refine,
                fraction=settings.refine_fraction, progress=bar.write, **engine,
            )
    finally:
        bar.close()
    document["samples"] = {
        "path": str(Path(samples).resolve()),
        "hash": manifest.get("content_hash"),
        "split": "train",
        "n_train": int(states.shape[0]),
        "excluded": excluded,
    }
    record = perception_record(manifest)
    if record is not None:
        document["perception"] = record  # what made the percepts
    document["versions"] = _versions()
    write_abstraction(out, document)
    return document


def _form(system: System, settings: AbstractSettings):
    """The invariant form of the settings: the certificate's when one is given."""
    from explorer.abstraction.invariant_form import make_form

    if settings.certificate is None:
        return make_form(system, settings.invariant, settings.form, settings.level)
    from explorer.abstraction.synthesis.record import certificate_entry

    if settings.form not in ("decrease", "sublevel"):  # decrease: the unset default
        make_form(system, settings.invariant, settings.form)  # the one-line error
    entry = certificate_entry(json.loads(settings.certificate), system, "--certificate")
    return make_form(system, settings.invariant, "sublevel", settings.level, certificate=entry)


def perception_record(manifest: dict[str, Any]) -> dict[str, Any] | None:
    """The model record (``explorer.perception.models.ModelSource.record``) of a samples
    manifest, None when it names none. Manifests written before model records (before
    2026-12-17 03:09) hold the shipped CNN's architecture under "model" and its weights'
    sha256 beside it: they become the shipped model's record."""
    from explorer.perception.models import DEFAULT_MODEL

    perception = manifest.get("perception")
    if not isinstance(perception, dict) or not perception.get("model"):
        return None
    model = perception["model"]
    if model.get("kind") in ("shipped", "onnx", "torchscript", "python", "stand-in"):
        return model
    system = perception.get("system")
    return {"kind": "shipped", "source": DEFAULT_MODEL.get(system, str(system)),
            "sha256": perception.get("weights_sha256"), "architecture": model,
            "input": perception.get("input")}


def precision(abstraction: str | Path, samples: str | Path, name: str, heatmap: str | Path,
              *, split: str = "test", env: str | None = None,
              system: str | None = None) -> dict[str, Any]:
    """``explorer precision``: per cell, the share of the samples' pairs (of ``split`` and
    ``env``) inside the cell's certified ball; written into ``abstraction`` (atomically,
    validated) with the heatmap PNG. Returns the summary ``precision[name]``.

    ``system``: a ``--system`` spec (default: the system the abstraction records); the
    samples must be of the same system."""
    from explorer.abstraction.model import read_abstraction, write_abstraction
    from explorer.abstraction.precision import (
        add_precision,
        cell_precision,
        check_name,
        select_rows,
    )
    from explorer.report.precision_maps import write_heatmap
    from explorer.samples import read_samples
    from explorer.systems import system_for_document

    name = check_name(name)
    document = read_abstraction(abstraction)
    samples_table, manifest = read_samples(samples)
    resolved = system_for_document(document, system, "the abstraction")
    if manifest.get("system") is not None:  # the samples must be of the same system
        resolve_system(resolved.source or resolved.name, manifest)
    table = select_rows(samples_table, split, env)
    per_cell = cell_precision(document, table.states(), table.ground_truth(), table.percepts(),
                              table.flag)
    meta = {
        "split": split,
        "env": env,
        "samples": {"path": str(Path(samples).resolve()), "hash": manifest.get("content_hash")},
        "heatmap": str(Path(heatmap).resolve()),
    }
    if manifest.get("test_design"):  # an adaptive test set: its share is no uniform estimate
        meta["design"] = manifest["test_design"]
    summary = add_precision(document, name, per_cell, meta)
    write_heatmap(document, name, heatmap)
    write_abstraction(abstraction, document)
    return summary


def largest_radius_cells(document: dict[str, Any], count: int | None) -> list[str]:
    """Indices ("3,4", or longer for refined cells) of the ``count`` cells with the largest
    finite certified radius (None: every cell with a positive one), largest first."""
    from explorer.abstraction.model import parse_radius

    radii = [(parse_radius(c.get("radius")), c) for c in document["cells"]]
    ranked = sorted(((r, c) for r, c in radii if r is not None and 0 < r < math.inf),
                    key=lambda pair: -pair[0])
    chosen = ranked if count is None else ranked[:count]
    return [",".join(str(k) for k in c["index"]) for _, c in chosen]


def decided_cbmc_records(documents: Iterable[str | Path]) -> dict[tuple[int, ...], dict]:
    """Each cell's decided CBMC record (VERIFIED or FAILED) in ``documents``, abstraction
    files of one abstraction, by cell index: the first document that has one gives it.
    Files that are missing or do not read are skipped (they only save work)."""
    from explorer.abstraction.model import read_abstraction
    from explorer.verify import DECIDED

    records: dict[tuple[int, ...], dict] = {}
    for path in documents:
        try:
            cells = read_abstraction(path, check=False).get("cells", [])
        except ExplorerError:
            continue
        for cell in cells:
            record = cell.get("cbmc") if isinstance(cell, dict) else None
            if isinstance(record, dict) and record.get("result") in DECIDED:
                records.setdefault(tuple(cell["index"]), record)
    return records


def verify_largest(abstraction: str | Path, count: int | None, *, timeout: float,
                   jobs: int = 2, scheduler: str | None = None,
                   earlier: Mapping[tuple[int, ...], dict] | None = None,
                   ) -> dict[str, Any] | None:
    """CBMC on the ``count`` cells with the largest certified radius (None: all of them);
    the results go into ``abstraction``. Returns the run's summary, None when no cell has a
    certified ball. A missing CBMC is an error (``MissingToolError``).

    ``earlier``: decided records of the same abstraction's cells (``decided_cbmc_records``),
    copied into the cells to check that have none before CBMC runs. ``explorer verify``
    reuses a record only where its key (harness text, CBMC options, time limit, split) is
    that of the run it would make; any other is checked again. Cells not checked here get
    no record, so none is left unchecked from an older harness."""
    from explorer.abstraction.model import read_abstraction, write_abstraction
    from explorer.verify import select_cells, verify_abstraction

    document = read_abstraction(abstraction)
    cells = largest_radius_cells(document, count)
    if not cells:
        return None
    earlier = earlier or {}
    carried = [cell for cell in select_cells(document, cells)
               if "cbmc" not in cell and tuple(cell["index"]) in earlier]
    for cell in carried:
        cell["cbmc"] = earlier[tuple(cell["index"])]
    if carried:
        write_abstraction(abstraction, document)
    return verify_abstraction(abstraction, cells=cells, timeout=timeout, jobs=jobs,
                              scheduler=scheduler)


def resolve_system(requested: str | None, manifest: dict[str, Any]) -> System:
    """The system of a samples folder: the one its manifest records, or ``requested`` (a
    ``--system`` spec), which must define the same system."""
    from explorer.systems import system_for_document

    return system_for_document(manifest, requested, "the samples")


def dataset_line(dataset: Any) -> str:
    """What ``explorer.data.generate`` did, in one line (``explorer data`` prints it)."""
    counts = dataset.manifest["counts"]
    done = ("already complete" if not dataset.rendered_cells else
            f"rendered {len(dataset.rendered_cells)} cells, reused {len(dataset.skipped_cells)}")
    return f"{dataset.folder}: {counts['samples']} samples in {counts['cells']} cells ({done})"


class _Bar:
    """The per-cell progress bar of ``abstract`` (tqdm on stderr; off when not wanted)."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm.auto import tqdm  # notebook bars in Jupyter, text bars elsewhere

        self._bar = tqdm(total=total, desc="cells", unit="cell", file=sys.stderr,
                         disable=None if enabled else True, leave=False)

    def update_to(self, done: int, total: int) -> None:
        self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def write(self, text: str) -> None:
        self._bar.write(text, file=sys.stderr)

    def close(self) -> None:
        self._bar.close()


def _versions() -> dict[str, str]:
    import numpy
    import pyomo.version

    from explorer import __version__

    out = {"explorer": __version__, "numpy": numpy.__version__,
           "pyomo": pyomo.version.version}
    try:
        import cyipopt

        out["ipopt"] = ".".join(str(p) for p in cyipopt.IPOPT_VERSION)
    except ImportError:
        pass
    return out
