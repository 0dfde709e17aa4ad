"""A case study end to end for the notebooks: scenes, data, CNN, abstraction, precision.

The notebooks stay thin: they pick a scale and call these steps, each of which calls the
project's stages (``explorer.data``, ``explorer.perception``, ``explorer.abstraction``,
``explorer.verify``) and keeps its output under one folder, so a second run of a notebook
reuses what the first made.

    >>> study = Study("gem", scale=notebook_scale())      # EXPLORER_NOTEBOOK_SCALE
    >>> study.make_data()          # train + the test sets, rendered and labelled
    >>> study.perceive()           # the CNN over every set (or a stand-in, said so)
    >>> doc = study.abstraction("8x10", "V1")          # regression, radius, certificate,
    >>> explorer = study.explorer("8x10", "V1")        #   precision per test set

Scales (``SCALES``): ``ci`` (seconds; coarse partitions, a few samples per cell, for the
notebook tests), ``small`` (the default: the paper's partitions with fewer samples; minutes)
and ``paper`` (the paper's partitions and at least 300 training images per cell).

Where a stage is not available on this machine the step says so and uses a stand-in:
without CNN weights the percepts come from ``explorer.ui.synthetic.synthetic_perception``
(``perception_kind == "stand-in"``); without Ipopt the radius estimate is left out
(``use_ipopt=False``); without CBMC the CBMC column stays "not run".
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError

SCALE_VARIABLE = "EXPLORER_NOTEBOOK_SCALE"


@dataclass(frozen=True)
class StudyConfig:
    """What one study computes (everything that decides its outputs)."""

    system: str
    scale: str
    partitions: tuple[str, ...]  # abstractions are computed for each
    data_partition: str  # samples are drawn per cell of this (the finest) grid
    invariants: tuple[str, ...]
    per_cell_train: int
    per_cell_test: int
    test_sets: Mapping[str, str | None]  # name -> environment filter (None: all)
    norm: str = "l2"
    starts: int = 2
    seed: int = 0
    max_boxes: int = 400_000
    jobs: int = 1

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["test_sets"] = dict(self.test_sets)
        return out


SCALES: dict[str, dict[str, StudyConfig]] = {
    "gem": {
        "ci": StudyConfig(
            "gem",
            "ci",
            ("2x2", "4x2"),
            "4x2",
            ("V1",),
            12,
            5,
            {"all_roads": None, "two_lane": "road=2lane"},
            starts=1,
            max_boxes=20_000,
        ),
        "small": StudyConfig(
            "gem",
            "small",
            ("8x5", "8x10", "8x20"),
            "8x20",
            ("V1", "V2", "V3"),
            12,
            6,
            {"all_roads": None, "two_lane": "road=2lane"},
            jobs=2,
        ),
        "paper": StudyConfig(
            "gem",
            "paper",
            ("8x5", "8x10", "8x20"),
            "8x20",
            ("V1", "V2", "V3"),
            300,
            100,
            {"all_roads": None, "two_lane": "road=2lane"},
            starts=4,
            jobs=2,
        ),
    },
    "agbot": {
        "ci": StudyConfig(
            "agbot",
            "ci",
            ("2x2", "3x3"),
            "3x3",
            ("V1",),
            12,
            5,
            {"all_fields": None},
            starts=1,
            max_boxes=20_000,
        ),
        "small": StudyConfig(
            "agbot",
            "small",
            ("5x5", "10x10", "20x20"),
            "20x20",
            ("V1",),
            12,
            6,
            {"all_fields": None},
            jobs=2,
        ),
        "paper": StudyConfig(
            "agbot",
            "paper",
            ("5x5", "10x10", "20x20"),
            "20x20",
            ("V1",),
            300,
            100,
            {"all_fields": None},
            starts=4,
            jobs=2,
        ),
    },
}


def notebook_scale(default: str = "small") -> str:
    """The scale a notebook runs at: ``$EXPLORER_NOTEBOOK_SCALE`` or ``default``."""
    scale = os.environ.get(SCALE_VARIABLE, default).strip().lower() or default
    if scale not in ("ci", "small", "paper"):
        raise ExplorerError(f"{SCALE_VARIABLE}={scale!r}: choose ci, small or paper")
    return scale


def default_root() -> Path:
    """Where studies keep their outputs: ``$EXPLORER_STUDY_DIR`` or ``<repo>/out/studies``."""
    override = os.environ.get("EXPLORER_STUDY_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[2] / "out" / "studies"


def _available(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def ipopt_available() -> bool:
    """Whether Ipopt works through Pyomo here (PyNumero's ASL library present)."""
    try:
        from pyomo.contrib.pynumero.asl import AmplInterface

        if not AmplInterface.available():
            return False
        from explorer.abstraction.radius import require_ipopt

        require_ipopt()
        return True
    except Exception:  # noqa: BLE001 - any failure means "not here"
        return False


@dataclass
class Study:
    """One system's study at one scale, its files under ``folder``.

    Args:
        system: ``"gem"`` or ``"agbot"``.
        scale: ``"ci"``, ``"small"`` or ``"paper"`` (default ``notebook_scale()``).
        root: parent folder of the study folders (default ``default_root()``).
        config: overrides the scale's configuration.
        progress: show progress bars.
        model: the perception model, a SPEC of ``explorer.perception.models`` (ONNX,
            TorchScript, ``FILE.py:NAME``; None: the shipped CNN). Its samples and
            abstractions live in ``folder/model-SHA`` beside the shipped model's; the data
            are shared.
        model_config: the description of an ONNX / TorchScript ``model`` (file, JSON, dict).
    """

    system: str
    scale: str | None = None
    root: Path | None = None
    config: StudyConfig | None = None
    progress: bool = True
    model: str | None = None
    model_config: Any = None
    perception_kind: str | None = field(default=None, init=False)
    notes: list[str] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.scale = self.scale or notebook_scale()
        if self.config is None:
            try:
                self.config = SCALES[self.system][self.scale]
            except KeyError:
                raise ExplorerError(f"no {self.scale!r} study for {self.system!r}") from None
        self.root = Path(self.root) if self.root else default_root()
        self.folder = self.root / f"{self.system}-{self.config.scale}"
        self.folder.mkdir(parents=True, exist_ok=True)
        self._use_ipopt: bool | None = None
        self.model_record: dict[str, Any] | None = None
        self.model_folder = self.folder
        if self.model is not None:
            from explorer.perception.models import resolve

            self.model_record = resolve(self.system, self.model,
                                        config=self.model_config).record()
            digest = json.dumps(self.model_record, sort_keys=True).encode()
            self.model_folder = self.folder / f"model-{hashlib.sha256(digest).hexdigest()[:12]}"

    # ------------------------------------------------------------------ paths
    @property
    def sets(self) -> list[str]:
        return ["train", *self.config.test_sets]

    def data_dir(self, name: str) -> Path:
        return self.folder / "data" / name

    def samples_dir(self, name: str) -> Path:
        return self.model_folder / "samples" / name

    def abstraction_path(self, partition: str, invariant: str) -> Path:
        return self.model_folder / "abstractions" / f"{partition}_{invariant}_{self.config.norm}.json"

    def describe(self) -> str:
        c = self.config
        tests = ", ".join(f"{n} ({e or 'all environments'})" for n, e in c.test_sets.items())
        return (
            f"{self.system} at scale {c.scale}: partitions {', '.join(c.partitions)}; "
            f"samples drawn per cell of {c.data_partition} ({c.per_cell_train} train, "
            f"{c.per_cell_test} per test set); test sets {tests}; "
            f"invariants {', '.join(c.invariants)}; folder {self.folder}"
        )

    # ------------------------------------------------------------------ scenes
    def scene_images(self, state: Sequence[float] | None = None) -> dict[str, np.ndarray]:
        """One camera image per environment value (the scene's worlds)."""
        from explorer.scene import load_scene

        scene = load_scene(self.system)
        state = state if state is not None else (5.0, 0.3, 0.05)
        return {env: scene.render(state, env, 0) for env in scene.space.labels()}

    # ------------------------------------------------------------------ data
    def make_data(self, jobs: int | None = None) -> dict[str, Path]:
        """Render and label the training set and every test set (resumes, cached)."""
        from explorer.data import DataConfig, generate

        c = self.config
        out = {}
        for k, name in enumerate(self.sets):
            split = "train" if name == "train" else "test"
            env = None if name == "train" else c.test_sets[name]
            per_cell = c.per_cell_train if name == "train" else c.per_cell_test
            config = DataConfig(
                self.system,
                c.data_partition,
                per_cell=per_cell,
                split=split,
                seed=c.seed + 101 * k,
                env=env,
                images=False,
                thumbnails=0,
            )
            folder = self.data_dir(name)
            try:
                dataset = generate(config, folder, jobs=jobs or c.jobs, progress=self.progress)
            except ExplorerError as error:
                if "another dataset configuration" not in str(error):
                    raise
                # The study folder is a cache: a dataset made by another configuration (or
                # another version of the renderer) is made again.
                self._note(
                    f"remaking {name}: the data in {folder} came from another "
                    "configuration or software version"
                )
                shutil.rmtree(folder)
                dataset = generate(config, folder, jobs=jobs or c.jobs, progress=self.progress)
            out[name] = dataset.folder
        return out

    # ------------------------------------------------------------------ perception
    def perception_available(self) -> bool:
        """Whether the project's CNN (with weights) loads here (a ``model`` always counts:
        its errors are the user's to see)."""
        if self.model is not None:
            return True
        if not _available("torch"):
            return False
        try:
            from explorer.perception import load_pipeline

            load_pipeline(self.system)
            return True
        except Exception:  # noqa: BLE001 - missing weights, torch problems
            return False

    def perceive(self, *, force_stand_in: bool = False) -> dict[str, Path]:
        """Percepts for every set: the CNN (``explorer perceive``), else the stand-in."""
        from explorer.samples import read_samples, write_samples

        use_cnn = not force_stand_in and self.perception_available()
        self.perception_kind = "cnn" if use_cnn else "stand-in"
        if not use_cnn:
            self._note(
                "no CNN weights load here: percepts come from the synthetic stand-in "
                "(explorer.ui.synthetic.synthetic_perception), not from a CNN"
            )
        from explorer.samples import read_manifest

        out = {}
        for name in self.sets:
            target = self.samples_dir(name)
            marker = target / "perception.json"
            data = self.data_dir(name)
            if not (data / "manifest.json").is_file():
                raise ExplorerError(f"no data for {name}: run make_data() first")
            stamp = {"kind": self.perception_kind, "data": read_manifest(data).get("content_hash"),
                     "model": self.model_record}
            if (
                marker.is_file()
                and json.loads(marker.read_text()) == stamp
                and (target / "manifest.json").is_file()
            ):
                out[name] = target
                continue
            if use_cnn:
                from explorer.perception import perceive_dataset

                perceive_dataset(self.system, data, target, model=self.model,
                                 model_config=self.model_config, progress=self.progress)
            else:
                from explorer.ui.synthetic import synthetic_perception

                samples, manifest = read_samples(data)
                rng = np.random.default_rng(self.config.seed + len(name))
                z = synthetic_perception(self.system, samples.states(), samples.env, rng)
                write_samples(
                    target,
                    samples.with_percepts(z[:, 0], z[:, 1]),
                    {**manifest, "perception": "stand-in"},
                )
            marker.write_text(json.dumps(stamp))
            out[name] = target
        return out

    # ------------------------------------------------------------------ abstraction
    def use_ipopt(self) -> bool:
        if self._use_ipopt is None:
            self._use_ipopt = ipopt_available()
            if not self._use_ipopt:
                self._note(
                    "Ipopt is not available here: radius estimates are left out "
                    "(the certified radius still comes from the interval certificate)"
                )
        return self._use_ipopt

    def abstraction(self, partition: str, invariant: str | None = None) -> dict[str, Any]:
        """``abstraction.json`` of one partition and invariant, with precision per test set.

        Computed once (``explorer.abstraction.compute_abstraction``), then read back.
        """
        from explorer.abstraction import add_precision, cell_precision, compute_abstraction
        from explorer.abstraction.training import training_pairs
        from explorer.abstraction.io import write_abstraction
        from explorer.partition import uniform_grid
        from explorer.samples import read_samples
        from explorer.systems import get_system

        c = self.config
        invariant = invariant or get_system(self.system).default_invariant
        path = self.abstraction_path(partition, invariant)
        from explorer.samples import read_manifest

        hashes = {
            name: read_manifest(self.samples_dir(name)).get("content_hash")
            for name in self.sets
            if (self.samples_dir(name) / "manifest.json").is_file()
        }
        settings = json.loads(
            json.dumps(
                {  # as it reads back from the file
                    "study": c.to_json(),
                    "perception": self.perception_kind,
                    "model": self.model_record,
                    "ipopt": self.use_ipopt(),
                    "samples": hashes,
                }
            )
        )
        if path.is_file():
            doc = json.loads(path.read_text())
            if doc.get("study_settings") == settings:
                return doc
        train_dir = self.samples_dir("train")
        if not (train_dir / "manifest.json").is_file():
            raise ExplorerError("no perceived samples: run make_data() and perceive() first")
        samples, manifest = read_samples(train_dir)
        states, zstar, z, excluded = training_pairs(samples)
        grid = uniform_grid(get_system(self.system).domain, partition)
        doc = compute_abstraction(
            self.system,
            grid,
            zstar,
            z,
            states,
            invariant=invariant,
            norm=c.norm,
            starts=c.starts,
            seed=c.seed,
            max_boxes=c.max_boxes,
            jobs=c.jobs,
            use_ipopt=self.use_ipopt(),
        )
        doc["samples"] = {
            "path": str(train_dir.resolve()),
            "split": "train",
            "hash": manifest.get("content_hash"),
            "n_train": len(states),
            "excluded": excluded,
        }
        for name, env in c.test_sets.items():
            test, test_manifest = read_samples(self.samples_dir(name))
            table = test.select(split="test")
            per_cell = cell_precision(
                doc, table.states(), table.ground_truth(), table.percepts(), table.flag
            )
            add_precision(
                doc,
                name,
                per_cell,
                {
                    "split": "test",
                    "env": env,
                    "samples": {
                        "path": str(self.samples_dir(name).resolve()),
                        "hash": test_manifest.get("content_hash"),
                    },
                },
            )
        doc["study_settings"] = settings
        doc["perception"] = (manifest.get("perception") or {}).get("model") \
            if self.perception_kind == "cnn" else {"kind": "stand-in"}
        write_abstraction(path, doc)
        return doc

    def abstractions(self, invariant: str | None = None) -> dict[str, dict[str, Any]]:
        """Every partition's abstraction for one invariant."""
        return {p: self.abstraction(p, invariant) for p in self.config.partitions}

    # ------------------------------------------------------------------ CBMC
    def verify(
        self,
        partition: str,
        invariant: str | None = None,
        cells: Sequence[Sequence[int]] | None = None,
        *,
        count: int = 1,
        timeout_s: float | None = None,
    ) -> dict[str, Any] | None:
        """CBMC on some cells (``explorer.verify``); results go into ``abstraction.json``.

        Args:
            cells: grid indices; default the ``count`` cells with the largest finite radius.
            timeout_s: per cell; default by scale (ci 10 s, small 120 s, paper 600 s).
        Returns the run's summary, or None when CBMC is not available here.
        """
        from explorer.errors import MissingToolError

        try:
            from explorer.verify import verify_abstraction
        except ImportError:
            self._note(
                "explorer.verify is not available: CBMC results stay as abstraction.json holds them"
            )
            return None
        doc = self.abstraction(partition, invariant)
        if cells is None:
            finite = [
                c
                for c in doc["cells"]
                if isinstance(c.get("radius"), (int, float)) and c["radius"] > 0
            ]
            finite.sort(key=lambda c: -c["radius"])
            cells = [c["index"] for c in finite[:count]]
        if not cells:
            self._note("no cell has a finite safe radius: nothing for CBMC to check")
            return None
        timeout = timeout_s or {"ci": 10.0, "small": 120.0}.get(self.config.scale, 600.0)
        path = self.abstraction_path(partition, doc["invariant"])
        try:
            return verify_abstraction(
                path,
                cells=[f"{c[0]},{c[1]}" for c in cells],
                timeout=timeout,
                jobs=max(1, self.config.jobs),
            )
        except MissingToolError as error:
            self._note(f"CBMC is not available here: {error}")
            return None

    def cbmc_table(self, partition: str, invariant: str | None = None) -> list[dict[str, Any]]:
        """Per checked cell: index, radius, CBMC result, seconds, counterexample kind."""
        doc = self.abstraction(partition, invariant)
        rows = []
        for cell in doc["cells"]:
            record = cell.get("cbmc")
            if not record:
                continue
            example = record.get("counterexample") or {}
            rows.append(
                {
                    "cell": tuple(cell["index"]),
                    "radius": cell.get("radius"),
                    "result": record.get("result"),
                    "seconds": record.get("seconds"),
                    "counterexample": example.get("replay") if example else None,
                }
            )
        return rows

    # ------------------------------------------------------------------ exploring
    def explorer(self, partition: str, invariant: str | None = None, **kwargs: Any):
        """A ``CellExplorer`` on this study's abstraction with its test sets."""
        from explorer.ui.panel import CellExplorer

        doc = self.abstraction(partition, invariant)
        tests = {name: self.samples_dir(name) for name in self.config.test_sets}
        kwargs.setdefault("train", self.samples_dir("train"))
        if "perceive" not in kwargs:
            kwargs["perceive"], kwargs["perceive_label"] = self.perceive_in_loop()
        pipeline = getattr(self._loaded_model(), "pipeline", None)
        if "images" not in kwargs and hasattr(pipeline, "perceive_detailed"):
            # The lane pipeline's own detections drawn on each image (one CNN pass each).
            from explorer.ui.images import DetectedLinesImages, thumbnail_size

            kwargs["images"] = DetectedLinesImages(
                self.system, pipeline, thumbnail_size(self.system)
            )
        kwargs.setdefault("trajectory_mode", "background")  # the panel first, runs after
        return CellExplorer(doc, tests, **kwargs)

    def heatmaps(
        self,
        invariants: Sequence[str] | None = None,
        test_sets: Sequence[str] | None = None,
        title: str | None = None,
    ):
        """The paper's heatmap grid: rows test sets (x invariants), columns partitions."""
        from explorer.ui.heatmap_widget import heatmap_grid
        from explorer.ui.model import Abstraction

        invariants = list(invariants or self.config.invariants[:1])
        test_sets = list(test_sets or self.config.test_sets)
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
        for r, inv in enumerate(invariants):
            heatmap_grid(docs[r * cols : (r + 1) * cols], test_sets[:1], figure=sub[r, 0])
        if title:
            fig.suptitle(title, fontsize=10)
        return fig

    def summary(self, partition: str, invariant: str | None = None) -> dict[str, Any]:
        """Headline numbers of one abstraction (for checked notebook cells)."""
        doc = self.abstraction(partition, invariant)
        cells = doc["cells"]
        with_ball = sum(1 for c in cells if c.get("radius") not in (None, 0, 0.0))
        out = {
            "partition": partition,
            "invariant": doc["invariant"],
            "cells": len(cells),
            "cells_with_safe_ball": with_ball,
        }
        for name, entry in (doc.get("precision") or {}).items():
            out[f"precision_{name}"] = entry.get("value")
            out[f"test_pairs_{name}"] = entry.get("n")
        return out

    def perceive_in_loop(self, env: str | None = None):
        """(``states -> percepts``, label) for closed-loop runs: render + the CNN, or the
        stand-in perception when no CNN loads here."""
        from explorer.scene import load_scene

        scene = load_scene(self.system)
        env = env or scene.space.labels()[0]
        if self.perception_kind == "cnn":
            pipe = self._loaded_model()

            def perceive(states: np.ndarray) -> np.ndarray:
                images = np.stack([scene.render(s, env, 0) for s in states])
                z, _ = pipe.perceive(images)
                return z

            return perceive, f"CNN in the loop ({env})"
        from explorer.ui.synthetic import synthetic_perception

        rng = np.random.default_rng(self.config.seed)

        def stand_in(states: np.ndarray) -> np.ndarray:
            return synthetic_perception(self.system, states, [env] * len(states), rng)

        return stand_in, f"stand-in perception in the loop ({env})"

    def _loaded_model(self) -> Any:
        """The study's perception model (``explorer.perception.models``), None without one."""
        if self.perception_kind != "cnn":
            return None
        if getattr(self, "_model", None) is None:
            from explorer.perception.models import load_model

            self._model = load_model(self.system, self.model, config=self.model_config)
        return self._model

    def _note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)
            print(f"note: {text}")

    def with_config(self, **changes: Any) -> Study:
        return Study(
            self.system, self.scale, self.root, replace(self.config, **changes), self.progress,
            self.model, self.model_config,
        )
