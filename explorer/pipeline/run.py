"""``explorer run``: the whole study of one system, step by step, each step cached.

The steps are the package's own commands, run in order with their outputs in folders named
by content hash (``explorer.pipeline.cache``):

    data (train, and one per test set)  ->  perceive (the CNN fills z)
        ->  abstract (every partition x invariant: regression, Ipopt radius, certificate)
        ->  evaluate (precision for every test set, heatmaps, CBMC on the chosen cells)
        ->  closed loop (V1 abstraction of the data partition: real CNN loop, abstract loops)
        ->  report (one self-contained HTML page)

A re-run with nothing changed is all cache hits; a killed run resumes inside the folder of
the step it was in. ``scale`` picks the sizes: ``small`` for minutes on a laptop, ``paper``
for the paper's settings (all partitions, >= 300 train and 300 test samples per finest cell,
all environments).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from explorer.errors import ExplorerError
from explorer.pipeline.cache import COMPLETE, StepResult, run_step


@dataclass(frozen=True)
class TestSet:
    name: str  # the precision's name in abstraction.json
    env: tuple[str, ...] = ()  # --env filters of the data generator ("road=2lane")
    title: str = ""


@dataclass(frozen=True)
class Scale:
    """Sizes of one run. Data are drawn on ``data_partition`` (the finest grid), so every
    coarser partition's cells hold at least as many samples."""

    data_partition: str
    partitions: tuple[str, ...]
    invariants: tuple[str, ...]
    train_per_cell: int
    test_per_cell: int
    test_sets: tuple[TestSet, ...]
    starts: int = 3
    cbmc_cells: int | None = 0  # cells checked per V1 abstraction (None: all)
    cbmc_timeout: float = 120.0
    image_size: str | None = None  # the data generator's --image-size (None: the camera's)
    seed: int = 0
    notes: str = ""
    # closed-loop step (``explorer loop``) on the V1 abstraction of ``data_partition``
    loop_seconds: float = 3.0  # horizon of each trajectory
    loop_starts: int = 20  # initial states per cell, abstract modes
    loop_real_cells: int | None = 12  # cells the real (render + CNN) loop starts from
    loop_env: tuple[str, ...] | None = None  # real-loop --env filters; (): all; None: the first


GEM_TESTS = (
    TestSet("all_roads", (), "test set (i): all road types and lighting"),
    TestSet("two_lane", ("road=2lane",), "test set (ii): two-lane road only"),
)
AGBOT_TESTS = (TestSet("all_fields", (), "all five fields"),)

SCALES: dict[str, dict[str, Scale]] = {
    "gem": {
        "tiny": Scale("8x5", ("8x5",), ("V1",), 10, 6, GEM_TESTS, starts=1, cbmc_cells=0,
                      notes="for tests: a few minutes on 2 cores",
                      loop_seconds=1.0, loop_starts=5, loop_real_cells=4),
        "small": Scale("8x10", ("8x5", "8x10"), ("V1", "V2", "V3"), 12, 10, GEM_TESTS,
                       starts=2, cbmc_cells=2, cbmc_timeout=240.0),
        "medium": Scale("8x20", ("8x5", "8x10", "8x20"), ("V1", "V2", "V3"), 25, 25,
                        GEM_TESTS, starts=3, cbmc_cells=4, cbmc_timeout=300.0,
                        notes="the paper's partitions with a twelfth of its samples",
                        loop_real_cells=16, loop_env=()),
        "paper": Scale("8x20", ("8x5", "8x10", "8x20"), ("V1", "V2", "V3"), 300, 300,
                       GEM_TESTS, starts=4, cbmc_cells=None, cbmc_timeout=300.0,
                       notes="the paper's partitions and sample counts",
                       loop_real_cells=16, loop_env=()),
    },
    "agbot": {
        "tiny": Scale("5x5", ("5x5",), ("V1",), 10, 6, AGBOT_TESTS, starts=1, cbmc_cells=0,
                      notes="for tests: a few minutes on 2 cores",
                      loop_seconds=1.0, loop_starts=5, loop_real_cells=4),
        "small": Scale("10x10", ("5x5", "10x10"), ("V1", "V2", "V3"), 12, 10, AGBOT_TESTS,
                       starts=2, cbmc_cells=2, cbmc_timeout=240.0),
        "medium": Scale("20x20", ("5x5", "10x10", "20x20"), ("V1", "V2", "V3"), 15, 15,
                        AGBOT_TESTS, starts=3, cbmc_cells=4, cbmc_timeout=300.0,
                        notes="the paper's partitions with a twentieth of its samples",
                        loop_real_cells=16, loop_env=()),
        "paper": Scale("20x20", ("5x5", "10x10", "20x20"), ("V1", "V2", "V3"), 300, 300,
                       AGBOT_TESTS, starts=4, cbmc_cells=None, cbmc_timeout=300.0,
                       notes="the paper's partitions and sample counts",
                       loop_real_cells=16, loop_env=()),
    },
}


def get_scale(system: str, scale: str) -> Scale:
    if system not in SCALES:
        raise ExplorerError(f"unknown system {system!r}; known systems: {', '.join(SCALES)}")
    try:
        return SCALES[system][scale]
    except KeyError:
        raise ExplorerError(
            f"unknown scale {scale!r}; choose one of {', '.join(SCALES[system])}"
        ) from None


def command(argv: list[str], accept: tuple[int, ...] = (0,)) -> None:
    """Run one ``explorer`` sub-command in this process; its errors propagate.

    ``accept``: exit statuses that are results, not failures (``explorer verify`` exits 1
    when a cell FAILED or timed out, which the report shows).
    """
    from explorer.cli import build_parser

    args = build_parser().parse_args(argv)
    status = int(__import__(args._module, fromlist=["main"]).main(args) or 0)
    if status not in accept:
        raise ExplorerError(f"`explorer {' '.join(argv)}` exited with status {status}")


@dataclass
class RunLog:
    """What each step did (shown at the end and written to ``run.json``)."""

    steps: list[dict[str, Any]] = field(default_factory=list)

    def add(self, result: StepResult, label: str) -> StepResult:
        # what building the step took, also when this call found it cached
        built = json.loads(result.path(COMPLETE).read_text()).get("seconds", result.seconds)
        self.steps.append({"step": label, "folder": str(result.folder),
                           "cached": result.cached, "seconds": round(result.seconds, 2),
                           "built_seconds": round(float(built), 2)})
        state = "cached" if result.cached else f"{result.seconds:7.1f} s"
        print(f"[run] {label:<40} {state}  {result.folder.name}", file=sys.stderr, flush=True)
        return result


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
) -> dict[str, Any]:
    """Run (or resume) the whole study; returns the run summary (also ``run.json``).

    ``model``, ``model_config``: the perception model (``explorer perceive --model``; None:
    the shipped CNN). Its record (kind, source, sha256, input) is part of the perceive
    step's key, so another model recomputes perception and what follows, nothing else.
    """
    settings = get_scale(system, scale)
    if overrides:
        settings = replace(settings, **overrides)
    if jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, got {jobs}")
    if scheduler is not None:
        from explorer.executor import get_executor

        get_executor(jobs, scheduler).close()  # a bad address fails here, within seconds
    perception = _perception(system, model, model_config, train)
    root = Path(root) / f"{system}-{scale}"
    steps_root = root / "steps"
    log = RunLog()
    start = time.perf_counter()
    parallel = ["--jobs", str(jobs)] + (["--scheduler", scheduler] if scheduler else [])

    def data_step(split: str, per_cell: int, env: tuple[str, ...]) -> StepResult:
        config = {"system": system, "partition": settings.data_partition, "split": split,
                  "per_cell": per_cell, "seed": settings.seed, "env": list(env),
                  "image_size": settings.image_size, "images": split == "train" and train}
        argv = ["data", system, "--partition", settings.data_partition, "--per-cell",
                str(per_cell), "--split", split, "--seed", str(settings.seed), "--quiet"]
        argv += [a for e in env for a in ("--env", e)]
        argv += ["--image-size", settings.image_size] if settings.image_size else []
        argv += ["--images"] if config["images"] else ["--no-images"]

        def build(folder: Path) -> None:
            command(argv + ["--out", str(folder / "data")] + parallel)

        label = f"data {split}" + (f" ({', '.join(env)})" if env else "")
        return log.add(run_step(steps_root, "data", config, [], build), label)

    def perceive_step(data: StepResult, label: str) -> StepResult:
        weights = _weights_step(system, data if train else None, log, steps_root)
        config = {"system": system, "weights": weights.key if weights else "shipped"}
        if perception["record"] is not None:
            config["model"] = perception["record"]

        def build(folder: Path) -> None:
            argv = ["perceive", system, "--data", str(data.path("data")),
                    "--out", str(folder / "samples"), "--quiet"] + parallel
            if weights:
                argv += ["--weights", str(weights.path("weights"))]
            command(argv + perception["argv"])

        upstream = [data] + ([weights] if weights else [])
        return log.add(run_step(steps_root, "perceive", config, upstream, build),
                       f"perceive {label}")

    train_data = data_step("train", settings.train_per_cell, ())
    train_samples = perceive_step(train_data, "train")
    test_samples = {
        test.name: perceive_step(data_step("test", settings.test_per_cell, test.env),
                                 f"test {test.name}")
        for test in settings.test_sets
    }

    abstractions: list[dict[str, Any]] = []
    for partition in settings.partitions:
        for invariant in settings.invariants:
            config = {"partition": partition, "invariant": invariant, "norm": "l2",
                      "starts": settings.starts, "seed": settings.seed}

            def build_abstraction(folder: Path, partition=partition, invariant=invariant):
                command(["abstract", "--samples", str(train_samples.path("samples")),
                         "--partition", partition, "--invariant", invariant,
                         "--starts", str(settings.starts), "--seed", str(settings.seed),
                         "--out", str(folder / "abstraction.json")] + parallel)

            abstract = log.add(
                run_step(steps_root, "abstract", config, [train_samples], build_abstraction),
                f"abstract {partition} {invariant}",
            )
            evaluated = _evaluate_step(abstract, test_samples, settings, invariant, parallel,
                                       log, steps_root)
            entry = {"partition": partition, "invariant": invariant,
                     "abstraction": str(evaluated.path("abstraction.json")),
                     "heatmaps": sorted(str(p) for p in evaluated.folder.glob("heatmap_*.png"))}
            # closed loop for one abstraction: the data partition's, first invariant (V1)
            if partition == settings.data_partition and invariant == settings.invariants[0]:
                loop = _closed_loop_step(system, evaluated, settings,
                                         parallel + perception["argv"], log, steps_root)
                entry["closed_loop"] = str(loop.path("loop"))
            abstractions.append(entry)

    report = _report_step(system, scale, abstractions, log, steps_root, root)
    summary = {
        "system": system,
        "scale": scale,
        "settings": asdict(settings),
        "wall_seconds": round(time.perf_counter() - start, 2),
        "steps": log.steps,
        "abstractions": abstractions,
        "report": str(report),
    }
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / "run.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(root / "run.json")
    return summary


def _perception(system: str, model: str | None, model_config: str | None,
                train: bool) -> dict[str, Any]:
    """``--model``: its record (for the perceive step's key) and the commands' arguments."""
    if model is None:
        if model_config is not None:
            raise ExplorerError("--model-config describes a --model; give the model too")
        return {"record": None, "argv": []}
    if train:
        raise ExplorerError("--train trains the shipped CNN; it does not go with --model")
    from explorer.perception.models import resolve

    source = resolve(system, model, config=model_config)
    argv = ["--model", source.spec]
    if source.config is not None:
        argv += ["--model-config", json.dumps(source.config, sort_keys=True)]
    return {"record": source.record(), "argv": argv}


def _weights_step(system: str, data: StepResult | None, log: RunLog,
                  steps_root: Path) -> StepResult | None:
    """``--train``: train the CNN on the run's training data instead of the shipped weights."""
    if data is None:
        return None

    def build(folder: Path) -> None:
        command(["train", system, "--data", str(data.path("data")),
                 "--out", str(folder / "weights")])

    return log.add(run_step(steps_root, "train", {"system": system}, [data], build), "train")


def _evaluate_step(abstract: StepResult, test_samples: dict[str, StepResult], settings: Scale,
                   invariant: str, parallel: list[str], log: RunLog,
                   steps_root: Path) -> StepResult:
    """Precision for every test set (heatmaps), then CBMC on the chosen cells."""
    cbmc_cells = settings.cbmc_cells if invariant == "V1" else 0
    config = {"tests": sorted(test_samples), "cbmc_cells": cbmc_cells,
              "cbmc_timeout": settings.cbmc_timeout}

    def build(folder: Path) -> None:
        document = folder / "abstraction.json"
        shutil.copyfile(abstract.path("abstraction.json"), document)
        for name, samples in test_samples.items():
            command(["precision", str(document), "--samples", str(samples.path("samples")),
                     "--split", "test", "--name", name,
                     "--out", str(folder / f"heatmap_{name}.png")])
        if cbmc_cells != 0:
            _verify(document, cbmc_cells, settings.cbmc_timeout, parallel)

    upstream = [abstract, *test_samples.values()]
    return log.add(run_step(steps_root, "evaluate", config, upstream, build),
                   f"evaluate {abstract.folder.name.split('-')[-1][:6]} ({invariant})")


def _closed_loop_step(system: str, evaluated: StepResult, settings: Scale,
                      parallel: list[str], log: RunLog, steps_root: Path) -> StepResult:
    """``explorer loop``: the real loop (render + CNN) and the abstract loops (random and
    adversarial percepts in the balls, perfect perception) from the cells of one abstraction."""
    from explorer.scene import load_spec
    from explorer.systems import get_system

    steps = max(1, round(settings.loop_seconds / get_system(system).constants["dT"]))
    env = (list(settings.loop_env) if settings.loop_env is not None
           else [load_spec(system).space.labels()[0]])
    config = {"modes": "real,random,adversarial,perfect", "steps": steps,
              "samples": settings.loop_starts, "real_cells": settings.loop_real_cells,
              "env": env, "seed": settings.seed}

    def build(folder: Path) -> None:
        argv = ["loop", str(evaluated.path("abstraction.json")), "--out", str(folder / "loop"),
                "--modes", config["modes"], "--steps", str(steps),
                "--samples", str(settings.loop_starts), "--seed", str(settings.seed), "--quiet"]
        if settings.loop_real_cells is not None:
            argv += ["--real-cells", str(settings.loop_real_cells)]
        argv += [a for e in env for a in ("--env", e)]
        command(argv + parallel)

    return log.add(run_step(steps_root, "closed-loop", config, [evaluated], build),
                   f"closed loop {evaluated.folder.name.split('-')[-1][:6]}")


def _verify(document: Path, cells: int | None, timeout: float, parallel: list[str]) -> None:
    """CBMC on all cells (None) or on the ``cells`` cells with the largest certified radius
    (``parallel``: ``--jobs N`` and, given one, ``--scheduler ADDRESS``)."""
    argv = ["verify", str(document), "--timeout", str(timeout), *parallel]
    if cells is not None:
        data = json.loads(document.read_text())
        ranked = sorted(
            (c for c in data["cells"] if isinstance(c.get("radius"), (int, float))
             and c["radius"] > 0),
            key=lambda c: -c["radius"],
        )
        chosen = [",".join(str(k) for k in c["index"]) for c in ranked[:cells]]
        if not chosen:
            return
        argv += ["--cells", *chosen]
    command(argv, accept=(0, 1))


def _report_step(system: str, scale: str, abstractions: list[dict[str, Any]], log: RunLog,
                 steps_root: Path, root: Path) -> Path:
    from explorer.pipeline.report import write_run_report

    config = {"system": system, "scale": scale,
              "abstractions": [a["abstraction"] for a in abstractions],
              "closed_loops": [a["closed_loop"] for a in abstractions if "closed_loop" in a]}

    def build(folder: Path) -> None:
        write_run_report(system, scale, abstractions, folder / "report.html")

    result = log.add(run_step(steps_root, "report", config, [], build), "report")
    final = root / "report.html"
    shutil.copyfile(result.path("report.html"), final)
    return final


ProgressFn = Callable[[str], None]
