"""A case study end to end for the notebooks: a thin facade over ``explorer.pipeline``.

The notebooks pick a scale and call these methods; each calls the cached steps of
``explorer run`` (``explorer.pipeline.run.CachedSteps``) with the same scale table
(``explorer.pipeline.scales``), so a notebook and ``explorer run SYSTEM --scale S --root R``
share their steps (the same hashes, the same folders under ``R/SYSTEM-S/steps``), and a
second run of a notebook reuses what the first made.

    >>> study = Study("gem", scale=notebook_scale())      # EXPLORER_NOTEBOOK_SCALE
    >>> study.make_data()          # train + the test sets, rendered and labelled
    >>> study.perceive()           # the CNN over every set
    >>> doc = study.abstraction("8x10", "V1")    # regression, Ipopt radius, certificate,
    >>> explorer = study.explorer("8x10", "V1")  #   precision per test set, CBMC (V1)

Nothing falls back silently: a CNN that does not load, a missing Ipopt or a missing CBMC is
an ``ExplorerError`` naming the fix (``explorer doctor`` checks all three).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import DEFAULT_FORM
from explorer.errors import ExplorerError
from explorer.pipeline.adaptive import AdaptiveDesign
from explorer.pipeline.cache import StepResult
from explorer.pipeline.run import CachedSteps, RunLog
from explorer.pipeline.scales import SCALE_NAMES, Scale, get_scale
from explorer.report import units

SCALE_VARIABLE = "EXPLORER_NOTEBOOK_SCALE"
JOBS_VARIABLE = "EXPLORER_NOTEBOOK_JOBS"
DEFAULT_JOBS = 2


def notebook_scale(default: str = "small") -> str:
    """The scale a notebook runs at: ``$EXPLORER_NOTEBOOK_SCALE`` or ``default``."""
    scale = os.environ.get(SCALE_VARIABLE, default).strip().lower() or default
    if scale not in SCALE_NAMES:
        raise ExplorerError(f"{SCALE_VARIABLE}={scale!r}: choose one of {', '.join(SCALE_NAMES)}")
    return scale


def notebook_jobs() -> int:
    """Local worker processes of a notebook's study: ``$EXPLORER_NOTEBOOK_JOBS`` or 2.
    1 runs every step in the notebook's own process (no worker to start), which is what a
    machine that already runs other work on every core wants."""
    text = os.environ.get(JOBS_VARIABLE, "").strip()
    if not text:
        return DEFAULT_JOBS
    if not text.isdigit() or int(text) < 1:
        raise ExplorerError(f"{JOBS_VARIABLE}={text!r}: a whole number of at least 1")
    return int(text)


def default_root() -> Path:
    """Where studies keep their outputs: ``$EXPLORER_STUDY_DIR`` or ``<repo>/out/studies``."""
    override = os.environ.get("EXPLORER_STUDY_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[2] / "out" / "studies"


@dataclass
class Study:
    """One system's study at one scale, its steps under ``folder / "steps"``.

    Args:
        system: ``"gem"`` or ``"agbot"``.
        scale: a scale of ``explorer.pipeline.scales`` (default ``notebook_scale()``).
        root: parent folder of the study folders (default ``default_root()``); the layout
            is ``explorer run --root``'s.
        overrides: scale fields to replace (``train_per_cell=40``...), as ``explorer run``'s
            ``--train-per-cell`` and ``--cbmc-cells`` do.
        jobs: local worker processes (never part of a step's hash; default
            ``notebook_jobs()``). With more than one, the kernel starts them at its first
            step and keeps them for every later one (``explorer.executor.keep_pools``).
        progress: show progress bars.
        model: the perception model, a SPEC of ``explorer.perception.models`` (ONNX,
            TorchScript, ``FILE.py:NAME``; None: the shipped CNN), as ``explorer run
            --model``: the data steps are shared with every other model's study, perception
            and what follows are the model's own.
        model_config: the description of an ONNX / TorchScript ``model`` (file, JSON, dict).
        form, level: the invariant form of every abstraction, as ``explorer run --form
            --level`` (``"decrease"``: the paper's; ``"sublevel"`` with a level or
            ``"auto"``); the data and perception steps are shared between the forms.
        certificate: ``"auto"`` or a cert.json, as ``explorer run --certificate``: every
            abstraction uses the sublevel form with the certificate's V and level ("auto":
            the run's cached certificate step synthesizes it).
        adaptive: the test sets' adaptive design, as ``explorer run --adaptive``
            (``explorer.pipeline.adaptive.AdaptiveDesign``; None: the fixed design): each
            test set is rendered where the envelope of the finest V1 abstraction is
            undecided, so that abstraction is made before the test sets.
    """

    system: str
    scale: str | None = None
    root: Path | None = None
    overrides: Mapping[str, Any] | None = None
    jobs: int = field(default_factory=notebook_jobs)
    progress: bool = True
    model: str | None = None
    model_config: Any = None
    form: str = DEFAULT_FORM
    level: str | float | None = None
    certificate: str | Path | None = None
    adaptive: AdaptiveDesign | None = None
    config: Scale = field(init=False)
    _results: dict[str, StepResult] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        from explorer.systems import get_system

        self.scale = self.scale or notebook_scale()
        self.config = get_scale(self.system, self.scale, dict(self.overrides or {}))
        self.root = Path(self.root) if self.root else default_root()
        self.folder = self.root / f"{get_system(self.system).name}-{self.scale}"
        self.steps = CachedSteps(self.system, self.config, self.folder / "steps",
                                 jobs=self.jobs, progress=self.progress,
                                 log=RunLog(quiet=True, announce=self.progress),
                                 model=self.model, model_config=self.model_config,
                                 form=self.form, level=self.level,
                                 certificate=self.certificate, adaptive=self.adaptive)
        self._model: Any = None

    # ------------------------------------------------------------------ what it holds
    @property
    def test_names(self) -> list[str]:
        return [t.name for t in self.config.test_sets]

    @property
    def sets(self) -> list[str]:
        return ["train", *self.test_names]

    def describe(self) -> str:
        c = self.config
        tests = ", ".join(f"{t.name} ({', '.join(t.env) or 'all environments'})"
                          for t in c.test_sets)
        per_test = (f"{c.test_per_cell} per test set" if self.adaptive is None else
                    f"adaptive test sets of at most {c.test_per_cell} per cell and "
                    f"environment, tau {self.adaptive.tau:g}")
        return (
            f"{self.system} at scale {self.scale}: partitions {', '.join(c.partitions)}; "
            f"samples drawn per cell of {c.data_partition} ({c.train_per_cell} train, "
            f"{per_test}); test sets {tests}; "
            f"invariants {', '.join(c.invariants)} ({self._form_text()}); CBMC on {_cbmc_cells(c.cbmc_cells)} of "
            f"each V1 abstraction; folder {self.folder}"
        )

    def _form_text(self) -> str:
        if str(self.certificate) == "auto":
            templates = ", ".join(self.steps.certificate_config()["templates"])
            return f"the sublevel form of a certificate synthesized from {templates}"
        if self.certificate is not None:
            return f"the sublevel form of the certificate {self.certificate}"
        if self.steps.form == DEFAULT_FORM:
            return "the paper's decrease form"
        level = self.steps.level
        return f"sublevel form, level {level if level == 'auto' else units.number(level)}"

    # ------------------------------------------------------------------ steps (cached)
    def _step(self, label: str, make) -> StepResult:
        if label not in self._results:
            if self.jobs > 1:
                from explorer.executor import keep_pools

                keep_pools()  # a cell runs a few steps: the workers outlive the call
            self._results[label] = make()
        return self._results[label]

    def _data(self, name: str) -> StepResult:
        if name == "train":
            return self._step("data train", self.steps.train_data)
        test = self.config.test_set(name)
        return self._step(f"data {name}", lambda: self.steps.test_data(test))

    def _samples(self, name: str) -> StepResult:
        if name != "train" and self.adaptive is not None:
            test = self.config.test_set(name)
            # the test sets before it, whose images it reuses, as explorer run does
            earlier = self.test_names[:self.test_names.index(name)]
            return self._step(f"adaptive {name}", lambda: self.steps.adaptive_test(
                test, self._step("envelope abstraction", lambda: self.steps.envelope_abstraction(
                    self._samples("train"))), None, [self._samples(n) for n in earlier]))
        label = "train" if name == "train" else f"test {name}"
        return self._step(f"perceive {name}",
                          lambda: self.steps.perceive(self._data(name), label))

    def _evaluated(self, partition: str, invariant: str) -> StepResult:
        def make() -> StepResult:
            settings = self.steps.abstract_settings(partition, invariant)
            abstract = self.steps.abstract(self._samples("train"), settings)
            tests = {name: self._samples(name) for name in self.test_names}
            return self.steps.evaluate(abstract, invariant, tests)

        return self._step(f"evaluate {partition} {invariant}", make)

    def make_data(self) -> dict[str, Path]:
        """Render and label the training set and every test set (resumes, cached); an
        adaptive test set is rendered and perceived in one step: its samples folder."""
        return {name: self._data(name).path("data") if name == "train" or self.adaptive is None
                else self._samples(name).path("samples") for name in self.sets}

    def perceive(self) -> dict[str, Path]:
        """The perception model (``model``, default the shipped CNN) over every set: samples
        folders with z filled in."""
        return {name: self._samples(name).path("samples") for name in self.sets}

    def samples_dir(self, name: str) -> Path:
        return self._samples(name).path("samples")

    def abstraction_path(self, partition: str, invariant: str | None = None) -> Path:
        """``abstraction.json`` of one partition and invariant, with precision per test set
        and (V1) CBMC results; computed on first use."""
        return self._evaluated(partition, self._invariant(invariant)).path("abstraction.json")

    def abstraction(self, partition: str, invariant: str | None = None) -> dict[str, Any]:
        from explorer.abstraction.model import read_abstraction

        return read_abstraction(self.abstraction_path(partition, invariant))

    def certificate_document(self) -> dict[str, Any]:
        """The cert.json of the study's certificate (synthesized on first use for "auto")."""
        import json

        if self.certificate is None:
            raise ExplorerError("this study has no certificate: Study(..., certificate='auto' "
                                "or a cert.json)")
        return json.loads(self.steps.certificate_document_text())

    def loop_folder(self, partition: str | None = None, invariant: str | None = None) -> Path:
        """The closed-loop step's folder (``explorer loop``: the real loop and the abstract
        ones) of one abstraction, by default the data partition's, which ``explorer run``
        loops too (the same step)."""
        evaluated = self._evaluated(partition or self.config.data_partition,
                                    self._invariant(invariant))
        return self._step(f"loop {evaluated.key}",
                          lambda: self.steps.closed_loop(evaluated)).path("loop")

    def abstractions(self, invariant: str | None = None) -> dict[str, dict[str, Any]]:
        """Every partition's abstraction for one invariant."""
        return {p: self.abstraction(p, invariant) for p in self.config.partitions}

    def _invariant(self, invariant: str | None) -> str:
        from explorer.systems import get_system

        return invariant or get_system(self.system).default_invariant

    # ------------------------------------------------------------------ results
    def summary(self, partition: str, invariant: str | None = None) -> dict[str, Any]:
        """Headline numbers of one abstraction, rounded (for checked notebook cells):
        certified cells, precision per test set, CBMC counts."""
        doc = self.abstraction(partition, invariant)
        radii = [c.get("radius") for c in doc["cells"]]
        out: dict[str, Any] = {
            "partition": partition,
            "invariant": doc["invariant"],
            "cells": len(radii),
            "certified": sum(1 for r in radii if r == "inf" or
                             (isinstance(r, (int, float)) and r > 0)),
        }
        for name, entry in (doc.get("precision") or {}).items():
            value = entry.get("value")
            out[f"precision_{name}"] = None if value is None else round(value, 2)
            if entry.get("design"):  # an adaptive test set's share: no uniform estimate
                out[f"precision_{name}_design"] = entry["design"]["design"]
        out["cbmc"] = dict(sorted(((doc.get("cbmc") or {}).get("counts") or {}).items()))
        return out

    def summary_text(self, invariants: Sequence[str] | None = None) -> str:
        """The headline numbers of every partition's abstraction, one line each, for people:
        "8x5 V1: 24 of 40 cells certified; precision all_roads 55 %, ...; CBMC 1 VERIFIED"."""
        lines = []
        for partition in self.config.partitions:
            for invariant in invariants or self.config.invariants:
                s = self.summary(partition, invariant)
                precision = ", ".join(
                    f"{name} {units.percent(s[f'precision_{name}'], 0)}"
                    + (" (adaptive images)" if s.get(f"precision_{name}_design") else "")
                    for name in self.test_names)
                cbmc = ", ".join(f"{n} {result}" for result, n in s["cbmc"].items()) or "not run"
                lines.append(f"{partition} {s['invariant']}: {s['certified']} of {s['cells']} "
                             f"cells certified; precision {precision}; CBMC {cbmc}")
        return "\n".join(lines)

    def ran(self, partition: str, invariant: str | None = None) -> dict[str, Any]:
        """What really ran for one abstraction (the notebooks assert on it): the CNN's
        weights, how many cells Ipopt gave an estimate, CBMC's version and counts."""
        from explorer.samples import read_manifest

        manifest = read_manifest(self.samples_dir("train"))
        doc = self.abstraction(partition, invariant)
        cbmc = doc.get("cbmc") or {}
        return {
            "cnn_weights": ((manifest.get("perception") or {}).get("model") or {}).get("sha256"),
            "ipopt_estimates": sum(1 for c in doc["cells"]
                                   if c.get("radius_estimate") is not None),
            "cbmc_version": cbmc.get("cbmc"),
            "cbmc_counts": dict(cbmc.get("counts") or {}),
        }

    def cbmc_table(self, partition: str, invariant: str | None = None) -> list[dict[str, Any]]:
        """Per checked cell: index, radius, CBMC result, seconds, counterexample kind."""
        doc = self.abstraction(partition, invariant)
        rows = []
        for cell in doc["cells"]:
            record = cell.get("cbmc")
            if not record:
                continue
            example = record.get("counterexample") or {}
            rows.append({
                "cell": tuple(cell["index"]),
                "radius": cell.get("radius"),
                "result": record.get("result"),
                "property": record.get("property"),
                "seconds": record.get("seconds"),
                "counterexample": example.get("replay") if example else None,
            })
        return rows

    def envelope(self, partition: str, invariant: str | None = None,
                 test_set: str | None = None, **settings: Any) -> Path:
        """The operating envelope of one abstraction from a test set's perceived images
        (``explorer envelope --pool``: nothing rendered; default the first test set), in
        ``folder/envelope/<partition>-<invariant>-<test set>-<key>`` (the key: a hash of
        the abstraction file and the settings); its folder, for ``explorer(..., envelope=)``. ``settings``: ``EnvelopeConfig``'s (tau,
        alpha, budget, rule, seed, batch). A second call finds it done."""
        from explorer.envelope import EnvelopeConfig, run_envelope
        from explorer.envelope.study import file_hash

        path = self.abstraction_path(partition, invariant)
        name = test_set or self.test_names[0]
        if name not in self.test_names:
            raise ExplorerError(f"unknown test set {name!r}; this study has "
                                f"{', '.join(self.test_names)}")
        config = EnvelopeConfig(**settings).checked()
        key = json.dumps([file_hash(path), asdict(config)], sort_keys=True)
        digest = hashlib.sha256(key.encode()).hexdigest()[:12]
        out = (self.folder / "envelope"
               / f"{partition}-{self._invariant(invariant)}-{name}-{digest}")
        run_envelope(path, self.samples_dir(name), out, config, progress=self.progress)
        return out

    # ------------------------------------------------------------------ scenes, exploring
    def scene_images(self, state: Sequence[float] | None = None) -> dict[str, np.ndarray]:
        """One camera image per environment value (the scene's worlds)."""
        from explorer.scene import load_scene
        from explorer.systems import get_system, require_scene

        scene = load_scene(require_scene(get_system(self.system), "Study.scene_images"))
        state = state if state is not None else (5.0, 0.3, 0.05)
        return {env: scene.render(state, env, 0) for env in scene.space.labels()}

    def explorer(self, partition: str, invariant: str | None = None, **kwargs: Any):
        """A ``CellExplorer`` on this study's abstraction with its test sets."""
        from explorer.perception import LanePipeline
        from explorer.ui.app import PREFETCH_CELLS
        from explorer.ui.panel import CellExplorer

        doc = self.abstraction_path(partition, invariant)  # a path: the report names it
        tests = {name: self.samples_dir(name) for name in self.test_names}
        kwargs.setdefault("train", self.samples_dir("train"))
        if "perceive" not in kwargs:
            kwargs["perceive"], kwargs["perceive_label"] = self.perceive_in_loop()
        pipe = self.perception_model().pipeline
        if "images" not in kwargs and isinstance(pipe, LanePipeline):
            # The lane pipeline's own detections drawn on each image (one CNN pass each).
            from explorer.ui.images import DetectedLinesImages, thumbnail_size

            kwargs["images"] = DetectedLinesImages(self.system, pipe,
                                                   thumbnail_size(self.system))
        kwargs.setdefault("trajectory_mode", "background")  # the panel first, runs after
        kwargs.setdefault("prefetch", PREFETCH_CELLS)
        return CellExplorer(doc, tests, **kwargs)

    def heatmaps(
        self,
        invariants: Sequence[str] | None = None,
        test_sets: Sequence[str] | None = None,
        title: str | None = None,
    ):
        """The paper's heatmap grid: rows test sets (x invariants), columns partitions."""
        from explorer.abstraction.model import Abstraction
        from explorer.ui.heatmap_widget import heatmap_grid

        invariants = list(invariants or self.config.invariants[:1])
        test_sets = list(test_sets or self.test_names)
        docs = [
            Abstraction.load(self.abstraction(p, inv))
            for inv in invariants
            for p in self.config.partitions
        ]
        if len(invariants) == 1:
            return heatmap_grid(docs, test_sets, title=title)
        # Several invariants: one row per invariant, of the first test set.
        import matplotlib.pyplot as plt

        cols = len(self.config.partitions)
        with plt.ioff():
            fig = plt.figure(
                figsize=(3.6 * cols + 0.6, 2.9 * len(invariants)), layout="constrained"
            )
        sub = fig.subfigures(len(invariants), 1, squeeze=False)
        for r in range(len(invariants)):
            heatmap_grid(docs[r * cols : (r + 1) * cols], test_sets[:1], figure=sub[r, 0])
        if title:
            fig.suptitle(title, fontsize=10)
        return fig

    def perceive_in_loop(self, env: str | None = None):
        """(``states -> percepts``, label) for closed-loop runs: render + the CNN."""
        from explorer.ui.app import perceive_in_loop

        return perceive_in_loop(self.system, env=env, model=self.perception_model)

    def perception_model(self) -> Any:
        """The study's perception model (``explorer.perception.models``), loaded once."""
        if self._model is None:
            from explorer.perception.models import load_model

            self._model = load_model(self.system, self.model, config=self.model_config)
        return self._model


def _cbmc_cells(count: int | None) -> str:
    return "every certified cell" if count is None else f"{count} cell(s)"
