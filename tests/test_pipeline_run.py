"""``explorer run`` end to end at the tiny scale: outputs, cache hits, resume, Dask = local."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from explorer.errors import ExplorerError
from explorer.pipeline.scales import get_scale

EXPLORER = [sys.executable, "-m", "explorer.cli"]
TINY_RUN_GROUP = pytest.mark.xdist_group("tiny-run")
SMALL_RUN_GROUP = pytest.mark.xdist_group("small-run")
"""The tests of each module-scoped run go to one worker, which makes that run once."""


def run_cli(*args: str, timeout: float = 1200) -> subprocess.CompletedProcess:
    return subprocess.run([*EXPLORER, *args], capture_output=True, text=True, timeout=timeout,
                          check=False)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny GEM run, interrupted during its first step and then resumed. One job: the
    steps run in the run's own process (the worker pools are the small study's, below),
    so no step starts a pool of its own (torch and the scene's worlds in each worker)."""
    root = tmp_path_factory.mktemp("runs")
    argv = [*EXPLORER, "run", "gem", "--scale", "tiny", "--root", str(root), "--jobs", "1"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True)
    data_root = root / "gem-tiny" / "steps"
    deadline = time.monotonic() + 600
    # Kill it once the training data holds some finished cells, but not all.
    while time.monotonic() < deadline:
        done = list(data_root.glob("data-*/data/cells/*")) if data_root.exists() else []
        if len(done) >= 4 or process.poll() is not None:
            break
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    first_steps = sorted(p.name for p in data_root.glob("*/step.json"))
    resumed = run_cli(*argv[len(EXPLORER):])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    again = run_cli(*argv[len(EXPLORER):])
    assert again.returncode == 0, again.stderr[-3000:]
    return root / "gem-tiny", first_steps, resumed, again


@TINY_RUN_GROUP
def test_run_writes_abstraction_heatmaps_and_report(tiny_run):
    root, _, _, _ = tiny_run
    summary = json.loads((root / "run.json").read_text())
    (entry,) = summary["abstractions"]
    document = json.loads(Path(entry["abstraction"]).read_text())
    assert document["schema"] == "explorer.abstraction/1"
    assert document["partition"]["name"] == "8x5" and len(document["cells"]) == 40
    assert set(document["precision"]) == {"all_roads", "two_lane"}
    assert any(isinstance(c["radius"], float) and c["radius"] > 0 for c in document["cells"])
    # the tiny scale runs CBMC on one cell (the largest certified radius), to a verdict
    checked = [c["cbmc"] for c in document["cells"] if "cbmc" in c]
    assert len(checked) == 1 and checked[0]["result"] in ("VERIFIED", "FAILED"), checked
    assert len(entry["heatmaps"]) == 2 and all(Path(p).stat().st_size > 10_000
                                               for p in entry["heatmaps"])
    report = (root / "report.html").read_text()
    assert "data:image/png;base64," in report and "8x5" in report
    loop = json.loads((Path(entry["closed_loop"]) / "summary.json").read_text())
    assert set(loop["modes"]) == {"real", "random", "adversarial", "perfect"}
    assert "Closed loop" in report


@TINY_RUN_GROUP
def test_resume_keeps_finished_cells(tiny_run):
    _, first_steps, resumed, _ = tiny_run
    assert first_steps == []  # killed inside the first step
    # The data generator reports how many cells it found finished already.
    reused = next(line for line in resumed.stdout.splitlines() if "reused" in line)
    assert "reused 0)" not in reused, reused


@TINY_RUN_GROUP
def test_rerun_is_all_cache_hits(tiny_run):
    root, _, _, _ = tiny_run
    summary = json.loads((root / "run.json").read_text())
    assert summary["steps"] and all(step["cached"] for step in summary["steps"])
    # how long the cached re-run takes: benchmarks/bench_latency.py


def test_unknown_scale_and_bad_scheduler_are_clear_errors(tmp_path):
    from explorer.pipeline.run import run_pipeline

    with pytest.raises(ExplorerError, match="unknown scale 'huge'"):
        run_pipeline("gem", "huge", root=tmp_path)
    result = run_cli("run", "gem", "--scale", "tiny", "--root", str(tmp_path),
                     "--scheduler", "tcp://127.0.0.1:9", timeout=120)
    assert result.returncode == 2  # how quickly: benchmarks/bench_latency.py
    assert "127.0.0.1:9" in result.stderr and "Traceback" not in result.stderr


def _results(root: Path) -> dict:
    """What a run computed, without timings and paths: percepts of every sample table,
    and each abstraction's cells (fit, radius, certificate status) and precision."""
    from explorer.samples import read_samples

    summary = json.loads((root / "run.json").read_text())
    out: dict = {"samples": {}, "abstractions": []}
    for folder in sorted((root / "steps").glob("perceive-*/samples")):
        samples, manifest = read_samples(folder)
        key = f"{manifest['split']}:{manifest.get('env')}"
        out["samples"][key] = {c: getattr(samples, c).tolist()
                               for c in ("cell", "y", "theta", "env", "seed", "d", "psi", "flag")}
    for entry in summary["abstractions"]:
        document = json.loads(Path(entry["abstraction"]).read_text())
        cells = [{k: cell.get(k) for k in ("index", "A", "b", "radius", "n_train", "precision")}
                 for cell in document["cells"]]
        precision = {name: {k: v for k, v in entry.items() if k not in ("samples", "heatmap")}
                     for name, entry in document["precision"].items()}  # paths differ
        out["abstractions"].append({"partition": entry["partition"],
                                    "invariant": entry["invariant"],
                                    "precision": precision, "cells": cells})
    return out


SMALL_STUDY = {"data_partition": "4x2", "partitions": ("4x2",), "train_per_cell": 20,
               "test_per_cell": 3, "cbmc_cells": 0, "loop_real_cells": 2}
"""The tiny scale on a coarse grid, for the tests that run a whole study again (on Dask,
with another model): every step of a run with a quarter of its renders (160 training
samples: two perception chunks of 128, so both Dask workers perceive), no CBMC (the first
test checks the tiny run's; CBMC on Dask: tests/test_verify_cbmc.py::test_cells_run_on_a_dask_cluster)."""


_SMALL_RUN = """
import json, sys
from explorer.pipeline.run import run_pipeline
overrides = json.loads(sys.argv[2])
overrides["partitions"] = tuple(overrides["partitions"])
summary = run_pipeline("gem", "tiny", root=sys.argv[1], jobs=2, overrides=overrides)
print(json.dumps(summary, default=str))
"""


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The small study, run locally (2 processes): the folder of its run and its summary.
    In a fresh process, as ``explorer run`` would: a step of one chunk runs in the calling
    process, and the pytest process's torch and OpenCV state after other tests is not a
    fresh one's (its percepts differed from the Dask workers' in the 15th digit)."""
    root = tmp_path_factory.mktemp("small")
    done = subprocess.run([sys.executable, "-c", _SMALL_RUN, str(root), json.dumps(SMALL_STUDY)],
                          check=False, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return root / "gem-tiny", json.loads(done.stdout.strip().splitlines()[-1])


@SMALL_RUN_GROUP
def test_dask_cluster_gives_the_local_results(small_run, tmp_path):
    """The small study on a local Dask cluster of 2 worker processes (one thread each):
    every step runs there, and gives the local run's results."""
    distributed = pytest.importorskip("distributed")
    from explorer.pipeline.run import run_pipeline

    local_root, local = small_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        summary = run_pipeline("gem", "tiny", root=tmp_path, jobs=2,
                               scheduler=cluster.scheduler_address, overrides=SMALL_STUDY)
    assert not any(step["cached"] for step in [*local["steps"], *summary["steps"]])
    assert [step["step"] for step in summary["steps"]] == [step["step"] for step in local["steps"]]
    dask_results, local_results = _results(tmp_path / "gem-tiny"), _results(local_root)
    (train,) = [table for key, table in local_results["samples"].items()
                if key.startswith("train:")]
    assert len(train["cell"]) == 8 * 20
    assert dask_results["samples"] and dask_results["abstractions"]
    # as JSON text: NaN percepts (flagged samples) compare equal there
    assert json.dumps(dask_results, sort_keys=True) == json.dumps(local_results, sort_keys=True)


def test_run_overrides_reach_the_pipeline_and_bad_ones_are_clear(monkeypatch):
    """--train-per-cell / --test-per-cell / --cbmc-cells replace the scale's values."""
    import argparse

    from explorer.cli import run as cli
    from explorer.pipeline import run

    seen = {}

    models = []

    def fake_run_pipeline(system, scale, **kwargs):
        seen.update(kwargs["overrides"])
        models.append(kwargs["model"])
        return {"steps": [], "wall_seconds": 0.0, "report": "report.html",
                "test_design": {"design": "fixed"}}

    monkeypatch.setattr(run, "run_pipeline", fake_run_pipeline)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    argv = ["gem", "--scale", "paper", "--train-per-cell", "40", "--cbmc-cells", "all"]
    assert cli.main(parser.parse_args(argv)) == 0
    assert seen == {"train_per_cell": 40, "cbmc_cells": None}
    seen.clear()
    adapter = "tests/models/biased_lanenet.py:make"  # --model: a model of your own
    assert cli.main(parser.parse_args(["gem", "--model", adapter])) == 0
    assert models == [None, adapter] and seen == {}
    assert cli.main(parser.parse_args(["gem", "--cbmc-cells", "0"])) == 0
    assert seen == {"cbmc_cells": 0}
    for bad in (["--cbmc-cells", "some"], ["--cbmc-cells", "-2"], ["--test-per-cell", "0"]):
        with pytest.raises(ExplorerError, match="--(cbmc|test)"):
            cli.main(parser.parse_args(["gem", *bad]))
    # the scale's value, replaced
    settings = get_scale("gem", "paper")
    assert settings.cbmc_cells is None and settings.train_per_cell == 300
    assert get_scale("gem", "paper", {"train_per_cell": 40}).train_per_cell == 40
    with pytest.raises(ExplorerError, match="unknown scale setting"):
        get_scale("gem", "paper", {"train_per_sell": 40})


def test_abstract_settings_keep_the_cache_keys_of_earlier_runs():
    """The abstract step's key holds partition, invariant, norm, starts and seed, and other
    settings only when they differ from their default: a new setting with a default keeps
    every cached abstraction (and the keys of docs/results.md)."""
    from explorer.pipeline.steps import AbstractSettings
    from explorer.systems import get_system

    base = AbstractSettings("8x5", "V1", starts=1, seed=0).resolved(get_system("gem"))
    assert base.cache_config() == {"partition": "8x5", "invariant": "V1", "norm": "l2",
                                   "starts": 1, "seed": 0}
    assert AbstractSettings().resolved(get_system("agbot")).partition == "20x20"
    assert AbstractSettings("8x5", max_boxes=20_000).cache_config()["max_boxes"] == 20_000
    with pytest.raises(ExplorerError, match="norm"):
        AbstractSettings("8x5", norm="l3").resolved(get_system("gem"))


def test_largest_radius_cells_keep_refined_indices():
    """CBMC's cells: the largest certified radii first, indices of any length (refined
    cells have more than two), no cell without a positive radius."""
    from explorer.pipeline.steps import largest_radius_cells

    document = {"cells": [
        {"index": [0, 0], "radius": 0.1},
        {"index": [1, 0, 1, 1], "radius": 0.3},
        {"index": [2, 0], "radius": None},
        {"index": [3, 0], "radius": 0.0},
        {"index": [4, 0], "radius": "inf"},
        {"index": [5, 0], "radius": 0.2},
    ]}
    assert largest_radius_cells(document, 2) == ["1,0,1,1", "5,0"]
    assert largest_radius_cells(document, None) == ["1,0,1,1", "5,0", "0,0"]
    assert largest_radius_cells(document, 0) == []


def test_a_missing_cbmc_is_an_error_not_a_skipped_step(tmp_path, monkeypatch):
    """No silent fallback: the CBMC step raises the set-up error (it once returned None)."""
    from explorer.abstraction.model import write_abstraction
    from explorer.errors import MissingToolError
    from explorer.pipeline.steps import verify_largest
    from explorer.verify import _cbmc
    from explorer.verify._synthetic import synthetic_abstraction

    path = tmp_path / "abstraction.json"
    write_abstraction(path, synthetic_abstraction("agbot", "3x3", cells=[(0, 0)],
                                                  radii={(0, 0): 0.01}))

    def missing() -> str:
        raise MissingToolError("CBMC", fix="bash scripts/setup.sh")

    monkeypatch.setattr(_cbmc, "cbmc_version", missing)
    with pytest.raises(MissingToolError, match="CBMC"):
        verify_largest(path, 1, timeout=10.0, jobs=1)


def test_a_cnn_that_does_not_load_is_an_error_not_a_stand_in(tmp_path, monkeypatch):
    """No silent fallback: the study's perception step raises the CNN's error (it once
    switched to a synthetic stand-in), and records no finished step."""
    from explorer.perception import infer
    from explorer.ui.study import Study

    study = Study("agbot", "ci", root=tmp_path, jobs=1, progress=False,
                  overrides={"data_partition": "1x1", "partitions": ("1x1",),
                             "train_per_cell": 1, "test_per_cell": 1})
    study.make_data()

    def broken(system, weights=None, **kwargs):
        raise ExplorerError(f"weights of {system} do not load here")

    monkeypatch.setattr(infer, "load_pipeline", broken)
    with pytest.raises(ExplorerError, match="weights of agbot do not load"):
        study.perceive()
    assert not list((tmp_path / "agbot-ci" / "steps").glob("perceive-*/step.json"))


@pytest.mark.timeout(1500)
@pytest.mark.xdist_group("agbot-ci-study")  # with notebook 02, which makes the same study
def test_notebook_study_and_explorer_run_give_the_same_steps(ci_studies):
    """The notebooks' Study and ``explorer run`` at the same (ci) scale: every step the study
    made (data, CNN, abstractions, precision and CBMC) has the hash ``explorer run`` gives
    it, so the run finds them all done; and the study ran CBMC (VERIFIED or FAILED).
    (The worker's ci study folder: where notebook 02 ran its Study("agbot", "ci") already,
    this study finds its steps there, as the run does; the notebook's studies of the
    certificate and of the sublevel form left their own steps there too.)"""
    from explorer.pipeline.run import run_pipeline
    from explorer.ui.study import Study

    study = Study("agbot", "ci", root=ci_studies, jobs=1, progress=False)
    paths = [study.abstraction_path(p, "V1") for p in study.config.partitions]
    made = sorted(Path(step["folder"]).name for step in study.steps.log.steps)
    assert {name.split("-")[0] for name in made} == {"data", "perceive", "abstract", "evaluate"}
    counts = study.ran(study.config.partitions[-1])["cbmc_counts"]
    assert counts and set(counts) <= {"VERIFIED", "FAILED"}, counts

    summary = run_pipeline("agbot", "ci", root=ci_studies, jobs=1)
    steps = {Path(step["folder"]).name: step for step in summary["steps"]}
    assert set(made) <= set(steps)
    assert all(steps[name]["cached"] for name in made)
    assert [entry["abstraction"] for entry in summary["abstractions"]] == [str(p) for p in paths]
    assert not all(step["cached"] for step in summary["steps"])  # closed loop and report


def test_paper_scale_is_at_least_medium_everywhere():
    """The paper scale checks no less than medium: samples, CBMC cells, closed-loop starts
    and environments (it once ran its real loop in the first environment only)."""
    for system in ("gem", "agbot"):
        paper, medium = get_scale(system, "paper"), get_scale(system, "medium")
        assert paper.partitions == medium.partitions
        assert paper.train_per_cell >= 300 and paper.test_per_cell >= 300
        assert paper.cbmc_cells is None  # every certified V1 cell
        assert paper.loop_env == () and medium.loop_env == ()  # all environments
        assert paper.loop_real_cells >= medium.loop_real_cells
        assert paper.loop_starts >= medium.loop_starts


@SMALL_RUN_GROUP
def test_another_model_recomputes_perception_and_later_steps_only(small_run, tmp_path):
    """A model of your own (a deliberately biased adapter; ``explorer run --model`` hands it
    to ``run_pipeline``: tests/test_pipeline_run.py::test_run_overrides_reach_the_pipeline...)
    on the small run's data: the data steps are cache hits, perception and every later step
    run again, and the abstraction (A, b, precision) follows the model it records."""
    import shutil

    import numpy as np

    from explorer.pipeline.run import run_pipeline

    root = small_run[0]
    for folder in (root / "steps").glob("data-*"):  # the rendered data, not the results
        shutil.copytree(folder, tmp_path / "gem-tiny" / "steps" / folder.name)
    adapter = Path(__file__).resolve().parent / "models" / "biased_lanenet.py"
    run_pipeline("gem", "tiny", root=tmp_path, jobs=1, overrides=SMALL_STUDY,
                 model=f"{adapter}:make")
    summary = json.loads((tmp_path / "gem-tiny" / "run.json").read_text())
    cached = {step["step"]: step["cached"] for step in summary["steps"]}
    assert any(name.startswith("perceive") for name in cached)
    assert all(hit == name.startswith("data") for name, hit in cached.items()), cached

    def abstraction(run: dict) -> dict:
        return json.loads(Path(run["abstractions"][0]["abstraction"]).read_text())

    shipped = abstraction(json.loads((root / "run.json").read_text()))
    biased = abstraction(summary)
    assert shipped["perception"]["kind"] == "shipped"
    assert biased["perception"]["kind"] == "python"
    assert biased["perception"]["sha256"] != shipped["perception"]["sha256"]
    pairs = [(a, b) for a, b in zip(shipped["cells"], biased["cells"]) if a["b"] and b["b"]]
    assert pairs
    assert max(np.abs(np.subtract(a["A"], b["A"])).max() for a, b in pairs) > 0.01
    assert max(np.abs(np.subtract(a["b"], b["b"])).max() for a, b in pairs) > 0.01
    assert any(shipped["precision"][name]["value"] != biased["precision"][name]["value"]
               for name in shipped["precision"])


def test_run_form_and_level_reach_the_abstract_steps_and_bad_ones_fail_first(monkeypatch,
                                                                             tmp_path):
    """``explorer run --form sublevel --level C``: every abstract step gets the form and
    level (in its key; the paper form's keys stay as they were); a bad --level or --form
    fails before any step runs."""
    import argparse

    from explorer.cli import run as cli
    from explorer.pipeline import run
    from explorer.pipeline.run import CachedSteps

    tiny = get_scale("gem", "tiny")
    paper = CachedSteps("gem", tiny, tmp_path / "steps").abstract_settings("8x5", "V1")
    sub = CachedSteps("gem", tiny, tmp_path / "steps", form="sublevel",
                      level="0.2").abstract_settings("8x5", "V1")
    assert (paper.form, paper.level) == ("decrease", None)
    assert "form" not in paper.cache_config() and "level" not in paper.cache_config()
    assert sub.cache_config()["form"] == "sublevel" and sub.cache_config()["level"] == 0.2
    auto = CachedSteps("gem", tiny, tmp_path / "steps", form="sublevel")
    assert auto.abstract_settings("8x5", "V1").cache_config()["level"] == "auto"
    for form, level, message in (("sublevel", "-1", "positive"),
                                 ("sublevel", "9", "above the maximum of V1 over the domain"),
                                 ("ring", None, "unknown invariant form 'ring'"),
                                 ("decrease", "0.2", "--form sublevel only")):
        with pytest.raises(ExplorerError, match=message):
            run.run_pipeline("gem", "tiny", root=tmp_path, form=form, level=level)
    assert not (tmp_path / "gem-tiny").exists()  # nothing ran

    seen = {}

    def fake_run_pipeline(system, scale, **kwargs):
        seen.update(form=kwargs["form"], level=kwargs["level"])
        return {"steps": [], "wall_seconds": 0.0, "report": "report.html",
                "test_design": {"design": "fixed"}}

    monkeypatch.setattr(run, "run_pipeline", fake_run_pipeline)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert cli.main(parser.parse_args(["gem", "--form", "sublevel", "--level", "auto"])) == 0
    assert seen == {"form": "sublevel", "level": "auto"}
    assert cli.main(parser.parse_args(["gem"])) == 0
    assert seen == {"form": "decrease", "level": None}


@SMALL_RUN_GROUP
def test_sublevel_run_shares_data_and_perception_with_the_paper_form(small_run, tmp_path):
    """The sublevel form (``explorer run --form sublevel`` hands it to ``run_pipeline``: the
    form-and-level test above) on the small run's data and percepts: those steps are cache
    hits, the abstraction, precision, closed loop and report are the sublevel form's
    (``run-sublevel.json``, ``report-sublevel.html``), and the paper form's files stay."""
    import shutil

    from explorer.pipeline.run import run_pipeline

    root = small_run[0]
    for folder in [*(root / "steps").glob("data-*"), *(root / "steps").glob("perceive-*")]:
        shutil.copytree(folder, tmp_path / "gem-tiny" / "steps" / folder.name)
    run_pipeline("gem", "tiny", root=tmp_path, jobs=1, overrides=SMALL_STUDY, form="sublevel")
    folder = tmp_path / "gem-tiny"
    assert not (folder / "run.json").exists() and (folder / "report-sublevel.html").is_file()
    summary = json.loads((folder / "run-sublevel.json").read_text())
    assert summary["invariant_form"] == {"form": "sublevel", "level": None}
    cached = {step["step"]: step["cached"] for step in summary["steps"]}
    assert all(hit == name.startswith(("data", "perceive")) for name, hit in cached.items())
    (entry,) = summary["abstractions"]
    document = json.loads(Path(entry["abstraction"]).read_text())
    assert document["invariant_form"]["form"] == "sublevel"
    assert document["invariant_form"]["level_rule"].startswith("auto:")
    fitted = [cell for cell in document["cells"] if cell.get("A")]  # too few samples: no fit
    assert fitted and all("invariant_set" in cell for cell in fitted)
    loop = json.loads((Path(entry["closed_loop"]) / "summary.json").read_text())
    assert "invariant_set" in loop["modes"]["real"], loop["modes"]["real"].keys()
    report = (folder / "report-sublevel.html").read_text()
    assert "sublevel, c = " in report and "runs start in Inv_c" in report


def test_samples_of_older_manifests_give_an_abstraction_that_validates():
    """Manifests written before model records hold the CNN's architecture under "model"
    (kind "lanenet" / "resnet18"); the abstraction records the shipped model instead of
    failing the schema after all its cells were computed."""
    from explorer.abstraction.model import validation_errors
    from explorer.pipeline.steps import perception_record
    from explorer.verify._synthetic import synthetic_abstraction

    old = {"perception": {"system": "agbot", "input": {"height": 112, "top": 0, "width": 112},
                          "model": {"kind": "resnet18", "blocks": [2, 2, 2, 2]},
                          "weights_sha256": "b9" * 32}}
    record = perception_record(old)
    assert record["kind"] == "shipped" and record["source"] == "resnet"
    assert record["sha256"] == "b9" * 32 and record["architecture"]["kind"] == "resnet18"
    document = synthetic_abstraction("agbot", "3x3", cells=[(0, 0)])
    assert validation_errors({**document, "perception": record}) == []
    new = {"perception": {"model": {"kind": "onnx", "source": "m.onnx", "sha256": None}}}
    assert perception_record(new) == new["perception"]["model"]
    assert perception_record({}) is None


def test_the_notebook_study_takes_the_invariant_form_as_explorer_run_does(tmp_path):
    """``Study(form=, level=)`` hands the form to the same cached steps as ``explorer run
    --form --level``: the same abstract settings, the form in ``describe()``, and a bad level
    fails when the study is made."""
    from explorer.pipeline.run import CachedSteps
    from explorer.ui.study import Study

    study = Study("agbot", scale="ci", root=tmp_path, form="sublevel", level="0.3",
                  progress=False)
    steps = CachedSteps("agbot", get_scale("agbot", "ci"), tmp_path / "agbot-ci" / "steps",
                        form="sublevel", level="0.3")
    partition = study.config.partitions[0]
    assert study.steps.abstract_settings(partition, "V1") == \
        steps.abstract_settings(partition, "V1")
    assert "sublevel form, level 0.3" in study.describe()
    assert "decrease form" in Study("agbot", scale="ci", root=tmp_path).describe()
    with pytest.raises(ExplorerError, match="positive"):
        Study("agbot", scale="ci", root=tmp_path, form="sublevel", level="-1")


def test_a_notebook_study_announces_each_step_it_computes(tmp_path, capsys):
    """Run All of a notebook shows what its minutes go to: a Study with progress prints one
    line as a step starts computing, none for a cached step, none without progress."""
    from explorer.ui.study import Study

    built = []
    for progress in (True, False):
        steps = Study("agbot", scale="ci", root=tmp_path / str(progress),
                      progress=progress).steps
        for _ in range(2):  # the second call finds the step done
            steps._run("report", {"n": 1}, [], built.append, "report")
        out = capsys.readouterr().out
        assert out.count("computing report (report-") == (1 if progress else 0), out
        assert "\n" not in out.strip()
    assert len(built) == 2


def test_the_evaluate_key_follows_the_cbmc_check_only_where_cbmc_runs(tmp_path, monkeypatch):
    """A changed harness generator gives the evaluate steps that run CBMC a new key (their
    cells are checked again, not kept with verdicts of an old encoding); the steps without
    CBMC (V2, V3, or --cbmc-cells 0) keep theirs."""
    from explorer.pipeline.cache import step_key
    from explorer.pipeline.run import CachedSteps
    from explorer.verify import _harness

    steps = CachedSteps("gem", get_scale("gem", "tiny"), root=tmp_path)
    with_cbmc = steps.evaluate_config("V1", ["two_lane", "all_roads"])
    without = steps.evaluate_config("V2", ["all_roads"])
    assert with_cbmc["tests"] == ["all_roads", "two_lane"] and with_cbmc["cbmc_cells"] == 1
    assert "cbmc_check" not in without and without["cbmc_cells"] == 0
    source = tmp_path / "_harness.py"
    source.write_text("# one encoding\n")
    monkeypatch.setattr(_harness, "_GENERATOR_SOURCES", (source,))
    first = steps.evaluate_config("V1", ["all_roads"])
    source.write_text("# another encoding\n")
    second = steps.evaluate_config("V1", ["all_roads"])
    assert step_key("evaluate", first, []) != step_key("evaluate", second, [])
    assert steps.evaluate_config("V2", ["all_roads"]) == without


def test_evaluate_keeps_the_cbmc_verdicts_made_for_its_abstraction(tmp_path, monkeypatch):
    """CBMC verdicts are not thrown away: the evaluate step after an interruption, and an
    evaluate step of the same abstraction with other test sets, start from the decided
    records already made (``explorer verify`` then reuses each whose key matches)."""
    import dataclasses

    import explorer.verify
    from explorer.abstraction.model import read_abstraction, write_abstraction
    from explorer.pipeline import steps as pipeline_steps
    from explorer.pipeline.cache import StepResult
    from explorer.pipeline.run import CachedSteps
    from explorer.verify._synthetic import synthetic_abstraction

    abstract_folder = tmp_path / "abstract-k1"
    abstract_folder.mkdir()
    write_abstraction(abstract_folder / "abstraction.json",
                      synthetic_abstraction("agbot", "3x3", cells=[(0, 0), (1, 1), (2, 2)],
                                            radii={(0, 0): 0.01, (1, 1): 0.02, (2, 2): 0.03}))
    abstract = StepResult("abstract", "k1", abstract_folder, cached=True, seconds=0.0)
    tests = {name: StepResult("perceive", f"p-{name}", tmp_path / name, True, 0.0)
             for name in ("field_a", "field_b")}
    seen: list[list[str]] = []  # per CBMC run: the chosen cells that came with a record
    interrupt = {"after": 1}

    def verify(path, cells, **_):
        document = read_abstraction(path)
        seen.append(sorted(",".join(map(str, c["index"])) for c in document["cells"]
                           if "cbmc" in c))
        for cell in document["cells"]:
            if ",".join(map(str, cell["index"])) in cells and "cbmc" not in cell:
                if interrupt["after"] == 0:
                    raise KeyboardInterrupt  # killed between two cells
                interrupt["after"] -= 1
                cell["cbmc"] = {"result": "VERIFIED", "seconds": 1.0, "counterexample": None,
                                "key": "same-harness"}
                write_abstraction(path, document)  # as explorer verify does, cell by cell
        return {}

    monkeypatch.setattr(explorer.verify, "verify_abstraction", verify)
    monkeypatch.setattr(pipeline_steps, "precision", lambda *args, **kwargs: None)
    scale = dataclasses.replace(get_scale("agbot", "tiny"), cbmc_cells=None)
    steps = CachedSteps("agbot", scale, root=tmp_path / "steps")
    with pytest.raises(KeyboardInterrupt):
        steps.evaluate(abstract, "V1", tests)
    interrupt["after"] = 99
    first = steps.evaluate(abstract, "V1", tests)  # resumed: the one decided cell is kept
    other = steps.evaluate(abstract, "V1", {"field_a": tests["field_a"]})
    assert other.folder != first.folder
    assert seen == [[], ["0,0"], ["0,0", "1,1", "2,2"]]
    records = read_abstraction(other.path("abstraction.json"))["cells"]
    assert all(cell["cbmc"]["key"] == "same-harness" for cell in records)
    # CBMC on the largest ball only: that cell's record comes along, no other does
    one = CachedSteps("agbot", dataclasses.replace(scale, cbmc_cells=1), root=tmp_path / "steps")
    largest = one.evaluate(abstract, "V1", tests)
    assert seen[-1] == ["2,2"]
    records = read_abstraction(largest.path("abstraction.json"))["cells"]
    assert [",".join(map(str, c["index"])) for c in records if "cbmc" in c] == ["2,2"]


ADAPTIVE_STUDY = {**SMALL_STUDY, "test_per_cell": 20}
"""The small study with adaptive test sets of one environment (the budget per pair: 20):
at tau 0.5 a pair whose percepts land in the ball decides after about 10 images; the fixed
design would render 20 per cell."""


def _adaptive_overrides() -> dict:
    from explorer.pipeline.scales import TestSet

    return {**ADAPTIVE_STUDY, "test_sets": (TestSet("day", ("road=2lane,light=day",)),)}


@SMALL_RUN_GROUP
def test_adaptive_run_renders_where_undecided_records_decisions_and_reuses(small_run,
                                                                          tmp_path):
    """``explorer run --adaptive`` on the small run's training steps: its test set is the
    envelope's images (none where no ball, fewer than the fixed design), the decisions are
    recorded per (cell, environment), precision says it is no uniform estimate, a second
    run is all cache hits, a step whose records were lost resumes from its state without
    rendering again, and the notebook Study finds the run's steps."""
    import csv
    import shutil

    from explorer.pipeline.adaptive import AdaptiveDesign
    from explorer.pipeline.run import run_pipeline
    from explorer.pipeline.run_index import run_choices
    from explorer.samples import read_samples
    from explorer.ui.study import Study

    root = small_run[0]
    for folder in (root / "steps").glob("*"):
        if folder.name.startswith(("data-", "perceive-", "abstract-")):
            shutil.copytree(folder, tmp_path / "gem-tiny" / "steps" / folder.name)
    design = AdaptiveDesign(tau=0.5, batch=4)
    overrides = _adaptive_overrides()
    summary = run_pipeline("gem", "tiny", root=tmp_path, jobs=1, overrides=overrides,
                           adaptive=design)
    folder = tmp_path / "gem-tiny"
    assert not (folder / "run.json").exists() and (folder / "report-adaptive.html").is_file()
    cached = {step["step"]: step["cached"] for step in summary["steps"]}
    # no test data step: the test set is rendered where the envelope asks for images
    assert [k for k in cached if k.startswith(("data", "perceive"))] == ["data train",
                                                                         "perceive train"]
    assert cached["data train"] and cached["perceive train"] and cached["abstract 4x2 V1"]
    assert not cached["adaptive test day"]

    record = summary["test_design"]
    entry = record["sets"]["day"]
    assert record["design"] == "adaptive" and "no uniform estimate" in record["precision"]
    assert entry["fixed_images"] == 20 * 8 and 0 < entry["images"] < entry["fixed_images"]
    step = Path(entry["envelope"]).parent
    with open(step / "envelope.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 8 and {r["environment"] for r in rows} == {"road=2lane,light=day"}
    decided = [r for r in rows if r["decision"] in ("precise", "imprecise")]
    assert decided and min(int(r["images"]) for r in decided) < 20  # stopped early
    assert all(int(r["images"]) == 0 for r in rows if r["decision"] == "no ball")
    assert all(int(r["images"]) <= 20 for r in rows)
    samples, manifest = read_samples(step / "samples")
    assert len(samples) == entry["images"] == sum(int(r["images"]) for r in rows)
    per_cell = {r["cell"].replace(",", "_"): int(r["images"]) for r in rows}
    assert all((samples.cell == cell).sum() == n for cell, n in per_cell.items())
    assert manifest["test_design"]["design"] == "adaptive"

    document = json.loads(Path(summary["abstractions"][0]["abstraction"]).read_text())
    precision = document["precision"]["day"]
    assert precision["n"] == entry["images"] and precision["design"]["tau"] == 0.5
    assert "no uniform estimate" in precision["design"]["note"]
    report = (folder / "report-adaptive.html").read_text()
    assert f"{entry['images']} images rendered against the fixed design&#x27;s 160" in report
    assert "(adaptive images)" in report
    assert run_choices(folder)[0].label == "4x2 V1 (decrease form, adaptive test sets)"

    again = run_pipeline("gem", "tiny", root=tmp_path, jobs=1, overrides=overrides,
                         adaptive=design)
    assert all(s["cached"] for s in again["steps"]) and again["test_design"] == record
    # records lost after the last round: the step resumes from state.json, renders nothing
    for name in ("step.json", "envelope.json", "envelope.csv"):
        (step / name).unlink()
    resumed = run_pipeline("gem", "tiny", root=tmp_path, jobs=1, overrides=overrides,
                           adaptive=design)
    assert next(s["step"] for s in resumed["steps"] if not s["cached"]) == "adaptive test day"
    assert read_samples(step / "samples")[1]["content_hash"] == manifest["content_hash"]
    assert resumed["test_design"] == record

    study = Study("gem", "tiny", root=tmp_path, jobs=1, progress=False, overrides=overrides,
                  adaptive=design)
    assert study.samples_dir("day") == step / "samples"
    assert str(study.abstraction_path("4x2", "V1")) == summary["abstractions"][0]["abstraction"]
    assert "precision day " in study.summary_text() and "(adaptive images)" in study.summary_text()


@SMALL_RUN_GROUP
def test_adaptive_test_set_of_a_certificate_draws_its_states_in_inv(small_run, tmp_path):
    """``--adaptive --certificate auto``: the envelope decides on the certificate's
    abstraction, and every image it renders has its state in the certificate's Inv, so
    each one counts towards precision."""
    import shutil

    import numpy as np

    from explorer.abstraction.invariant_form import form_from_json
    from explorer.abstraction.model import Abstraction
    from explorer.pipeline.adaptive import AdaptiveDesign, design_record
    from explorer.pipeline.run import CachedSteps
    from explorer.pipeline.scales import TestSet
    from explorer.samples import read_samples

    for folder in (small_run[0] / "steps").glob("*"):
        if folder.name.startswith(("data-", "perceive-")):
            shutil.copytree(folder, tmp_path / "steps" / folder.name)
    overrides = _adaptive_overrides()
    steps = CachedSteps("gem", get_scale("gem", "tiny", overrides), tmp_path / "steps", jobs=1,
                        certificate="auto", adaptive=AdaptiveDesign(tau=0.5, batch=4))
    train = steps.perceive(steps.train_data(), "train", None)
    decided_on = steps.envelope_abstraction(train)
    assert [s["cached"] for s in steps.log.steps] == [True, True, False, False]
    abstraction = Abstraction.read(decided_on.path("abstraction.json"))
    form = form_from_json(abstraction.data)
    assert form.certificate is not None
    (test,) = overrides["test_sets"]
    samples, manifest = read_samples(steps.test_samples(test, None, decided_on).path("samples"))
    states = np.stack([samples.x, samples.y, samples.theta], axis=-1)
    assert 0 < len(samples) <= 20 * 8 and manifest["test_design"]["design"] == "adaptive"
    assert form.contains(abstraction.definition(), "V1", states).all()
    # a later test set of the same environment takes every image from this one
    first = steps.test_samples(test, None, decided_on)
    again = steps.test_samples(TestSet("day_too", test.env), None, decided_on, [first])
    rows, reused = read_samples(again.path("samples"))
    assert reused["reused"]["rows"] == len(rows) == len(samples)
    assert rows.seed.tolist() == samples.seed.tolist() and np.array_equal(rows.d, samples.d)
    record = design_record({"day": first, "day_too": again}, steps.settings, steps.adaptive,
                           None)
    assert record["sets"]["day_too"]["rendered"] == 0
    assert record["images"] == record["sets"]["day"]["images"] == len(samples)


def test_adaptive_settings_are_checked_before_any_step(tmp_path):
    """--tau / --alpha / --batch without --adaptive, and a tau, alpha or batch out of range,
    are one-line errors before anything is rendered."""
    result = run_cli("run", "gem", "--scale", "tiny", "--root", str(tmp_path), "--adaptive",
                     "--tau", "1.5", timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        "explorer run: error: bad tau 1.5: expected a number in (0, 1)"]
    import argparse

    from explorer.cli import run as cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    for argv, message in ((["--tau", "0.8"], "--tau set the adaptive design: give --adaptive"),
                          (["--adaptive", "--alpha", "0"], "bad alpha 0"),
                          (["--adaptive", "--batch", "0"], "bad batch 0")):
        with pytest.raises(ExplorerError, match=message):
            cli.main(parser.parse_args(["gem", "--scale", "tiny", "--root", str(tmp_path),
                                        *argv]))
    assert not list(tmp_path.rglob("step.json"))
