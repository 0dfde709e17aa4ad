"""``explorer run``: the whole study of one system, step by step, each step cached.

The steps (``CachedSteps``) call the typed step functions (``explorer.pipeline.steps`` and
the stages' own entry points), each with its output in a folder named by content hash
(``explorer.pipeline.cache``):

    data (train, and one per test set)  ->  perceive (the CNN fills z)
        [--adaptive: no test data step; each test set is an adaptive-test step after the
         finest abstraction, rendering only where its envelope is undecided:
         ``explorer.pipeline.adaptive``]
        [certificate (--certificate auto: the invariant set's V, synthesized)]
        ->  abstract (every partition x invariant: regression, Ipopt radius, certificate)
        ->  evaluate (precision for every test set, heatmaps, CBMC on the chosen cells)
        ->  closed loop (the first invariant's abstraction of the data partition, V1 for the
            built-ins: real CNN loop, abstract loops)
        ->  report (one self-contained HTML page)

The notebooks' ``explorer.ui.study.Study`` calls the same ``CachedSteps`` with the same
scale table (``explorer.pipeline.scales``), so both give the same step hashes.

A re-run with nothing changed is all cache hits; a killed run resumes inside the folder of
the step it was in.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from explorer.abstraction.invariant_form import DEFAULT_FORM, check_form
from explorer.abstraction.synthesis.checker import DEFAULT_MARGIN
from explorer.abstraction.synthesis.learner import (
    DEFAULT_GENERATIONS,
    DEFAULT_ROUNDS,
    DEFAULT_SEED,
)
from explorer.abstraction.synthesis.templates import DEFAULT_TEMPLATES
from explorer.errors import ExplorerError
from explorer.pipeline import steps
from explorer.pipeline.adaptive import (
    DESIGN,
    STEP,
    AdaptiveDesign,
    design_record,
    samples_manifest,
)
from explorer.pipeline.cache import COMPLETE, StepResult, run_step
from explorer.pipeline.scales import Scale, TestSet, get_scale
from explorer.recorded_paths import recorded_path, run_relative

LOOP_MODES = "real,random,adversarial,perfect"
CERTIFICATE_SYNTHESIS: dict[str, Any] = {
    "templates": list(DEFAULT_TEMPLATES), "margin": DEFAULT_MARGIN, "seed": DEFAULT_SEED,
    "rounds": DEFAULT_ROUNDS, "generations": DEFAULT_GENERATIONS,
}
"""``explorer run --certificate auto``: the options of ``explorer certificate``'s defaults."""


@dataclass
class RunLog:
    """What each step did (shown as it goes and written to ``run.json``)."""

    steps: list[dict[str, Any]] = field(default_factory=list)
    quiet: bool = False
    announce: bool = False  # a line on stdout as a step starts computing (notebooks)

    def computing(self, label: str, folder: Path) -> None:
        """Tell that a step is being computed (it was not cached): a notebook's Run All
        shows what the minutes go to."""
        if self.announce:
            print(f"computing {label} ({folder.name}) ...", flush=True)

    def add(self, result: StepResult, label: str) -> StepResult:
        # what building the step took, also when this call found it cached
        built = json.loads(result.path(COMPLETE).read_text()).get("seconds", result.seconds)
        self.steps.append({"step": label, "folder": str(result.folder),
                           "cached": result.cached, "seconds": round(result.seconds, 2),
                           "built_seconds": round(float(built), 2)})
        if not self.quiet:
            state = "cached" if result.cached else f"{result.seconds:7.1f} s"
            print(f"[run] {label:<40} {state}  {result.folder.name}", file=sys.stderr,
                  flush=True)
        return result


@dataclass
class CachedSteps:
    """The study's steps for one system and scale, cached under ``root``.

    Args:
        system: the case study.
        settings: its scale's entry (``explorer.pipeline.scales.get_scale``).
        root: the steps folder (``<runs>/<system>-<scale>/steps``).
        jobs, scheduler: how per-cell work runs (local processes or a Dask scheduler);
            never part of a step's hash (results are the same either way).
        progress: progress bars of the long steps.
        model, model_config: the perception model (``explorer perceive --model SPEC``;
            None: the shipped CNN). Its content (``ModelSource.content_key``: kind, sha256,
            input; never its path) is part of the perceive steps' keys: another model
            recomputes perception and every step after it, and nothing else; the same file
            at another path is the same model.
        form, level: the invariant form of every abstraction (``explorer abstract --form
            --level``); part of the abstract steps' keys only when not the paper's form, so
            the data and perception steps (and the paper form's steps) are shared.
        certificate: "auto" (a ``certificate`` step synthesizes one, ``explorer
            certificate`` with ``CERTIFICATE_SYNTHESIS``, keyed by the system's definition
            hash and those options), a cert.json path, or None; every abstraction then uses
            the sublevel form with its V and level, and its content (not its path) is part
            of the abstract steps' keys.
        adaptive: the test sets' design (``explorer.pipeline.adaptive``): None, the fixed
            design (``test_per_cell`` images per cell, a data and a perceive step each); an
            ``AdaptiveDesign``, an adaptive-test step each, rendering where the envelope of
            the finest abstraction is undecided (in a sublevel form, states drawn in its Inv).
    """

    system: str
    settings: Scale
    root: Path
    jobs: int = 2
    scheduler: str | None = None
    progress: bool = False
    log: RunLog = field(default_factory=RunLog)
    model: str | None = None
    model_config: Any = None
    form: str = DEFAULT_FORM
    level: str | float | None = None
    certificate: str | Path | None = None
    adaptive: AdaptiveDesign | None = None

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise ExplorerError(f"--jobs must be at least 1, got {self.jobs}")
        if self.adaptive is not None:
            self.adaptive.envelope_config(self.settings.test_per_cell, self.settings.seed)
        self.level = self._checked_level()
        self.root = Path(self.root)
        self.certificate_text = self._checked_certificate()
        self.model_record: dict[str, Any] | None = None
        if self.model is None:
            if self.model_config is not None:
                raise ExplorerError("--model-config describes a --model; give the model too")
            return
        from explorer.perception.models import resolve

        source = resolve(self.system, self.model, config=self.model_config)
        self.model_record = source.content_key()
        # as the workers and the loop's command line take them: the SPEC and JSON text
        self.model = source.spec
        self.model_config = None if source.config is None else \
            json.dumps(source.config, sort_keys=True)

    def _checked_level(self) -> str | float | None:
        """The level as the abstract steps' keys hold it ("auto" or a float), checked for
        every invariant of the scale before any step runs (a bad --level fails in seconds,
        not after hours of perception)."""
        from explorer.abstraction.invariant_form import make_form
        from explorer.systems import get_system

        check_form(self.form)
        if self.form == DEFAULT_FORM:
            if self.level is not None:
                raise ExplorerError("--level applies to --form sublevel only")
            return None
        level = "auto" if self.level in (None, "auto") else self.level
        system = get_system(self.system)
        for invariant in self.settings.invariants:
            checked = make_form(system, invariant, self.form, level)
            if level != "auto":
                level = checked.level  # a float, as the document records it
        return level

    def _run(self, name: str, config: Any, upstream: list[StepResult], build: Any,
             label: str) -> StepResult:
        """``run_step``, told to the log: as the step starts computing and when it is done."""
        def announced(folder: Path) -> None:
            self.log.computing(label, folder)
            build(folder)

        return self.log.add(run_step(self.root, name, config, upstream, announced), label)

    def _name(self) -> str:
        """The system's name, as the keys of the steps after data hold it (its definition
        reaches them through the data step's key; a source path never does)."""
        from explorer.systems import get_system

        return get_system(self.system).name

    def _checked_certificate(self) -> str | None:
        """A given cert.json's content as sorted JSON text, checked against the system
        before any step runs (None for none or "auto": the certificate step makes it)."""
        if self.certificate is None:
            return None
        if self.form != DEFAULT_FORM or self.level is not None:
            raise ExplorerError("a certificate brings its own form and level: give no "
                                "--form or --level with --certificate")
        if str(self.certificate) == "auto":
            return None
        from explorer.abstraction.synthesis.record import certificate_entry
        from explorer.samples import read_json_object
        from explorer.systems import get_system

        document = read_json_object(self.certificate)
        certificate_entry(document, get_system(self.system), str(self.certificate))
        return json.dumps(document, sort_keys=True)

    def certificate_config(self) -> dict[str, Any]:
        """The certificate step's key: the system's definition hash and the synthesis
        options (so a changed system or option synthesizes again, nothing else does)."""
        from explorer.systems import definition_hash, get_system

        return {"system": self._name(), "definition": definition_hash(get_system(self.system)),
                **CERTIFICATE_SYNTHESIS}

    def synthesize_certificate(self) -> StepResult:
        """``explorer certificate``: the invariant certificate every abstraction uses."""
        from explorer.abstraction.synthesis import synthesize, write_certificate
        from explorer.abstraction.synthesis.record import certificate_document
        from explorer.systems import get_system

        options = {k: v for k, v in CERTIFICATE_SYNTHESIS.items() if k != "templates"}
        templates = CERTIFICATE_SYNTHESIS["templates"]

        def build(folder: Path) -> None:
            system = get_system(self.system)
            found = synthesize(system, templates, **options)
            write_certificate(folder / "cert.json",
                              certificate_document(system, found, options["seed"]))
            print(f"certificate: {found.candidate.label()} <= {found.level:.6g}, "
                  f"{found.share:.1%} of D", flush=True)

        return self._run("certificate", self.certificate_config(), [], build, "certificate")

    def certificate_document_text(self) -> str | None:
        """The certificate of the run as sorted JSON text (synthesized on first use for
        "auto"); None without one."""
        if self.certificate is None:
            return None
        if self.certificate_text is None:
            step = self.synthesize_certificate()
            self.certificate_text = json.dumps(
                json.loads(step.path("cert.json").read_text()), sort_keys=True)
        return self.certificate_text

    # ------------------------------------------------------------------ data
    def data_config(self, split: str, per_cell: int, env: tuple[str, ...] = (), *,
                    images: bool = False) -> dict[str, Any]:
        """The data step's key. It holds the digest of the system's definition
        (``explorer.systems.definition_hash``), never where the system was loaded from: an
        edited system makes new data and, through the upstream keys, new perception,
        abstractions and everything after them, instead of serving results of the old one."""
        from explorer.systems import definition_hash, get_system

        s = self.settings
        system = get_system(self.system)
        return {"system": system.name, "definition": definition_hash(system),
                "partition": s.data_partition, "split": split, "per_cell": per_cell,
                "seed": s.seed, "env": list(env), "image_size": s.image_size,
                "images": images}

    def data(self, split: str, per_cell: int, env: tuple[str, ...] = (), *,
             images: bool = False) -> StepResult:
        """Render and label one set (``explorer.data.generate``)."""
        from explorer.data import DataConfig, generate

        s = self.settings
        config = self.data_config(split, per_cell, env, images=images)
        data_config = DataConfig(
            system=self.system, partition=s.data_partition, per_cell=per_cell, split=split,
            seed=s.seed, env=",".join(env) if env else None,
            image_size=_image_size(s.image_size), images=images,
            # a test set's images are rendered where they are perceived; nothing reads
            # thumbnails of them, so none are rendered (not part of the step's key)
            thumbnails=0 if split == "test" else DataConfig.thumbnails,
        )

        def build(folder: Path) -> None:
            dataset = generate(data_config, folder / "data", jobs=self.jobs,
                               scheduler=self.scheduler, progress=self.progress)
            print(steps.dataset_line(dataset), flush=True)

        label = f"data {split}" + (f" ({', '.join(env)})" if env else "")
        return self._run("data", config, [], build, label)

    def train_data(self, *, images: bool = False) -> StepResult:
        return self.data("train", self.settings.train_per_cell, images=images)

    def test_data(self, test: TestSet) -> StepResult:
        return self.data("test", self.settings.test_per_cell, test.env)

    def test_samples(self, test: TestSet, weights: StepResult | None,
                     decided_on: StepResult | None,
                     earlier: Sequence[StepResult] = ()) -> StepResult:
        """The perceived test set (its ``samples`` folder): of the fixed design (data, then
        perceive) or, with ``adaptive``, the adaptive-test step on ``decided_on``, the
        abstract step of ``envelope_abstraction``, reusing the images of the ``earlier``
        adaptive test sets where their environments overlap."""
        if self.adaptive is None:
            return self.perceive(self.test_data(test), f"test {test.name}", weights)
        assert decided_on is not None
        return self.adaptive_test(test, decided_on, weights, earlier)

    def envelope_abstraction(self, train_samples: StepResult) -> StepResult:
        """The abstract step the adaptive design decides on: the data partition's (the
        finest) abstraction of the first invariant (V1 for the built-ins). In a sublevel
        form its states are drawn in that abstraction's Inv (``explorer.envelope.render``)."""
        s = self.settings
        return self.abstract(train_samples, self.abstract_settings(s.data_partition,
                                                                   s.invariants[0]))

    def adaptive_test(self, test: TestSet, abstract: StepResult,
                      weights: StepResult | None = None,
                      earlier: Sequence[StepResult] = ()) -> StepResult:
        """One test set of the adaptive design: ``explorer.envelope``'s rounds on
        ``abstract``'s abstraction, rendering and perceiving where a (cell, environment)
        pair is undecided, at most ``test_per_cell`` images a pair. The step folder holds
        ``samples`` (the images, a samples folder), ``envelope.json``, ``envelope.csv``,
        the maps and ``state.json`` (a killed step resumes from it). An image that one of
        the ``earlier`` adaptive test steps holds (the same seed: the same state and scene)
        is taken from it, not rendered again: the GEM's two-lane images are a part of its
        all-roads ones."""
        from explorer.abstraction.model import Abstraction
        from explorer.envelope import run_envelope
        from explorer.envelope.render import RenderSource
        from explorer.report.envelope_maps import write_envelope_maps

        assert self.adaptive is not None
        s = self.settings
        document = abstract.path("abstraction.json")
        envelope = self.adaptive.envelope_config(s.test_per_cell, s.seed)
        config = {"system": self._name(), **self.adaptive.step_config(envelope, document,
                                                                      test.env)}
        if self.model_record is not None:
            config["model"] = self.model_record
        if s.image_size is not None:
            config["image_size"] = s.image_size

        def build(folder: Path) -> None:
            source = RenderSource(
                list(test.env) or None, model=self.model, model_config=self.model_config,
                weights=str(weights.path("weights")) if weights else None,
                image_size=_image_size(s.image_size), jobs=self.jobs,
                scheduler=self.scheduler, folder="samples",
                manifest=samples_manifest(envelope, test.env),
                reuse=tuple(step.path("samples") for step in earlier))
            result = run_envelope(document, source, folder, envelope, progress=self.progress)
            write_envelope_maps(result.document, Abstraction.read(document), folder)
            totals = result.document["totals"]
            print(f"adaptive test {test.name}: {totals['images']} images; "
                  f"{totals['precise']} precise, {totals['imprecise']} imprecise, "
                  f"{totals['undecided']} undecided, {totals['no ball']} without a ball",
                  flush=True)

        upstream = [abstract] + ([weights] if weights else []) + list(earlier)
        return self._run(STEP, config, upstream, build, f"adaptive test {test.name}")

    # ------------------------------------------------------------------ perception
    def train(self, data: StepResult) -> StepResult:
        """Train the CNN on ``data`` (instead of the shipped weights)."""
        from explorer.perception import passive_openmp

        def build(folder: Path) -> None:
            passive_openmp()  # before torch is imported
            from explorer.perception.train import load_config, train

            config = load_config(self.system)
            config["source"] = recorded_path(config["source"])
            # relative folders: the weights' description names no folder of this machine
            train(config, run_relative(folder / "weights"),
                  data_dir=run_relative(data.path("data")), progress=self.progress,
                  system=self.system)

        return self._run("train", {"system": self._name()}, [data], build, "train")

    def perceive(self, data: StepResult, label: str,
                 weights: StepResult | None = None) -> StepResult:
        """The CNN over one set: ``weights`` a ``train`` step's, None the shipped weights."""
        from explorer.perception import passive_openmp

        config = {"system": self._name(), "weights": weights.key if weights else "shipped"}
        if self.model_record is not None:
            if weights:
                raise ExplorerError("--train trains the shipped CNN; it does not go with --model")
            config["model"] = self.model_record

        def build(folder: Path) -> None:
            passive_openmp()
            from explorer.perception import perceive_dataset

            perceive_dataset(self.system, data.path("data"), folder / "samples",
                             model=self.model, model_config=self.model_config,
                             weights=weights.path("weights") if weights else None,
                             jobs=self.jobs, scheduler=self.scheduler,
                             progress=self.progress)

        upstream = [data] + ([weights] if weights else [])
        return self._run("perceive", config, upstream, build, f"perceive {label}")

    # ------------------------------------------------------------------ abstraction
    def abstract_settings(self, partition: str, invariant: str) -> steps.AbstractSettings:
        s = self.settings
        return steps.AbstractSettings(partition=partition, invariant=invariant,
                                      starts=s.starts, seed=s.seed, max_boxes=s.max_boxes,
                                      form=self.form, level=self.level,
                                      certificate=self.certificate_document_text())

    def abstract(self, samples: StepResult, settings: steps.AbstractSettings) -> StepResult:
        """One abstraction of the training samples (``steps.abstract``)."""
        from explorer.systems import get_system

        settings = settings.resolved(get_system(self.system))

        def build(folder: Path) -> None:
            steps.abstract(samples.path("samples"), folder / "abstraction.json", settings,
                           system=self.system, jobs=self.jobs, scheduler=self.scheduler,
                           progress=self.progress)

        return self._run("abstract", settings.cache_config(), [samples], build,
                         f"abstract {settings.partition} {settings.invariant}")

    def evaluate_config(self, invariant: str, test_names: Iterable[str]) -> dict[str, Any]:
        """The evaluate step's key: its test sets and CBMC settings and, where it runs CBMC,
        the fingerprint of the harness generator (``explorer.verify.generator_fingerprint``),
        so that a changed encoding checks the cells again. Without CBMC the key is as
        before, and so are the cached steps."""
        from explorer.systems import get_system

        s = self.settings
        cbmc_cells = s.cbmc_cells if invariant == get_system(self.system).default_invariant \
            else 0
        config = {"tests": sorted(test_names), "cbmc_cells": cbmc_cells,
                  "cbmc_timeout": s.cbmc_timeout}
        if cbmc_cells != 0:
            from explorer.verify import generator_fingerprint

            config["cbmc_check"] = generator_fingerprint(get_system(self.system))
        return config

    def evaluate(self, abstract: StepResult, invariant: str,
                 test_samples: dict[str, StepResult]) -> StepResult:
        """Precision for every test set (heatmaps), then CBMC on the scale's cells (of the
        system's default invariant's abstractions only: V1 for the built-ins)."""
        s = self.settings
        config = self.evaluate_config(invariant, test_samples)
        cbmc_cells = config["cbmc_cells"]

        def build(folder: Path) -> None:
            document = folder / "abstraction.json"
            # CBMC verdicts made already for this abstraction, by an interrupted run of
            # this step or by its evaluate steps with other settings: read before the copy
            earlier = {} if cbmc_cells == 0 else steps.decided_cbmc_records(
                [document, *self._evaluations_of(abstract, folder)])
            shutil.copyfile(abstract.path("abstraction.json"), document)
            for name, samples in test_samples.items():
                steps.precision(document, samples.path("samples"), name,
                                folder / f"heatmap_{name}.png", split="test")
            if cbmc_cells != 0:
                steps.verify_largest(document, cbmc_cells, timeout=s.cbmc_timeout,
                                     jobs=self.jobs, scheduler=self.scheduler, earlier=earlier)

        upstream = [abstract, *test_samples.values()]
        return self._run("evaluate", config, upstream, build,
                         f"evaluate {abstract.folder.name.split('-')[-1][:6]} ({invariant})")

    def _evaluations_of(self, abstract: StepResult, folder: Path) -> list[Path]:
        """The abstraction files of the finished evaluate steps of ``abstract`` other than
        ``folder``, newest first."""
        found = []
        for record in self.root.glob(f"evaluate-*/{COMPLETE}"):
            if record.parent.resolve() == folder.resolve():
                continue
            try:
                upstream = json.loads(record.read_text()).get("upstream", {})
            except (OSError, ValueError):
                continue
            if upstream.get("abstract") == abstract.key:
                found.append(record.parent / "abstraction.json")
        return sorted(found, key=lambda path: path.stat().st_mtime if path.exists() else 0,
                      reverse=True)

    # ------------------------------------------------------------------ closed loop, report
    def closed_loop(self, evaluated: StepResult,
                    weights: StepResult | None = None) -> StepResult:
        """``explorer loop``: the real loop (render + CNN) and the abstract loops (random and
        adversarial percepts in the balls, perfect perception) from one abstraction's cells.

        ``weights``: the ``train`` step whose CNN made the abstraction's percepts (None: the
        shipped weights); the real loop perceives with the same CNN."""
        from explorer.closedloop.runner import LoopConfig, run_loops
        from explorer.scene import load_spec
        from explorer.systems import get_system

        s = self.settings
        system = get_system(self.system)
        n_steps = max(1, round(s.loop_seconds / system.constants["dT"]))
        env = (list(s.loop_env) if s.loop_env is not None
               else [load_spec(system.scene).space.labels()[0]])
        config = {"modes": LOOP_MODES, "steps": n_steps, "samples": s.loop_starts,
                  "real_cells": s.loop_real_cells, "env": env, "seed": s.seed}
        loop = LoopConfig(modes=LOOP_MODES, samples=s.loop_starts, real_cells=s.loop_real_cells,
                          steps=n_steps, env=tuple(env), seed=s.seed, model=self.model,
                          model_config=self.model_config,
                          weights=str(weights.path("weights")) if weights else None)

        def build(folder: Path) -> None:
            run_loops(evaluated.path("abstraction.json"), loop, folder / "loop", jobs=self.jobs,
                      scheduler=self.scheduler, progress=self.progress)

        # the weights also reach the key through ``evaluated``; named here as well, so that
        # loops made before the real loop took the trained weights are not reused
        upstream = [evaluated] + ([weights] if weights else [])
        return self._run("closed-loop", config, upstream, build,
                         f"closed loop {evaluated.folder.name.split('-')[-1][:6]}")

    def report(self, scale: str, abstractions: list[dict[str, Any]],
               test_design: dict[str, Any] | None = None) -> StepResult:
        """The run's HTML page; ``test_design``: ``run.json``'s record of the test sets
        (an adaptive design's counts are part of the key; the fixed design's are not, so
        its reports keep their keys)."""
        from explorer.pipeline.report import write_run_report

        config = {"system": self._name(), "scale": scale,
                  "abstractions": [a["abstraction"] for a in abstractions],
                  "closed_loops": [a["closed_loop"] for a in abstractions
                                   if "closed_loop" in a],
                  "run_folder": str(self.root.parent)}
        adaptive = test_design is not None and test_design["design"] == DESIGN
        if adaptive:
            config["test_design"] = test_design

        def build(folder: Path) -> None:
            write_run_report(self.system, scale, abstractions, folder / "report.html",
                             run_folder=self.root.parent,
                             test_design=test_design if adaptive else None)

        return self._run("report", config, [], build, "report")


def run_pipeline(
    system: str,
    scale: str = "small",
    *,
    root: str | Path = "runs",
    jobs: int = 2,
    scheduler: str | None = None,
    train: bool = False,
    overrides: dict[str, Any] | None = None,
    model: str | None = None,
    model_config: str | None = None,
    form: str = DEFAULT_FORM,
    level: str | float | None = None,
    certificate: str | Path | None = None,
    adaptive: AdaptiveDesign | None = None,
) -> dict[str, Any]:
    """Run (or resume) the whole study; returns the run summary (also ``run.json``).

    ``system``: a ``--system`` spec (a name, ``package.module:function`` or
    ``FILE.py:function``); the sizes are its scale's (``explorer.pipeline.scales``), the
    folder ``<root>/<name>-<scale>``.

    ``model``, ``model_config``: your perception model (``CachedSteps``; None: the shipped
    CNN). ``form``, ``level``: the invariant form of every abstraction (``CachedSteps``);
    the sublevel form's summary and report are ``run-sublevel.json`` and
    ``report-sublevel.html`` beside the paper form's, sharing the steps folder.
    ``certificate``: "auto" or a cert.json (``CachedSteps``); its summary and report are
    ``run-certificate.json`` and ``report-certificate.html``. ``adaptive``: the test sets'
    adaptive design (``CachedSteps``); its summary and report end in ``-adaptive``
    (``run-adaptive.json``, ``report-adaptive.html``; ``run-certificate-adaptive.json``
    with a certificate), sharing the steps folder.
    """
    settings = get_scale(system, scale, overrides)
    if train and model is not None:
        raise ExplorerError("--train trains the shipped CNN; it does not go with --model")
    if jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, got {jobs}")
    if scheduler is not None:
        from explorer.executor import get_executor

        get_executor(jobs, scheduler).close()  # a bad address fails here, within seconds
    from explorer.executor import reused_pools
    from explorer.systems import get_system

    root = Path(root) / f"{get_system(system).name}-{scale}"
    run = CachedSteps(system, settings, root / "steps", jobs=jobs, scheduler=scheduler,
                      model=model, model_config=model_config, form=form, level=level,
                      certificate=certificate, adaptive=adaptive)
    with reused_pools():  # the steps' worker processes start once, not once a step
        return _run_steps(run, system, scale, settings, root, train=train, form=form,
                          level=level, certificate=certificate)


def _run_steps(run: CachedSteps, system: str, scale: str, settings: Any, root: Path, *,
               train: bool, form: str, level: str | float | None,
               certificate: str | Path | None) -> dict[str, Any]:
    """The steps of ``run_pipeline`` in order, then its summary (``run.json``)."""
    from explorer.systems import get_system

    suffix = run_suffix(form, certificate, run.adaptive)
    start = time.perf_counter()

    train_data = run.train_data(images=train)
    weights = run.train(train_data) if train else None
    train_samples = run.perceive(train_data, "train", weights)
    # the adaptive design's test sets are rendered where the finest abstraction needs them
    decided_on = run.envelope_abstraction(train_samples) if run.adaptive else None
    test_samples: dict[str, StepResult] = {}
    for test in settings.test_sets:
        test_samples[test.name] = run.test_samples(test, weights, decided_on,
                                                   list(test_samples.values()))
    test_design = design_record(test_samples, settings, run.adaptive,
                                decided_on.path("abstraction.json") if decided_on else None)

    abstractions: list[dict[str, Any]] = []
    # a certificate's Inv is the same whatever the tracking error: one abstraction each
    invariants = settings.invariants if certificate is None else settings.invariants[:1]
    for partition in settings.partitions:
        for invariant in invariants:
            first = (partition, invariant) == (settings.data_partition, invariants[0])
            abstract = decided_on if decided_on and first else run.abstract(
                train_samples, run.abstract_settings(partition, invariant))
            evaluated = run.evaluate(abstract, invariant, test_samples)
            entry = {"partition": partition, "invariant": invariant,
                     "abstraction": str(evaluated.path("abstraction.json")),
                     "heatmaps": sorted(str(p) for p in evaluated.folder.glob("heatmap_*.png"))}
            # closed loop for one abstraction: the data partition's, first invariant (V1)
            if partition == settings.data_partition and invariant == settings.invariants[0]:
                entry["closed_loop"] = str(run.closed_loop(evaluated, weights).path("loop"))
            abstractions.append(entry)

    report = run.report(scale, abstractions, test_design)
    final = root / f"report{suffix}.html"
    shutil.copyfile(report.path("report.html"), final)
    summary = {
        "system": get_system(system).name,
        "scale": scale,
        "settings": asdict(settings),
        "invariant_form": {"form": form, "level": level} if certificate is None else
        {"form": "sublevel", "certificate": str(certificate),
         "level": json.loads(run.certificate_document_text())["certificate"]["level"]},
        "wall_seconds": round(time.perf_counter() - start, 2),
        "test_design": test_design,
        "steps": run.log.steps,
        "abstractions": abstractions,
        "report": str(final),
    }
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f"run{suffix}.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(root / f"run{suffix}.json")
    return summary


def run_suffix(form: str, certificate: str | Path | None,
               adaptive: AdaptiveDesign | None) -> str:
    """The end of a run's summary and report names: ``run<suffix>.json``."""
    suffix = "-certificate" if certificate is not None else (
        "" if form == DEFAULT_FORM else f"-{form}")
    return suffix + ("-adaptive" if adaptive is not None else "")


def _image_size(text: str | None) -> tuple[int, int] | None:
    """A scale's image size "WxH" as (width, height)."""
    if text is None:
        return None
    width, _, height = text.lower().partition("x")
    return int(width), int(height)
